"""CPU of a default run with and without its per-touch history (issue #14, part 1).

Run ``python benchmarks/bench_history.py --baseline-python OLD/bin/python [--head-src SRC]``:
``OLD`` is a virtual environment with the baseline commit (34521bc) installed, ``SRC`` the
``src`` folder of another commit run with that same interpreter (put first on
``PYTHONPATH``; e.g. the commit this branch started from); the new code is the interpreter
running this script. For each code version, alternated, it runs

    gpatlas explore --object jug --strategy atlas-poke --max-touches 20 --out DIR
    gpatlas explore ... --history-resolution 0 --no-report

(``REPEATS`` times each, the CPU of every run measured as the child's user + system time)
and reports the best CPU of each, their ratio, and whether the two runs made the same
touches (``touches.json`` without its timings). Writes ``benchmarks/results/bench_history.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "bench_history.md"
REPEATS = 2
COMMAND = ["explore", "--object", "jug", "--strategy", "atlas-poke", "--max-touches", "20"]
LEAN = ["--history-resolution", "0", "--no-report"]
CLI = "import sys; from gpatlas.cli import app; app(prog_name='gpatlas')"
TIMINGS = ("time_plan_s", "time_update_s")


def run_cpu(python: str, args: list[str], pythonpath: str | None) -> float:
    """User + system CPU seconds of one command-line run in a child process."""
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([python, "-c", CLI, *args], env=env, check=True, capture_output=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def touches(folder: Path) -> list[dict]:
    records = json.loads((folder / "touches.json").read_text())
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in records]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline-python", required=True)
    parser.add_argument("--head-src", help="src folder of a further commit, run with the "
                        "baseline interpreter")
    parser.add_argument("--repeats", type=int, default=REPEATS)
    args = parser.parse_args(argv)
    versions = [("34521bc", args.baseline_python, None)]
    if args.head_src:
        versions.append(("head", args.baseline_python, args.head_src))
    versions.append(("new", sys.executable, None))
    cpu = {(label, kind): [] for label, _, _ in versions for kind in ("full", "lean")}
    same, counts = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for label, python, path in versions:
                for kind, extra in (("full", []), ("lean", LEAN)):
                    out = Path(tmp) / f"{label}-{kind}-{rep}"
                    cpu[label, kind].append(
                        run_cpu(python, [*COMMAND, "--out", str(out), *extra], path))
                    print(f"{label} {kind} {cpu[label, kind][-1]:.1f} s", flush=True)
                full, lean = Path(tmp) / f"{label}-full-{rep}", Path(tmp) / f"{label}-lean-{rep}"
                same[label] = same.get(label, True) and touches(full) == touches(lean)
                counts[label] = len(touches(full))
    rows = ["| code | touches | CPU, default run (s) | CPU, `--history-resolution 0 "
            "--no-report` (s) | ratio | same touches |", "|---|---:|---:|---:|---:|---|"]
    for label, _, _ in versions:
        full, lean = min(cpu[label, "full"]), min(cpu[label, "lean"])
        rows.append(f"| {label} | {counts[label]} | {full:.1f} | {lean:.1f} | "
                    f"{full / lean:.2f} | {'yes' if same[label] else 'NO'} |")
    text = "\n".join(["# Per-touch history: CPU of a default run (issue #14, part 1)", "",
                      "`python benchmarks/bench_history.py --baseline-python OLD/bin/python "
                      "--head-src SRC`", "",
                      f"Command: `gpatlas {' '.join(COMMAND)} --out DIR` with and without "
                      f"`{' '.join(LEAN)}`; best of {args.repeats} runs per cell, runs "
                      "alternated, CPU = user + system time of the process.", "", *rows, ""])
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)


if __name__ == "__main__":
    main()
