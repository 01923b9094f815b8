"""What observe() as a transaction costs (issue #13): the validation on every touch, and the
rebuild of the model when an update fails.

Run ``python benchmarks/bench_transaction.py [--touches T] [--views V]``: prints a markdown
report and writes ``benchmarks/results/bench_transaction.md``.

Setup: a partial view of an ellipsoid (semi-axes 10, 9, 8 cm, 0.5 mm noise, 685 points) is the
initial cloud of an ``Explorer`` with the default preset's model; T touches are observed, each
a contact on the same ellipsoid with 3 free-space points before it (no planning: a fixed
stand-in strategy, so that only ``observe`` is timed), logged to a session log. Timed in one
process, one BLAS thread: ``refusal()`` (the validation ``observe`` runs first), the whole
``observe()`` (log commit + model update), and the rebuild after a failed update
(``_rebuild_model``: a fit and T re-applied touches) — which runs only when an update fails.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from gpatlas.actions import Observation, Poke
from gpatlas.explore.loop import Explorer, StopCriteria
from gpatlas.explore.strategies import Proposal
from gpatlas.geometry import ellipsoid_view

AXES = (0.10, 0.09, 0.08)
N_SURFACE = 685


class FixedPokes:
    """Proposes the next of a fixed list of pokes (the timing is of observe, not planning)."""

    name = "fixed-pokes"

    def __init__(self, targets):
        self.targets = list(targets)

    def propose(self, model, rng, goal):
        target = self.targets.pop(0)
        return Proposal(Poke(target, -target / np.linalg.norm(target)), False, 1.0,
                        status="solution")


def run_view(view: int, touches: int, folder: Path) -> dict:
    points = ellipsoid_view(np.random.default_rng(view), N_SURFACE + touches, AXES, noise=5e-4)
    cloud, touched = points[:N_SURFACE], points[N_SURFACE:]
    explorer = Explorer(FixedPokes(touched), stop=StopCriteria(max_touches=touches),
                        rng=view).start(cloud, log=folder / f"view{view}.sqlite")
    refusal_s = observe_s = 0.0
    for target in touched:
        action = explorer.propose()
        d = action.direction
        free = target - np.outer([0.03, 0.02, 0.01], d)
        obs = Observation(contacts=[target], free_space=free,
                          free_space_clearance=[0.03, 0.02, 0.01])
        t0 = time.perf_counter()
        assert explorer.refusal(obs) is None
        t1 = time.perf_counter()
        explorer.observe(obs)
        t2 = time.perf_counter()
        refusal_s += t1 - t0
        observe_s += t2 - t1
    t0 = time.perf_counter()
    explorer._rebuild_model()
    rebuild_s = time.perf_counter() - t0
    n = explorer.model_.n_points_
    explorer.close()
    return {"refusal_ms": 1e3 * refusal_s / touches, "observe_ms": 1e3 * observe_s / touches,
            "rebuild_s": rebuild_s, "n_points": n}


def main(touches: int = 30, views: int = 3) -> str:
    rows = []
    with threadpool_limits(limits=1, user_api="blas"), tempfile.TemporaryDirectory() as tmp:
        for view in range(views):
            rows.append(run_view(view, touches, Path(tmp)))
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    lines = [
        "# observe() as a transaction (issue #13)",
        "",
        f"`python benchmarks/bench_transaction.py --touches {touches} --views {views}`: "
        f"{views} views x {touches} touches, default preset's model, one BLAS thread.",
        "",
        "| view | N after | refusal() ms/touch | observe() ms/touch | rebuild after a failed "
        "update, s |",
        "|---|---|---|---|---|",
        *[f"| {i} | {r['n_points']} | {r['refusal_ms']:.3f} | {r['observe_ms']:.1f} | "
          f"{r['rebuild_s']:.2f} |" for i, r in enumerate(rows)],
        f"| mean | {mean['n_points']:.0f} | {mean['refusal_ms']:.3f} | "
        f"{mean['observe_ms']:.1f} | {mean['rebuild_s']:.2f} |",
        "",
        f"Validation is {100 * mean['refusal_ms'] / mean['observe_ms']:.2f} % of an observe; "
        f"a rollback (only after a failed update) costs "
        f"{mean['rebuild_s'] / (mean['observe_ms'] / 1e3):.0f} observes.",
    ]
    text = "\n".join(lines) + "\n"
    out = Path(__file__).resolve().parent / "results" / "bench_transaction.md"
    out.write_text(text)
    return text


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--touches", type=int, default=30)
    parser.add_argument("--views", type=int, default=3)
    args = parser.parse_args()
    print(main(args.touches, args.views))
