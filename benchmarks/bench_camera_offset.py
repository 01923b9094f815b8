"""Can the contacts tell the robot that its camera view is shifted? A point-to-plane estimate
of the view's offset from the contacts that land on it (issue #12, offline).

Run ``python benchmarks/bench_camera_offset.py NAME=CAMPAIGN[:SHIFTS] ... [--report FILE]`` on
campaign folders made by ``gpatlas benchmark`` with their ``runs/`` and session logs;
``SHIFTS`` is the ``shifts.json`` of ``make_shifted_views.py`` that made the campaign's
``--initial-dir`` views (without it the views are taken as exact: the true offset is 0).
Prints a markdown report and writes it to ``benchmarks/results/`` (default
``bench_camera_offset.md``).

For each run and each budget of :data:`BUDGETS` touches, every contact with at least
:data:`MIN_NEIGHBOURS` camera points within :data:`RADIUS_M` of it whose spread is a plane
(smallest eigenvalue of their covariance below :data:`PLANARITY` × the middle one) gives one
equation n · t = −n · (c − p̄) in the view's offset t (n the plane's normal, p̄ the points'
mean; a contact lies on the true surface, the view on the true surface + t). The offset is
the Huber-weighted least-squares solution (iterated; scale from the residuals' MAD) with a
zero-mean Gaussian prior of :data:`PRIOR_M` per axis, when at least :data:`MIN_EQUATIONS`
equations exist. The report gives, per campaign and strategy, in how many runs the offset
can be estimated and the error of the estimate (and its length), median and largest.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bench_touch_calibration import logged_contacts
from compare_results import STRATEGIES
from gpatlas.explore.session import FILENAME, SessionLog

BUDGETS = (10, 20, 50)
RADIUS_M = 0.01
MIN_NEIGHBOURS = 8
PLANARITY = 0.1
MIN_EQUATIONS = 10
PRIOR_M = 0.005
HUBER = 1.345
IRLS_ITERATIONS = 10
#: The residuals' robust scale never falls below this (metres).
MIN_SCALE_M = 2e-4
MAD_TO_STD = 1.4826


def plane_equations(view: np.ndarray, contacts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows n and right-hand sides −n · (c − p̄) of the contacts that land on a planar
    patch of the view (see the module docstring)."""
    tree = cKDTree(view)
    normals, rhs = [], []
    for c in contacts:
        near = tree.query_ball_point(c, RADIUS_M)
        if len(near) < MIN_NEIGHBOURS:
            continue
        patch = view[near]
        centre = patch.mean(axis=0)
        eigenvalues, vectors = np.linalg.eigh(np.cov((patch - centre).T))
        if eigenvalues[0] > PLANARITY * eigenvalues[1]:
            continue
        n = vectors[:, 0]
        normals.append(n)
        rhs.append(-n @ (c - centre))
    return np.reshape(normals, (-1, 3)), np.asarray(rhs)


def estimate_offset(view: np.ndarray, contacts: np.ndarray) -> np.ndarray | None:
    """The view's offset (3,) metres, or None with fewer than MIN_EQUATIONS equations."""
    N, b = plane_equations(view, contacts)
    if len(b) < MIN_EQUATIONS:
        return None
    t = np.zeros(3)
    for _ in range(IRLS_ITERATIONS):
        r = N @ t - b
        scale = max(MAD_TO_STD * np.median(np.abs(r - np.median(r))), MIN_SCALE_M)
        k = HUBER * scale
        w = np.minimum(1.0, k / np.maximum(np.abs(r), 1e-300))
        A = (N * w[:, None]).T @ N / scale**2 + np.eye(3) / PRIOR_M**2
        t = np.linalg.solve(A, (N * w[:, None]).T @ b / scale**2)
    return t


def run_rows(campaign: Path, shifts: dict | None) -> list[dict]:
    """One row per run and budget: estimable, error and length of the estimate (mm)."""
    rows = []
    for run in sorted((campaign / "runs").iterdir()):
        if not (run / FILENAME).is_file():
            continue
        name, strategy = run.name.split("__")[:2]
        with SessionLog.open(run / FILENAME) as log:
            view = log.initial_cloud()
        truth = np.asarray(shifts[name]) / 1000.0 if shifts else np.zeros(3)
        touches = logged_contacts(run)
        for budget in BUDGETS:
            found = [c for c in touches[:budget] if len(c)]
            t = estimate_offset(view, np.concatenate(found) if found else np.zeros((0, 3)))
            rows.append({"strategy": strategy, "budget": budget, "estimable": t is not None,
                         "error_mm": np.nan if t is None else 1e3 * np.linalg.norm(t - truth),
                         "length_mm": np.nan if t is None else 1e3 * np.linalg.norm(t)})
    return rows


def table(label: str, rows: list[dict]) -> list[str]:
    lines = [f"**{label}**", "",
             "| strategy | touches | estimable | error mm, median / max | length mm, median |",
             "|---|---|---|---|---|"]
    for strategy in STRATEGIES:
        for budget in BUDGETS:
            cell = [r for r in rows if r["strategy"] == strategy and r["budget"] == budget]
            if not cell:
                continue
            ok = [r for r in cell if r["estimable"]]
            err = np.array([r["error_mm"] for r in ok])
            length = np.array([r["length_mm"] for r in ok])
            stats = (f"{np.median(err):.2f} / {err.max():.2f} | {np.median(length):.2f}"
                     if ok else "– | –")
            lines.append(f"| {strategy} | {budget} | {len(ok)} of {len(cell)} | {stats} |")
    return [*lines, ""]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaigns", nargs="+", help="NAME=CAMPAIGN[:SHIFTS_JSON]; repeat a NAME "
                    "to pool campaigns (one per seed)")
    ap.add_argument("--report", type=Path,
                    default=Path(__file__).parent / "results" / "bench_camera_offset.md")
    args = ap.parse_args(argv)
    pooled: dict[str, list] = {}
    names: dict[str, list] = {}
    for item in args.campaigns:
        label, _, where = item.partition("=")
        folder, _, shifts_file = where.partition(":")
        shifts = json.loads(Path(shifts_file).read_text())["offsets_mm"] if shifts_file else None
        pooled.setdefault(label, []).extend(run_rows(Path(folder), shifts))
        names.setdefault(label, []).append(Path(folder).name)
    lines = ["# The view's offset from the contacts (`bench_camera_offset.py`)", "",
             f"Contacts with ≥ {MIN_NEIGHBOURS} view points within {RADIUS_M * 1e3:.0f} mm on a "
             f"plane; ≥ {MIN_EQUATIONS} equations; prior {PRIOR_M * 1e3:.0f} mm per axis.", ""]
    for label, rows in pooled.items():
        lines += table(f"{label}: {', '.join(names[label])}", rows)
    text = "\n".join(lines)
    print(text)
    args.report.write_text(text + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
