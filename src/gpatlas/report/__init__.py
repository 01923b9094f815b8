"""Reports: what the model believes and how the exploration went.

``write_run_report(folder)`` writes ``report.html`` (one self-contained, offline HTML page:
interactive 3-D view with a slider over the touches, convergence plots, tables),
``convergence.png`` and ``surface.png`` into a run folder; ``write_campaign_report(folder)``
writes a campaign's ``report.html`` (the paper-style table, box/strip plots, links to every run's
report) and the run reports it lacks, which load the campaign folder's one ``plotly.min.js``
by a relative path instead of embedding it (still offline, while the folder stays whole);
``write_report(folder)`` tells the two apart.
"""

from __future__ import annotations

from pathlib import Path

from gpatlas.folders import campaign as campaign_folder
from gpatlas.folders import run as run_folder
from gpatlas.report.campaign import write_campaign_report
from gpatlas.report.params import ReportParams
from gpatlas.report.run import write_run_report

__all__ = ["ReportParams", "write_campaign_report", "write_report", "write_run_report"]


def write_report(folder, params: ReportParams | None = None) -> Path:
    """Write the report of a run folder (has ``result.json``) or of a campaign folder (has
    ``results.csv``) and return the path of its ``report.html``.

    Raises
    ------
    FileNotFoundError
        ``folder`` does not exist.
    ValueError
        ``folder`` is neither a run nor a campaign folder.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    if run_folder.has_result(folder):
        return write_run_report(folder, params)
    if (folder / campaign_folder.RESULTS).is_file():
        return write_campaign_report(folder, params)
    raise ValueError(f"{folder} is neither a run folder (no result.json) nor a campaign folder "
                     f"(no results.csv)")
