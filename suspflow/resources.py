"""Resource limits checked before work: a run that cannot fit in this machine's memory is refused
with a one-line error naming the estimate (instead of allocating until the machine gives up)."""

from __future__ import annotations

from continuum.memory import machine_memory, memory_problem  # noqa: F401  (one copy, continuum.memory)


def check_memory(scene, section, need, what, allowed):
    """Raise the scene's one-line error when ``need`` bytes exceed this machine's memory."""
    from .schema import SceneError

    problem = memory_problem(need, what, allowed)
    if problem:
        raise SceneError(f"{scene.path}: [{section}] {problem}")


def device_problem(device):
    """Why torch ``device`` cannot be used here ("cuda" without a CUDA device), else None: one check for
    a scene's key and a command's --device, made before any work."""
    if device != "cuda":
        return None
    import torch

    return None if torch.cuda.is_available() else "no CUDA device is available here"


def check_device(scene, section, device):
    """Raise the scene's one-line error when ``device`` cannot be used here."""
    from .schema import SceneError, fmt

    problem = device_problem(device)
    if problem:
        raise SceneError(f"{scene.path}: [{section}] device = {fmt(device)}: {problem}; allowed: \"cpu\"")
