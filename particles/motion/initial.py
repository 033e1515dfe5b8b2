"""Initial state of the paper (Sec. 2): particle count, random placement, inflation.

Composition: the count of each species is the integer nearest to
phi_species V_channel / (4/3 pi a^3), with V_channel = L_x H_y L_z; the volume
fraction actually obtained is reported (it is what the run has, not phi_B).
Bidisperse: a_L = 1, a_S = lambda, phi_S = beta phi_B, phi_L = (1 - beta) phi_B.

Placement: centres uniform in the box with radii 0.85 a_i (clear of the walls),
then overlap removal while the radii grow linearly to a_i over ``inflation_steps``
steps (the paper's 1000), followed by relaxation at full size until no pair is
closer than R_ref = 2.01 abar and no centre closer than 1.005 a_i to a wall: the
run starts without any active contact. Overlap removal is overdamped: each step
moves the two members of an overlapping pair apart along their line of centres by
half the overlap each (times a relaxation factor), and a particle overlapping a
wall back by its overlap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..fcm.box import Box, min_image
from ..fcm.cells import NeighbourList
from .contact import R_REF_FACTOR

SPECIES_NAMES = ("large", "small")


@dataclass(frozen=True)
class Composition:
    """Particle radii and species (0 = large / monodisperse, 1 = small), large first."""

    radii: np.ndarray
    species: np.ndarray
    n_large: int
    n_small: int
    phi: float
    phi_large: float
    phi_small: float

    @property
    def n(self):
        return self.n_large + self.n_small

    @property
    def beta(self):
        return self.phi_small / self.phi if self.phi > 0 else 0.0

    def report(self):
        """One-line description with the exact counts and volume fractions."""
        if self.n_small == 0:
            return f"N = {self.n}, phi = {self.phi:.6f}"
        return (f"N = {self.n} (large {self.n_large}, small {self.n_small}), "
                f"phi = {self.phi:.6f} (large {self.phi_large:.6f}, small {self.phi_small:.6f}), "
                f"beta = {self.beta:.6f}")


def composition(lx, ly, lz, phi_b, kind="monodisperse", lam=1.0, beta=0.0):
    """Counts whose volume fraction is nearest phi_B in the channel L_x x H_y x L_z."""
    volume = lx * ly * lz
    v_large = 4.0 / 3.0 * math.pi
    if kind == "monodisperse":
        n_large, n_small, lam = int(round(phi_b * volume / v_large)), 0, 1.0
    elif kind == "bidisperse":
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"lambda = {lam} outside (0, 1]")
        v_small = v_large * lam**3
        n_large = int(round((1.0 - beta) * phi_b * volume / v_large))
        n_small = int(round(beta * phi_b * volume / v_small))
    else:
        raise ValueError(f"unknown suspension kind {kind!r}")
    radii = np.concatenate([np.ones(n_large), np.full(n_small, float(lam))])
    species = np.concatenate([np.zeros(n_large, np.int64), np.ones(n_small, np.int64)])
    phi_large = n_large * v_large / volume
    phi_small = n_small * v_large * lam**3 / volume
    return Composition(radii, species, n_large, n_small, phi_large + phi_small,
                       phi_large, phi_small)


@numba.njit(cache=True)
def _push_apart(pos, reach, lengths, periodic, walls, pairs, npairs, relax):
    """One Jacobi sweep of overlap removal; returns the largest overlap before it."""
    n = pos.shape[0]
    disp = np.zeros((n, 3))
    worst = 0.0
    d = np.empty(3)
    for p in range(npairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        r2 = min_image(pos, i, pos, j, lengths, periodic, d)
        s = reach[i] + reach[j]
        if r2 >= s * s:
            continue
        r = math.sqrt(r2)
        ov = s - r
        if ov > worst:
            worst = ov
        if r < 1e-12:
            d[0], d[1], d[2], r = 1.0, 0.0, 0.0, 1.0
        for k in range(3):
            shift = 0.5 * relax * ov * d[k] / r
            disp[i, k] += shift
            disp[j, k] -= shift
    for i in range(n):
        if walls:
            lo = reach[i] - pos[i, 1]
            hi = pos[i, 1] - (lengths[1] - reach[i])
            if lo > 0.0:
                disp[i, 1] += lo
                worst = max(worst, lo)
            if hi > 0.0:
                disp[i, 1] -= hi
                worst = max(worst, hi)
        for k in range(3):
            pos[i, k] += disp[i, k]
            if periodic[k]:
                pos[i, k] -= lengths[k] * np.floor(pos[i, k] / lengths[k])
    return worst


def random_start(comp, lengths, walls, seed, inflation_steps=1000, start_scale=0.85,
                 tol=1e-9, max_relax=20000):
    """Positions (N, 3) after random placement at 0.85 a_i and inflation to a_i.

    Raises RuntimeError if the relaxation at full size does not remove every
    overlap (with R_ref as contact distance) within ``max_relax`` sweeps.
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    periodic = Box.from_lengths(lengths, walls).periodic
    radii = comp.radii
    rng = np.random.default_rng(seed)
    n = radii.size
    pos = rng.random((n, 3)) * lengths
    if walls:
        r0 = start_scale * radii
        pos[:, 1] = r0 + rng.random(n) * (lengths[1] - 2.0 * r0)
    target = 0.5 * R_REF_FACTOR * radii
    nl = NeighbourList(lengths, periodic, 2.0 * target.max(), skin=0.3 * radii.max(),
                       capacity=8 * n + 16)
    steps = max(int(inflation_steps), 1)
    for k in range(steps):
        reach = (start_scale + (1.0 - start_scale) * (k + 1) / steps) * target
        nl.update(pos)
        _push_apart(pos, reach, lengths, periodic, walls, nl.pairs, nl.npairs, 0.5)
    for _ in range(max_relax):
        nl.update(pos)
        worst = _push_apart(pos, target * (1.0 + tol), lengths, periodic, walls,
                            nl.pairs, nl.npairs, 1.0)
        if worst <= tol * target.min():
            return pos
    raise RuntimeError(f"overlap removal did not converge at phi = {comp.phi:.4f}")


def minimum_gaps(pos, radii, lengths, walls):
    """(min r_ij / (2 abar_ij), min d_i / a_i) over all pairs and walls (O(N) with cells)."""
    lengths = np.asarray(lengths, dtype=np.float64)
    box = Box.from_lengths(lengths, walls)
    nl = NeighbourList(lengths, box.periodic, 2.0 * radii.max(), skin=0.5, capacity=8 * len(radii))
    nl.build(pos)
    p = nl.active_pairs()
    pair_min = np.inf
    if len(p):
        d = box.minimum_image(pos[p[:, 0]] - pos[p[:, 1]], copy=False)
        r = np.linalg.norm(d, axis=1)
        pair_min = float(np.min(r / (radii[p[:, 0]] + radii[p[:, 1]])))
    wall_min = np.inf
    if walls:
        wall_min = float(np.min(np.minimum(pos[:, 1], lengths[1] - pos[:, 1]) / radii))
    return pair_min, wall_min
