"""What a benchmark ran on, and where it writes (shared by the benchmark scripts).

Results go to ``out/benchmarks/`` at the top of the checkout (ignored by git), so that running a
benchmark leaves the source tree as it was; ``--record`` on any script (or ``run.py``), or the
environment variable SUSPFLOW_BENCH_RECORD=1, writes the committed records in
``benchmarks/results/`` instead. SUSPFLOW_BENCH_OUT names another folder.
"""

import os
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORDS = ROOT / "benchmarks" / "results"
SCRATCH = ROOT / "out" / "benchmarks"
RECORD_FLAG = "--record"
RECORD_ENV = "SUSPFLOW_BENCH_RECORD"
OUT_ENV = "SUSPFLOW_BENCH_OUT"


def results_dir(argv=None, env=None):
    """The folder a benchmark writes its tables and plots to (see the module doc).

    Takes ``--record`` out of ``argv`` (default ``sys.argv``), so that the scripts' own argument
    parsers never see it; called where a script sets its results folder, before it parses.
    ``env``: the environment (default ``os.environ``).
    """
    own = argv is None
    argv = sys.argv if own else argv
    env = os.environ if env is None else env
    record = RECORD_FLAG in argv
    while RECORD_FLAG in argv:
        argv.remove(RECORD_FLAG)
    if record and own:
        os.environ[RECORD_ENV] = "1"  # the flag is gone from sys.argv: later calls (imported scripts) agree
    if record or env.get(RECORD_ENV, "") not in ("", "0"):
        return RECORDS
    out = Path(env[OUT_ENV]) if env.get(OUT_ENV) else SCRATCH
    out.mkdir(parents=True, exist_ok=True)
    return out


def machine():
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()}-core CPU container ({cpu}), shared with other work; Python {platform.python_version()}"
