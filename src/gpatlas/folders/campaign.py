"""The campaign folder of a benchmark: its files, the run ids, and ``results.csv``.

:func:`gpatlas.eval.benchmark.run_campaign` writes a campaign folder; the campaign report reads
it back. Every file is written atomically (:mod:`gpatlas._files`).

===================  ========================================================================
``campaign.json``    The campaign (objects, strategies, seeds, every preset parameter) and the
                     command that ran it.
``results.csv``      One row per run, sorted by run id: the scalar fields of its
                     ``result.json`` (:data:`RESULT_COLUMNS` first, then the others sorted by
                     name), floats written with ``repr`` (bit-for-bit comparable), missing
                     values empty.
``summary.md``       The paper-style tables and the command.
``runs/<run id>/``   One run folder per run (:mod:`gpatlas.folders.run`); run ids are
                     ``<object>__<strategy>__<preset>__s<seed>``.
``report.html``      The campaign report (``gpatlas.report``).
===================  ========================================================================
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

from gpatlas._files import read_json, write_json_atomic, write_text_atomic

__all__ = [
    "CAMPAIGN", "REPORT", "RESULTS", "RESULT_COLUMNS", "RUNS", "SUMMARY", "TIMING_COLUMNS",
    "parse_cell", "read_campaign", "read_results_csv", "result_row", "run_dir",
    "run_folder_name", "run_id", "write_campaign", "write_results_csv", "write_summary",
]

CAMPAIGN = "campaign.json"
RESULTS = "results.csv"
SUMMARY = "summary.md"
RUNS = "runs"
REPORT = "report.html"

#: Columns of ``results.csv`` in this order; further scalar fields of result.json follow,
#: sorted by name.
RESULT_COLUMNS = (
    "run_id", "status", "error", "object", "strategy", "preset", "probe", "seed", "touches",
    "contacts", "converged", "stop_reason", "max_variance", "paper_rmse_m", "mean_nn_m",
    "within_tolerance", "tolerance_m", "rmse_m",
    "chamfer_m", "chamfer_l2_m2", "hausdorff_m", "fscore_1mm", "fscore_5mm", "ci95_coverage",
    "z_rms", "touch_z_rms", "time_plan_s", "time_update_s", "wall_time_s", "n_points",
    "n_initial_points",
)
#: Columns that depend on the machine's speed (leave them out when comparing campaigns).
TIMING_COLUMNS = ("time_plan_s", "time_update_s", "wall_time_s")


# ----------------------------------------------------------------------------- runs
def run_id(object_name: str, strategy: str, preset: str, seed: int) -> str:
    """The id (and folder name under ``runs/``) of one run of a campaign."""
    return f"{object_name}__{strategy}__{preset}__s{seed}"


def run_folder_name(row: dict) -> str:
    """The folder under ``runs/`` of a ``results.csv`` row: its ``run_id``, else the id made
    from its object, strategy, preset and seed."""
    if row.get("run_id"):
        return str(row["run_id"])
    return run_id(row.get("object"), row.get("strategy"), row.get("preset"), row.get("seed"))


def run_dir(campaign, run: str) -> Path:
    """The run folder of run id ``run`` in the campaign folder ``campaign``."""
    return Path(campaign) / RUNS / run


# ----------------------------------------------------------------------------- campaign.json
def write_campaign(folder, campaign: dict) -> None:
    """``campaign.json`` (``CampaignSpec.to_dict()`` and the ``command``)."""
    write_json_atomic(Path(folder) / CAMPAIGN, campaign)


def read_campaign(folder) -> dict | None:
    """``campaign.json`` (None if absent; ``ValueError`` if unreadable or not an object)."""
    path = Path(folder) / CAMPAIGN
    if not path.is_file():
        return None
    campaign = read_json(path)
    if not isinstance(campaign, dict):
        raise ValueError(f"{path}: expected a JSON object")
    return campaign


def write_summary(folder, text: str) -> None:
    """``summary.md``."""
    write_text_atomic(Path(folder) / SUMMARY, text)


# ----------------------------------------------------------------------------- results.csv
def _is_scalar(value) -> bool:
    return value is None or isinstance(value, bool | int | float | str)


def result_row(run: str, result: dict) -> dict:
    """The ``results.csv`` row of a ``result.json`` dict: its scalar fields plus the run id
    (``status`` "ok", no ``error``)."""
    row = {"run_id": run, "status": "ok", "error": None}
    row.update({k: v for k, v in result.items() if _is_scalar(v) and k not in row})
    return row


def _columns(rows: Sequence[dict]) -> list[str]:
    keys = {k for r in rows for k in r}
    return list(RESULT_COLUMNS) + sorted(keys - set(RESULT_COLUMNS))


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_results_csv(path, rows: Sequence[dict]) -> None:
    """Write ``rows`` as CSV: :data:`RESULT_COLUMNS` first, then other keys sorted; floats
    with ``repr`` (round-trip exact); missing values empty."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    columns = _columns(rows)
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    write_text_atomic(Path(path), buffer.getvalue())


def parse_cell(text: str | None):
    """A results.csv cell back to its value: int, float, bool, or None for an empty cell."""
    if text is None or text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_results_csv(path, required: Sequence[str] = ()) -> list[dict]:
    """Read a ``results.csv`` back (ints, floats, bools and empty → None restored).

    Parameters
    ----------
    path : path-like
    required : sequence of str
        Columns the file must have.

    Raises
    ------
    ValueError
        Unreadable, or without one of the ``required`` columns (named in the message).
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            # cells beyond the header (a ragged row) come under the key None: dropped
            rows = [{k: parse_cell(v) for k, v in row.items() if k is not None}
                    for row in reader]
            columns = reader.fieldnames or []
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ValueError(f"{path}: cannot read CSV ({err})") from None
    missing = [c for c in required if c not in columns]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)} "
                         f"(has: {', '.join(columns) or 'none'})")
    return rows
