"""Run the benchmarks: `python benchmarks/run.py [NAME ...] [-- ARGS]`.

NAME is a script benchmarks/bench_NAME.py (all of them when none is given); each
prints its table and writes it, with a plot, to benchmarks/results/.
"""

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv):
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    available = sorted(p.stem[len("bench_"):] for p in HERE.glob("bench_*.py"))
    names = argv or available
    for n in names:
        if n not in available:
            print(f"benchmarks/run.py: error: unknown benchmark {n!r}; allowed: {', '.join(available)}", file=sys.stderr)
            return 2
    for n in names:
        print(f"== {n}", flush=True)
        rc = subprocess.call([sys.executable, str(HERE / f"bench_{n}.py"), *extra])
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
