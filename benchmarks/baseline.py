"""The FCM core of an earlier commit, importable beside the present one, for same-run comparisons.

    from baseline import previous_fcm
    old = previous_fcm("e40f95a")        # module with Mobility, StokesSolver, fcm_kernels
    mob = old.Mobility(box, radii, ...)  # that commit's mobility, kernels and Stokes solver

The commit's particles/{fcm_kernels,stokes,mobility}.py are read with ``git show`` and written
as the package ``fcm_<rev>`` under ``$XDG_CACHE_HOME/suspflow/`` (kept, so that their Numba
cache is kept too); every other import of theirs (box, planning, errors, lubrication) is
redirected to today's ``particles``. Returns None if git or the commit is not available.
"""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FILES = ("fcm_kernels", "stokes", "mobility")


def previous_fcm(rev: str):
    """The package fcm_<rev> (attributes Mobility, StokesSolver, fcm_kernels, rev) or None."""
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "suspflow" / "bench-baseline"
    name = "fcm_" + re.sub(r"\W", "_", rev)
    pkg = cache / name
    try:
        sources = {f: subprocess.run(["git", "show", f"{rev}:particles/{f}.py"], cwd=REPO, check=True,
                                     capture_output=True, text=True).stdout for f in FILES}
    except (OSError, subprocess.CalledProcessError):
        return None
    pkg.mkdir(parents=True, exist_ok=True)
    local = "|".join(FILES)
    for f, text in sources.items():
        text = re.sub(rf"from \.(?!(?:{local})\b)(\w+)", r"from particles.\1", text)
        path = pkg / f"{f}.py"
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
    init = pkg / "__init__.py"
    body = (f'"""particles/{{{",".join(FILES)}}}.py of {rev} (benchmarks/baseline.py)."""\n'
            f"from . import fcm_kernels\nfrom .mobility import Mobility\nfrom .stokes import StokesSolver\n"
            f"rev = {rev!r}\n")
    if not init.exists() or init.read_text() != body:
        init.write_text(body)
    if str(cache) not in sys.path:
        sys.path.insert(0, str(cache))
    return importlib.import_module(name)
