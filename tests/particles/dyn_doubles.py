"""Test double for the FCM mobility (tests only): free-draining spheres in Poiseuille flow.

Runs with it set contact_mobility = 1 (free draining has no hydrodynamic reduction of
the relative mobility at contact, which the guard's stability bound assumes).

V_n = F_n / (6 pi a_n) + u_z(Y_n) e_z with u_z = f^D y (H_y - y) / 2 (walls), no
hydrodynamic interactions and no stresslets. Same ``solve`` signature as
``particles.Mobility``.
"""

from types import SimpleNamespace

import numpy as np


class FreeDrainingMobility:
    def __init__(self, config, radii):
        self.radii = np.asarray(radii, dtype=float)
        self.H_y = config.H_y
        self.walls = config.walls

    def solve(self, positions, forces, torques=None, body_force=None, stresslet_guess=None, rotations=True):
        v = forces / (6.0 * np.pi * self.radii[:, None])
        if body_force is not None and self.walls:
            y = positions[:, 1]
            v[:, 2] += body_force[2] * y * (self.H_y - y) / 2.0
        n = len(self.radii)
        return SimpleNamespace(velocities=v, rotations=np.zeros((n, 3)),
                               stresslets=np.zeros((n, 3, 3)), iterations=0, timings={})


def free_draining(config, radii):
    return FreeDrainingMobility(config, radii)


#: A small walled channel for runs with the free-draining double (SimConfig keywords).
FD_CONFIG = dict(L_x=10.0, H_y=10.0, L_z=10.0, f_D=0.1152, dt=4e-3, strain=5.0, output_every=0.02,
                 checkpoint_every=0.1, contact_mobility=1.0, seed=2)
