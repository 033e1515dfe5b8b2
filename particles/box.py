"""Simulation box: a channel with no-slip walls at y = 0 and y = ly, or a triply periodic box.

Axes follow docs/physics.md section 1: x spanwise (periodic, length lx), y wall-normal
(walls at 0 and ly, or periodic), z streamwise (periodic, length lz). Lengths are
in units of the particle radius a.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """Box lx x ly x lz; ``walls=True`` puts no-slip walls at y = 0 and y = ly."""

    lx: float
    ly: float
    lz: float
    walls: bool = True

    def __post_init__(self):
        for name in ("lx", "ly", "lz"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f"Box.{name} must be a positive length, got {value!r}")

    @property
    def lengths(self) -> np.ndarray:
        return np.array([self.lx, self.ly, self.lz])

    @property
    def volume(self) -> float:
        return self.lx * self.ly * self.lz

    def wrap(self, positions: np.ndarray) -> np.ndarray:
        """Positions folded into the periodic directions (y too when there are no walls)."""
        p = np.array(positions, dtype=np.float64, copy=True)
        p[:, 0] %= self.lx
        p[:, 2] %= self.lz
        if not self.walls:
            p[:, 1] %= self.ly
        return p
