"""Run the benchmarks: `python benchmarks/run.py [--record] [NAME ...] [-- ARGS]`.

NAME is a script benchmarks/bench_NAME.py (all of them when none is given); each
prints its table and writes it, with a plot, to out/benchmarks/ (ignored by git), or with
--record to the committed records in benchmarks/results/ (machine.py).
"""

import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from machine import RECORD_ENV, RECORD_FLAG, results_dir  # noqa: E402


def main(argv):
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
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
    for n in names:
        print(f"== {n} (results in {results_dir([], env)})", flush=True)
        rc = subprocess.call([sys.executable, str(HERE / f"bench_{n}.py"), *extra], env=env)
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
