"""The torch run's check before work: the device exists and holds the FCM problem and, with
lubrication, the lubrication operator (one-line BackendError; nothing is allocated or written)."""

from __future__ import annotations

import numpy as np

from . import torch_fcm
from ..fcm.fcm_kernels import grid_setup
from ..fcm.stokes import StokesGrid
from .torch_lubrication import PLANNED_PAIRS_PER_SPHERE, check_lubrication_memory

__all__ = ["preflight"]


def preflight(box, radii, grid_spacing=None, support=4.0, device="cpu", precision="float64", chunk=None,
              lubrication=False):
    """Check, before anything is allocated or written, that a torch-backend Mobility of these
    arguments can run on ``device``: the device exists and has the memory (one-line BackendError);
    with ``lubrication`` also for the lubrication operator at PLANNED_PAIRS_PER_SPHERE pairs per
    sphere (particles.backends.torch_lubrication; each step checks its actual pairs again)."""
    dev = torch_fcm.resolve_device(device)
    radii = np.atleast_1d(np.asarray(radii, dtype=np.float64))
    spacing, rmax = grid_setup(radii, grid_spacing, float(support))
    g = StokesGrid(box, spacing, rmax)
    half = int(max(np.ceil(rmax / h - 1e-12) for h in g.spacing))
    need = torch_fcm.memory_estimate(g, radii.size, 2 * half + 1, precision, dev.type, chunk)
    free = torch_fcm.device_free_bytes(dev)
    torch_fcm.check_memory(need, free, dev)
    if lubrication:
        check_lubrication_memory(radii.size, PLANNED_PAIRS_PER_SPHERE * radii.size, dev,
                                 None if free is None else max(free - need, 0))
