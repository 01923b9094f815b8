"""How far the per-touch history's estimates are from the exact values (issue #14, part 1).

Run ``python benchmarks/bench_history_estimates.py``: one default run
(``gpatlas explore --object jug --strategy atlas-poke --max-touches 20 --max-variance 1e-12
--no-report``, every touch made) in this process; after each touch, beside the history entry the run
records, it computes what the entry estimates from the same model, surface samples and
ground truth:

- ``mean_nn_m`` from every sample (``evaluate_model`` with the generator in the state the
  history's estimate drew from: the same 20,000 surface samples);
- the frame's largest variance and its per-vertex variance with the variance at every vertex.

Writes ``benchmarks/results/bench_history_estimates.md``.
"""

from __future__ import annotations

import copy
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from gpatlas.cli import app
from gpatlas.eval import run as run_module
from gpatlas.eval.run import evaluate_model
from gpatlas.folders.run import SurfaceSnapshot
from gpatlas.gp.surface import extract_surface

RESULTS = Path(__file__).resolve().parent / "results" / "bench_history_estimates.md"
COMMAND = ["explore", "--object", "jug", "--strategy", "atlas-poke", "--max-touches", "20",
           "--max-variance", "1e-12", "--no-report"]


def main() -> None:
    rows = []
    estimate_call = run_module._TouchHistory.__call__

    def call(history, explorer, record):
        exact = None
        if history.params is not None and explorer.fitted:
            model = explorer.model_
            rng = copy.deepcopy(history.rng)  # the state the estimate draws its samples from
            surface = extract_surface(model, history.params)  # the variance at every vertex
            exact = (evaluate_model(model, history.ground_truth, rng, mesh=surface,
                                    calibration=False, paper=False)["mean_nn_m"],
                     SurfaceSnapshot.from_mesh(0, surface))
        estimate_call(history, explorer, record)
        if exact is not None:
            entry, frame = history.entries[-1], history.frames[-1]
            scale = max(exact[1].max_variance, 1e-300)
            rows.append((entry["touch"], exact[0], entry["mean_nn_m"], exact[1].max_variance,
                         entry["max_variance"],
                         float(np.max(np.abs(frame.variance - exact[1].variance))) / scale))

    run_module._TouchHistory.__call__ = call
    try:
        with tempfile.TemporaryDirectory() as tmp:
            app(prog_name="gpatlas", args=[*COMMAND, "--out", tmp], standalone_mode=False)
            touches = json.loads((Path(tmp) / "result.json").read_text())["touches"]
    finally:
        run_module._TouchHistory.__call__ = estimate_call
    nn_err = np.array([(r[2] - r[1]) * 1e3 for r in rows])
    var_rel = np.array([(r[4] - r[3]) / r[3] for r in rows])
    colour = np.array([r[5] for r in rows])
    table = ["| touch | mean_nn exact (mm) | estimate (mm) | difference (mm) | max variance "
             "exact | estimate | relative difference | largest vertex-variance difference "
             "/ max variance |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for (touch, ex, est, vex, vest, col), d, rel in zip(rows, nn_err, var_rel, strict=True):
        table.append(f"| {touch} | {ex * 1e3:.3f} | {est * 1e3:.3f} | {d:+.3f} | {vex:.4g} | "
                     f"{vest:.4g} | {rel:+.2%} | {col:.1%} |")
    summary = (f"mean_nn_m: rms difference {np.sqrt(np.mean(nn_err**2)):.3f} mm, largest "
               f"{np.max(np.abs(nn_err)):.3f} mm; max variance: largest relative difference "
               f"{np.max(np.abs(var_rel)):.2%}; vertex variance: largest difference "
               f"{np.max(colour):.1%} of the frame's max variance.")
    text = "\n".join([
        "# Per-touch history: its estimates against the exact values (issue #14, part 1)", "",
        f"`python benchmarks/bench_history_estimates.py`: `gpatlas {' '.join(COMMAND)}` "
        f"({touches} touches; load average at the end {os.getloadavg()[0]:.1f}).", "",
        summary, "", *table, ""])
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)


if __name__ == "__main__":
    main()
