"""Simulation box: a channel with no-slip walls at y = 0 and y = H_y, or a triply periodic box.

Axes follow docs/physics.md section 1: x spanwise (periodic, length L_x), y wall-normal
(walls at 0 and H_y, or periodic), z streamwise (periodic, length L_z). Lengths are
in units of the particle radius a; the names are the paper's (and the scenes').
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """Box L_x x H_y x L_z; ``walls=True`` puts no-slip walls at y = 0 and y = H_y."""

    L_x: float
    H_y: float
    L_z: float
    walls: bool = True

    def __post_init__(self):
        for name in ("L_x", "H_y", "L_z"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f"Box.{name} must be a positive length, got {value!r}")

    @property
    def lengths(self) -> np.ndarray:
        return np.array([self.L_x, self.H_y, self.L_z])

    @property
    def volume(self) -> float:
        return self.L_x * self.H_y * self.L_z

    def wrap(self, positions: np.ndarray) -> np.ndarray:
        """Positions folded into the periodic directions (y too when there are no walls)."""
        p = np.array(positions, dtype=np.float64, copy=True)
        p[:, 0] %= self.L_x
        p[:, 2] %= self.L_z
        if not self.walls:
            p[:, 1] %= self.H_y
        return p
