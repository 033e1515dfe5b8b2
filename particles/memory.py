"""Memory of an FCM run on the host, estimated from the box alone (before anything is allocated).

The torch backend's device memory is estimated beside its kernels (particles.backends.torch_fcm.memory_estimate,
particles.backends.torch_lubrication.lubrication_bytes), where it is checked against the device's free memory.
"""

from __future__ import annotations

import math

#: Rough upper bounds of the memory per Stokes grid point (velocity, force and spectra, FFTW work
#: arrays, the wall solver) and per particle (kernel weights of the spreading and neighbour lists).
BYTES_PER_GRID_POINT = 512
BYTES_PER_PARTICLE = 64 * 1024


def run_bytes(cfg):
    """(bytes, particles, grid points) a run of ``cfg`` (a SimConfig) needs on the host: the particle
    count of its volume fraction in the box (unrounded) and the grid points at its grid_spacing
    (H_y / h + 8 planes in y)."""
    vol = cfg.L_x * cfg.H_y * cfg.L_z
    unit = 4.0 / 3.0 * math.pi
    if cfg.kind == "bidisperse":
        lam, beta = cfg.lam, cfg.beta
        n = cfg.phi_B * vol / unit * ((1 - beta) + beta / lam**3)
    else:
        n = cfg.phi_B * vol / unit
    h = cfg.grid_spacing
    n_grid = (cfg.L_x / h) * (cfg.H_y / h + 8) * (cfg.L_z / h)
    return n_grid * BYTES_PER_GRID_POINT + n * BYTES_PER_PARTICLE, n, n_grid
