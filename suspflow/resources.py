"""Resource limits checked before work: a run that cannot fit in this machine's memory is refused
with a one-line error naming the estimate (instead of allocating until the machine gives up)."""

from __future__ import annotations

import os


def machine_memory():
    """Physical memory of this machine in bytes (or of its cgroup, when that is smaller)."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for f in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(f) as fh:
                v = fh.read().strip()
        except OSError:
            continue
        if v.isdigit():
            total = min(total, int(v))
    return total


def check_memory(scene, section, need, what, allowed):
    """Raise the scene's one-line error when ``need`` bytes exceed this machine's memory."""
    from .schema import SceneError

    have = machine_memory()
    if need > have:
        raise SceneError(f"{scene.path}: [{section}] would need about {need / 2**30:.3g} GiB ({what}), more than "
                         f"this machine's {have / 2**30:.3g} GiB; allowed: {allowed}")
