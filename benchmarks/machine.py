"""What a benchmark ran on, for the records in benchmarks/results/."""

import os
import platform
from pathlib import Path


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
