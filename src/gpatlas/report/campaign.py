"""The report of a benchmark campaign: ``report.html`` with the paper-style table, box/strip
plots of touches and error per object and strategy, and links to every run's report."""

from __future__ import annotations

import html
import math
import os
import warnings
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from plotly.colors import qualitative
from plotly.subplots import make_subplots

from gpatlas._files import write_text_atomic
from gpatlas.folders import campaign as campaign_folder
from gpatlas.folders import run as run_folder
from gpatlas.folders.campaign import read_results_csv, run_folder_name
from gpatlas.report._html import PLOTLY_JS, details, page, plot_div, table, write_plotly_js
from gpatlas.report.params import ReportParams

__all__ = ["campaign_figure", "group_stats", "read_rows", "write_campaign_report"]

CAMPAIGN_DIV = "gpatlas-campaign"
REQUIRED_COLUMNS = ("object", "strategy", "seed", "touches", "paper_rmse_m")


def read_rows(path) -> list[dict]:
    """``results.csv`` as dicts (ints, floats, bools restored; empty cells → None).

    Raises
    ------
    ValueError
        Unreadable, or without one of :data:`REQUIRED_COLUMNS` (named in the message).
    """
    return read_results_csv(path, required=REQUIRED_COLUMNS)


def _ok(row: dict) -> bool:
    return row.get("status", "ok") in ("ok", None)


def _number(value, scale: float = 1.0) -> float:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value) * scale
    return float("nan")


def _values(rows, key: str, scale: float = 1.0) -> np.ndarray:
    return np.array([_number(r.get(key), scale) for r in rows], dtype=float)


def _mean_sd(values: np.ndarray) -> tuple[float, float, int]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan"), int(v.size)


def group_stats(rows: list[dict]) -> dict:
    """Mean and sample sd over seeds of touches and paper RMSE (mm) per (object, strategy).

    Only rows with ``status`` ok (or no status column) count. Returns
    ``{(object, strategy): {"n": int, "touches": (mean, sd), "rmse_mm": (mean, sd)}}``; sd is
    NaN for a single seed.
    """
    groups: dict = {}
    for r in rows:
        if _ok(r):
            groups.setdefault((r.get("object"), r.get("strategy")), []).append(r)
    out = {}
    for key, sel in groups.items():
        t_mean, t_sd, n = _mean_sd(_values(sel, "touches"))
        e_mean, e_sd, _ = _mean_sd(_values(sel, "paper_rmse_m", 1e3))
        out[key] = {"n": n, "touches": (t_mean, t_sd), "rmse_mm": (e_mean, e_sd)}
    return out


def _mean_row(rows, strategy, objects) -> tuple[tuple, tuple]:
    """Mean over objects of the per-object means, ± sd over seeds of the object average
    (the same definition as the campaign's summary.md)."""
    sel = [r for r in rows if _ok(r) and r.get("strategy") == strategy]
    seeds = sorted({r.get("seed") for r in sel}, key=str)
    out = []
    for key, scale in (("touches", 1.0), ("paper_rmse_m", 1e3)):
        per_object = [np.nanmean(v) if np.isfinite(v := _values(
            [r for r in sel if r.get("object") == o], key, scale)).any() else np.nan
            for o in objects]
        per_seed = [np.nanmean(v) if np.isfinite(v := _values(
            [r for r in sel if r.get("seed") == s], key, scale)).any() else np.nan
            for s in seeds]
        per_object, per_seed = np.array(per_object), np.array(per_seed)
        per_seed = per_seed[np.isfinite(per_seed)]
        mean = float(np.nanmean(per_object)) if np.isfinite(per_object).any() else math.nan
        out.append((mean, float(np.std(per_seed, ddof=1)) if per_seed.size > 1 else math.nan))
    return out[0], out[1]


def _pm(mean_sd: tuple[float, float], digits: int) -> str:
    mean, sd = mean_sd
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f}" if not math.isfinite(sd) else f"{mean:.{digits}f} ± {sd:.{digits}f}"


def _ordered(rows, key: str) -> list:
    return list(dict.fromkeys(r.get(key) for r in rows))


def _paper_table(rows: list[dict]) -> str:
    objects, strategies = _ordered(rows, "object"), _ordered(rows, "strategy")
    stats = group_stats(rows)
    header = ["object"] + [f"{s} {c}" for s in strategies for c in ("touches", "error (mm)")]
    body = []
    for o in objects:
        cells = [o]
        for s in strategies:
            st = stats.get((o, s))
            cells += [_pm(st["touches"], 1), _pm(st["rmse_mm"], 2)] if st else ["–", "–"]
        body.append(cells)
    mean = ["mean"]
    for s in strategies:
        t, e = _mean_row(rows, s, objects)
        mean += [_pm(t, 1), _pm(e, 2)]
    body.append(mean)
    return table(header, body)


def _paper_tables(rows: list[dict]) -> list[str]:
    presets = _ordered(rows, "preset")
    if len(presets) <= 1:
        return [_paper_table(rows)]
    return [part for p in presets for part in (
        f"<h3>preset {html.escape(str(p))}</h3>",
        _paper_table([r for r in rows if r.get("preset") == p]))]


def campaign_figure(rows: list[dict], params: ReportParams | None = None) -> go.Figure:
    """Box plots with every seed as a point: touches and paper RMSE (mm) per object, one box
    per strategy."""
    params = params or ReportParams()
    ok = [r for r in rows if _ok(r)]
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.08,
                        subplot_titles=("touches", "paper RMSE (mm)"))
    colours = qualitative.D3
    several = len(_ordered(ok, "preset")) > 1

    def method(r):
        return f"{r.get('strategy')} · {r.get('preset')}" if several else str(r.get("strategy"))

    for n, name in enumerate(dict.fromkeys(method(r) for r in ok)):
        sel = [r for r in ok if method(r) == name]
        x = [str(r.get("object")) for r in sel]
        text = [f"{run_folder_name(r)}" for r in sel]
        common = {"x": x, "name": name, "legendgroup": name,
                  "marker": {"color": colours[n % len(colours)], "size": 5},
                  "boxpoints": "all", "jitter": 0.4, "pointpos": 0, "text": text,
                  "hovertemplate": "%{text}<br>%{y}<extra></extra>"}
        fig.add_trace(go.Box(y=_values(sel, "touches"), **common), row=1, col=1)
        fig.add_trace(go.Box(y=_values(sel, "paper_rmse_m", 1e3), showlegend=False, **common),
                      row=2, col=1)
    fig.update_layout(boxmode="group", height=params.campaign_height_px,
                      margin={"l": 60, "r": 20, "t": 40, "b": 40},
                      legend={"title": {"text": "strategy"}})
    fig.update_yaxes(rangemode="tozero")
    return fig


def _ensure_run_report(folder: Path, params: ReportParams, plotly_js: Path) -> Path | None:
    """The run's report.html (written if missing or older than its result.json, loading the
    campaign's ``plotly_js``); None if the run folder has no result.json or its report
    cannot be written (warned)."""
    from gpatlas.report.run import write_run_report

    report, result = folder / run_folder.REPORT, folder / run_folder.RESULT
    if not run_folder.has_result(folder):
        return None
    if report.is_file() and report.stat().st_mtime >= result.stat().st_mtime:
        return report
    try:
        return write_run_report(folder, params,
                                plotly_js=Path(os.path.relpath(plotly_js, folder)).as_posix())
    except (ValueError, OSError) as err:
        warnings.warn(f"{folder}: no run report ({err})", UserWarning, stacklevel=3)
        return None


def _runs_table(rows: list[dict], links: dict) -> str:
    body = []
    for r in rows:
        name = run_folder_name(r)
        link = links.get(name)
        cell = (f'<a href="{html.escape(link)}">{html.escape(name)}</a>' if link
                else html.escape(name))
        body.append([cell, r.get("object"), r.get("strategy"), r.get("preset"), r.get("seed"),
                     r.get("status", "ok"), r.get("touches"), r.get("converged"),
                     _number(r.get("paper_rmse_m"), 1e3), r.get("max_variance"),
                     r.get("wall_time_s"), r.get("error") or ""])
    return table(["run", "object", "strategy", "preset", "seed", "status", "touches",
                  "converged", "paper RMSE (mm)", "max variance", "wall time (s)", "error"],
                 body, raw_html_columns=(0,))


def _subtitle(folder: Path, rows: list[dict]) -> str:
    ok = sum(_ok(r) for r in rows)
    seeds = sorted({r.get("seed") for r in rows}, key=str)
    text = (f"{len(rows)} runs ({ok} ok, {len(rows) - ok} failed): "
            f"{len(_ordered(rows, 'object'))} objects × {len(_ordered(rows, 'strategy'))} "
            f"strategies × {len(seeds)} seeds; presets "
            f"{', '.join(map(str, _ordered(rows, 'preset')))}")
    stop = _stop_criteria(folder)
    if stop:
        text += (f"; variance target {stop.get('variance_target')}, touch budget "
                 f"{stop.get('max_touches')}")
    return text


def _stop_criteria(folder: Path) -> dict:
    """The campaign's stop criteria (``preset_params.stop`` of campaign.json; {} if absent or
    unreadable: the report does without)."""
    try:
        campaign = campaign_folder.read_campaign(folder) or {}
    except ValueError:
        return {}
    params = campaign.get("preset_params")
    stop = params.get("stop") if isinstance(params, dict) else None
    return stop if isinstance(stop, dict) else {}


def write_campaign_report(folder, params: ReportParams | None = None) -> Path:
    """Write ``report.html`` into a campaign folder (``results.csv`` and ``runs/<id>/``),
    writing the missing run reports first.

    Parameters
    ----------
    folder : path-like
    params : ReportParams, optional

    Returns
    -------
    Path of ``report.html``.

    Raises
    ------
    FileNotFoundError
        ``folder`` does not exist.
    ValueError
        No (readable) ``results.csv`` in it.
    """
    params = params or ReportParams()
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such campaign folder")
    results = folder / campaign_folder.RESULTS
    if not results.is_file():
        raise ValueError(f"{folder} is not a campaign folder: it has no {campaign_folder.RESULTS}")
    rows = read_rows(results)
    # One plotly.js for the campaign: each run report loads it by a relative path (offline,
    # as long as the campaign folder stays whole) instead of embedding 4.8 MB.
    plotly_js = write_plotly_js(folder)
    run_params = params.with_(max_ground_truth_faces=min(params.max_ground_truth_faces,
                                                         params.campaign_ground_truth_faces))
    links = {}
    for r in rows:
        name = run_folder_name(r)
        report = _ensure_run_report(campaign_folder.run_dir(folder, name), run_params,
                                    plotly_js)
        if report is not None:
            links[name] = Path(report).relative_to(folder).as_posix()
    body = ["<h2>Touches and error</h2>",
            '<p class="note">Per object and strategy: touches and paper RMSE (mm), mean ± sd '
            "over seeds (successful runs). Mean row: mean of the object means ± sd over seeds "
            "of the average over objects.</p>",
            *_paper_tables(rows),
            "<h2>Spread over seeds</h2>",
            plot_div(campaign_figure(rows, params), CAMPAIGN_DIV, first=True,
                     plotly_js=PLOTLY_JS),
            f"<h2>Runs ({len(rows)})</h2>",
            _runs_table(rows, links)]
    summary = folder / campaign_folder.SUMMARY
    if summary.is_file():
        body.append(details(campaign_folder.SUMMARY,
                            f"<pre>{html.escape(summary.read_text())}</pre>"))
    out = folder / campaign_folder.REPORT
    write_text_atomic(out, page(f"Campaign {folder.resolve().name}", _subtitle(folder, rows),
                                body))
    return out
