"""Run the benchmarks, or check them against their records.

    python benchmarks/run.py [--record] [NAME ...] [-- ARGS]
    python benchmarks/run.py --smallest [NAME ...]      # each with its smallest arguments (SMALLEST)
    python benchmarks/run.py --check NAME [NAME ...] [--margin 0.25] [--repeat N] [-- ARGS]

NAME is a script benchmarks/bench_NAME.py (all of them when none is given); each prints its table
and writes it (NAME.md, with a plot, and for the studies that call harness.record the measured
numbers as NAME.json) to out/benchmarks/ (ignored by git), or with --record to the committed
records in benchmarks/results/ (machine.py). --smallest runs each with the arguments its script
declares as its smallest run (``SMALLEST``: a smoke run of the study, into out/benchmarks/).
--check reruns each study with its record's arguments and fails (exit 1) when one of its speed ratios fell by more than the margin (harness.py).
"""

import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from harness import smallest  # noqa: E402
from machine import RECORD_ENV, RECORD_FLAG, results_dir  # noqa: E402

USAGE = "usage: run.py [--record | --smallest] [NAME ...] [-- ARGS] | run.py --check NAME [...] [--margin F] [--repeat N] [-- ARGS]"


def _option(argv, flag, kind, default):
    """Take ``flag VALUE`` out of ``argv``; (value, None) or (None, error)."""
    if flag not in argv:
        return default, None
    i = argv.index(flag)
    try:
        value = kind(argv[i + 1])
    except (IndexError, ValueError):
        return None, f"{flag} needs a {'number' if kind is float else 'whole number'}"
    del argv[i:i + 2]
    return value, None


def main(argv):
    extra = None
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    argv = list(argv)
    given = set(argv)
    check = "--check" in argv
    small = "--smallest" in argv
    argv = [a for a in argv if a not in ("--check", "--smallest")]
    margin, err = _option(argv, "--margin", float, 0.25)
    repeat, err2 = _option(argv, "--repeat", int, 1)
    err = err or err2
    if not err and margin is not None and not 0 < margin < 1:
        err = f"--margin must lie in (0, 1), not {margin:g}"
    if not err and repeat is not None and repeat < 1:
        err = f"--repeat must be at least 1, not {repeat}"
    if not err and not check and given & {"--margin", "--repeat"}:
        err = "--margin and --repeat go with --check"
    if not err and check and RECORD_FLAG in argv:
        err = "--check and --record exclude each other"
    if not err and small and (check or RECORD_FLAG in argv or extra is not None):
        err = "--smallest goes with neither --check, --record nor -- ARGS (it uses each study's own)"
    if not err and check and not [a for a in argv if a != RECORD_FLAG]:
        err = "--check needs the NAME of at least one study"
    if not err and [a for a in argv if a.startswith("-") and a != RECORD_FLAG]:
        err = f"unknown option {[a for a in argv if a.startswith('-') and a != RECORD_FLAG][0]!r}; {USAGE}"
    if err:
        print(f"benchmarks/run.py: error: {err}", file=sys.stderr)
        return 2
    env = dict(os.environ)
    if RECORD_FLAG in argv:
        argv = [a for a in argv if a != RECORD_FLAG]
        env[RECORD_ENV] = "1"
    available = sorted(p.stem[len("bench_"):] for p in HERE.glob("bench_*.py"))
    names = argv or available
    for n in names:
        if n not in available:
            print(f"benchmarks/run.py: error: unknown benchmark {n!r}; allowed: {', '.join(available)}", file=sys.stderr)
            return 2
    if check:
        from harness import check as run_check  # noqa: E402

        return run_check(names, margin=margin, repeat=repeat, args=extra)
    for n in names:
        args = smallest(n) or [] if small else extra or []
        print(f"== {n} {' '.join(args)} (results in {results_dir([], env)})", flush=True)
        rc = subprocess.call([sys.executable, str(HERE / f"bench_{n}.py"), *args], env=env)
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
