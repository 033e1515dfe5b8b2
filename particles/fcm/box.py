"""Simulation box: a channel with no-slip walls at y = 0 and y = H_y, or a triply periodic box.

Axes follow docs/physics.md section 1: x spanwise (periodic, length L_x), y wall-normal
(walls at 0 and H_y, or periodic), z streamwise (periodic, length L_z). Lengths are
in units of the particle radius a; the names are the paper's (and the scenes').
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def image_component(dk, length, periodic):
    """One component of the minimum-image displacement: dk - L rint(dk / L) on a periodic axis
    (round half to even), dk unchanged otherwise. The Numba form of :meth:`Box.minimum_image`."""
    if periodic:
        return dk - length * np.rint(dk / length)
    return dk


@numba.njit(cache=True, inline="always")
def min_image(a, i, b, j, lengths, periodic, d):
    """d = a[i] - b[j], minimum image along the periodic axes (:func:`image_component`); returns |d|^2."""
    r2 = 0.0
    for k in range(3):
        dk = image_component(a[i, k] - b[j, k], lengths[k], periodic[k])
        d[k] = dk
        r2 += dk * dk
    return r2


_EDGES = {}


def _device_edges(lengths, like):
    """The box edges as a tensor of ``like``'s dtype and device (kept: a transfer per call would
    cost more than the fold); made with ``like.new_tensor``, so this module never imports torch."""
    key = (lengths, like.device, like.dtype)
    edges = _EDGES.get(key)
    if edges is None:
        if len(_EDGES) >= 32:
            _EDGES.clear()
        edges = _EDGES[key] = like.new_tensor(lengths)
    return edges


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
    def periodic(self) -> np.ndarray:
        """Periodic flags per axis (x, y, z): (True, not walls, True)."""
        return np.array([True, not self.walls, True])

    @classmethod
    def from_lengths(cls, lengths, walls: bool) -> "Box":
        """The box of edges ``lengths = (L_x, H_y, L_z)``."""
        lx, hy, lz = (float(v) for v in lengths)
        return cls(lx, hy, lz, walls=bool(walls))

    def minimum_image(self, d, copy: bool = True):
        """Displacements ``d`` (..., 3) folded to the minimum image on the periodic axes,
        d_k - L_k rint(d_k / L_k) (round half to even, as :func:`image_component`); the
        wall-normal component is left alone with walls. Takes NumPy arrays and torch tensors
        (the edges then a tensor on d's device: a true division on CUDA too, where a Python
        scalar divisor becomes a reciprocal multiply); ``copy=False`` folds ``d`` in place."""
        if isinstance(d, np.ndarray) or not hasattr(d, "clone"):
            d = np.array(d, dtype=np.float64) if copy else d
            edges = np.asarray(self.lengths, dtype=np.float64)
        else:
            d = d.clone() if copy else d
            edges = _device_edges((float(self.L_x), float(self.H_y), float(self.L_z)), d)
        for k, periodic in enumerate(self.periodic):
            if periodic:
                d[..., k] -= edges[k] * (d[..., k] / edges[k]).round()
        return d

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
