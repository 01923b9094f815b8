"""The HTML shell shared by run and campaign reports: one offline page, plotly.js embedded
once (or, in a campaign, loaded from the campaign folder's one copy), plain tables."""

from __future__ import annotations

import html
import math
from pathlib import Path

from gpatlas._files import write_text_atomic

__all__ = ["PLOTLY_JS", "details", "fmt", "page", "plot_div", "table", "write_plotly_js"]

#: File name of the shared plotly.js copy in a campaign folder.
PLOTLY_JS = "plotly.min.js"

PLOT_CONFIG = {"displaylogo": False, "responsive": True,
               "showSendToCloud": False,
               "toImageButtonOptions": {"format": "png", "scale": 2}}

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1.2em 2em;
       color: #222; max-width: 1500px; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; }
h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
p.sub { color: #555; margin-top: 0; }
table { border-collapse: collapse; font-size: 0.88em; margin: 0.5em 0; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; }
th { background: #f4f4f4; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
details { margin: 0.6em 0; }
summary { cursor: pointer; font-weight: 600; }
.cols { columns: 3 28em; }
.cols table { break-inside: avoid; }
.note { color: #666; font-size: 0.9em; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
"""


def fmt(value) -> str:
    """A cell's text: floats to 4 significant digits, None/NaN as an en dash."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list | tuple):
        return ", ".join(fmt(v) for v in value)
    return str(value)


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def table(header: list[str], rows: list[list], raw_html_columns: tuple[int, ...] = ()) -> str:
    """An HTML table; cells are escaped except in ``raw_html_columns`` (trusted markup)."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = []
        for i, cell in enumerate(row):
            if i in raw_html_columns:
                cells.append(f"<td>{cell}</td>")
            else:
                cls = ' class="num"' if _is_number(cell) else ""
                cells.append(f"<td{cls}>{html.escape(fmt(cell))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def details(summary: str, inner: str, open_: bool = False) -> str:
    return (f"<details{' open' if open_ else ''}><summary>{html.escape(summary)}</summary>"
            f"{inner}</details>")


def plot_div(fig, div_id: str, first: bool, plotly_js: str | None = None) -> str:
    """A plotly figure as a ``<div>``; the first one of a page embeds plotly.js (offline), or
    loads it from ``plotly_js`` (a path relative to the page) when given."""
    include = (plotly_js or True) if first else False
    return fig.to_html(full_html=False, include_plotlyjs=include, div_id=div_id,
                       config=PLOT_CONFIG, auto_play=False)


def write_plotly_js(folder) -> Path:
    """Write plotly.js (the installed plotly's bundle) to ``folder/plotly.min.js`` unless the
    same file is already there; returns its path."""
    from plotly.offline import get_plotlyjs

    out = Path(folder) / PLOTLY_JS
    text = get_plotlyjs()
    if not (out.is_file() and out.stat().st_size == len(text.encode("utf-8"))
            and out.read_text(encoding="utf-8") == text):
        write_text_atomic(out, text)
    return out


def page(title: str, subtitle: str, body: list[str]) -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
            f"<h1>{html.escape(title)}</h1><p class=\"sub\">{html.escape(subtitle)}</p>"
            + "\n".join(body) + "\n</body></html>\n")
