"""particles: Force Coupling Method simulator (docs/physics.md section 2).

Core API::

    box = Box(L_x, H_y, L_z, walls=True)               # walls at y = 0 and y = H_y
    mob = Mobility(box, radii, grid_spacing=1/3, stresslets=True, tol=1e-2)
    res = mob.solve(positions, forces, torques=None, body_force=(0, 0, f))
    res.velocities, res.rotations, res.stresslets      # (N, 3), (N, 3), (N, 3, 3)
"""

import os

# Numba's OpenMP threads spin after each parallel region by default, starving FFTW's own
# threads that run between the kernels (measured: a 40x slower solve on 2 cores). Let
# them sleep instead, unless the user chose a policy.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .fcm.box import Box  # noqa: E402
from .fcm.mobility import FluidField, Mobility, MobilityResult  # noqa: E402
from .fcm.stokes import StokesGrid, StokesSolver  # noqa: E402

__all__ = ["Box", "Mobility", "MobilityResult", "FluidField", "StokesSolver", "StokesGrid"]
