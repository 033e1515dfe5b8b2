"""Resource limits checked before work: a run that cannot fit in this machine's memory is refused
with a one-line error naming the estimate (instead of allocating until the machine gives up)."""

from __future__ import annotations

from continuum.profiles import machine_memory  # noqa: F401  (one copy, in the engine that reads data files)


def check_memory(scene, section, need, what, allowed):
    """Raise the scene's one-line error when ``need`` bytes exceed this machine's memory."""
    from .schema import SceneError

    have = machine_memory()
    if need > have:
        raise SceneError(f"{scene.path}: [{section}] would need about {need / 2**30:.3g} GiB ({what}), more than "
                         f"this machine's {have / 2**30:.3g} GiB; allowed: {allowed}")
