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
touches (``touches.json`` without its timings). Writes ``benchmarks/results/bench_history.md``
(``bench_history_all_touches.md`` with ``--all-touches``: a variance target no run reaches, so
every run makes its 20 touches; the default goal stops after 3-4).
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
#: A variance target no run reaches (``--max-variance``: the name 34521bc knows too).
ALL_TOUCHES = ["--max-variance", "1e-12"]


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
    parser.add_argument("--all-touches", action="store_true",
                        help=f"add `{' '.join(ALL_TOUCHES)}` to both commands: the goal is "
                        "never met, every run makes its 20 touches")
    args = parser.parse_args(argv)
    command = COMMAND + (ALL_TOUCHES if args.all_touches else [])
    results = RESULTS.with_name(RESULTS.stem + ("_all_touches" if args.all_touches else "")
                                + ".md")
    versions = [("34521bc", args.baseline_python, None)]
    if args.head_src:
        versions.append(("head", args.baseline_python, args.head_src))
    versions.append(("new", sys.executable, None))
    cpu = {(label, kind): [] for label, _, _ in versions for kind in ("full", "lean")}
    same, counts = {}, {}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for label, python, path in versions:
                for kind, extra in (("full", []), ("lean", LEAN)):
                    out = Path(tmp) / f"{label}-{kind}-{rep}"
                    cpu[label, kind].append(
                        run_cpu(python, [*command, "--out", str(out), *extra], path))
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
                      f"{'--head-src SRC ' if args.head_src else ''}"
                      f"{'--all-touches' if args.all_touches else ''}".rstrip() + "`", "",
                      f"Command: `gpatlas {' '.join(command)} --out DIR` with and without "
                      f"`{' '.join(LEAN)}`; best of {args.repeats} runs per cell, runs "
                      "alternated, CPU = user + system time of the process. Load average "
                      "(1, 5, 15 min) before: " + ", ".join(f"{x:.2f}" for x in load_before)
                      + "; after: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()) + ".",
                      "", *rows, ""])
    print(text)
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(text)


if __name__ == "__main__":
    main()
