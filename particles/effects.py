"""Force effects of the FCM dynamics: each one object with everything the step needs of it.

An effect supplies, for the positions it is given,

- ``__call__(pos, forces, stress) -> active``: its forces (added into ``forces``) and their
  stress (into ``stress``) for the velocity evaluation;
- ``linearise(y, stiff)``: its forces at ``y`` into ``stiff.forces`` and its normal stiffness
  B = -dF/dY into ``stiff`` (``Stiffness``: per listed pair a unit vector and a stiffness, per
  particle a wall-normal stiffness), which the IMEX Newton step of ``particles.dynamics`` solves
  with;
- ``guard(pos, disp, h, mobility) -> ratio``: its term of the step guard (> 1 refuses the step):
  how far a displacement moves particles into its force range against what the step may, and
  h k m against the AB2 stability bound (m = ``mobility``; 0 with the IMEX scheme).

The step sums the effects it was given (in a fixed order: pair contact, then wall contact), so a
new effect is a new class here, not an edit of the guard, the Newton step and the evaluation.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .box import Box, image_component, min_image
from .contact import R_REF_FACTOR, contact_force_stiffness, pair_contact_forces, wall_contact_forces

__all__ = ["Stiffness", "PairContact", "WallContact", "build_force_effects"]


class Stiffness:
    """Forces and the linearised normal stiffness of the effects at one set of positions."""

    def __init__(self, n, npairs):
        self.forces = np.zeros((n, 3))
        self.unit = np.zeros((max(npairs, 1), 3))
        self.kn = np.zeros(max(npairs, 1))
        self.kw = np.zeros(n)

    def reset(self):
        self.forces[:] = 0.0
        self.kn[:] = 0.0
        self.kw[:] = 0.0


@numba.njit(cache=True)
def wall_force_stiffness(d, a, f_ref, r_ref_factor):
    """Mirror-image wall law at centre-wall distance d: (|F| = f(2 d), |d f(2 d) / dd|)."""
    f, k = contact_force_stiffness(2.0 * d, a, f_ref, r_ref_factor)
    return f, 2.0 * k


@numba.njit(cache=True)
def _linearise_pairs(y, radii, lengths, periodic, pairs, npairs, f_ref, r_ref_factor, forces, unit, kn):
    """Eq. 1 pair forces at ``y`` and the normal stiffness kn (unit vector unit) of every listed
    pair; the tangential part f / r of the stiffness is dropped."""
    d = np.empty(3)
    for p in range(npairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        r2 = min_image(y, i, y, j, lengths, periodic, d)
        abar = 0.5 * (radii[i] + radii[j])
        kn[p] = 0.0
        if r2 >= (r_ref_factor * abar) ** 2:
            continue
        r = math.sqrt(r2)
        f, kn[p] = contact_force_stiffness(r, abar, f_ref, r_ref_factor)
        for k in range(3):
            unit[p, k] = d[k] / r
            forces[i, k] += f * d[k] / r
            forces[j, k] -= f * d[k] / r


@numba.njit(cache=True)
def _linearise_walls(y, radii, ly, f_ref, r_ref_factor, forces, kw):
    """Mirror-image wall forces at ``y`` and their wall-normal stiffness kw."""
    for i in range(y.shape[0]):
        a = radii[i]
        f_lo, k_lo = wall_force_stiffness(y[i, 1], a, f_ref, r_ref_factor)
        f_hi, k_hi = wall_force_stiffness(ly - y[i, 1], a, f_ref, r_ref_factor)
        forces[i, 1] += f_lo - f_hi
        kw[i] = k_lo + k_hi


@numba.njit(cache=True)
def _guard_pairs(pos, disp, radii, lengths, periodic, pairs, npairs, width_pair, frac, h, f_ref, mobility):
    """Largest of (approach / allowed) over pairs that end inside the force range, and of h k m
    over active contacts (k the free-draining relative stiffness of Eq. 1)."""
    worst = 0.0
    r_ref_factor = 2.0 + width_pair
    for p in range(npairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        r2 = 0.0
        rn2 = 0.0
        for k in range(3):
            dk = image_component(pos[i, k] - pos[j, k], lengths[k], periodic[k])
            dn = dk + disp[i, k] - disp[j, k]
            r2 += dk * dk
            rn2 += dn * dn
        abar = 0.5 * (radii[i] + radii[j])
        r_ref = r_ref_factor * abar
        if rn2 < r_ref * r_ref:
            approach = math.sqrt(r2) - math.sqrt(rn2)
            worst = max(worst, approach / (frac * width_pair * abar))
        r2 = min(r2, rn2)
        if r2 < r_ref * r_ref:
            dfdr = contact_force_stiffness(math.sqrt(r2), abar, f_ref, r_ref_factor)[1]
            k_rel = dfdr * (1.0 / radii[i] + 1.0 / radii[j]) / (6.0 * math.pi)
            worst = max(worst, h * k_rel * mobility)
    return worst


@numba.njit(cache=True)
def _guard_walls(pos, disp, radii, ly, width_pair, frac, h, f_ref, mobility):
    """The same for the walls (force range 1.005 a_i, allowance ``frac`` x 0.005 a_i)."""
    worst = 0.0
    width_wall = 0.5 * width_pair
    r_ref_factor = 2.0 + width_pair
    for i in range(pos.shape[0]):
        a = radii[i]
        zone = (1.0 + width_wall) * a
        y_new = pos[i, 1] + disp[i, 1]
        if y_new < zone and disp[i, 1] < 0.0:
            worst = max(worst, -disp[i, 1] / (frac * width_wall * a))
        if ly - y_new < zone and disp[i, 1] > 0.0:
            worst = max(worst, disp[i, 1] / (frac * width_wall * a))
        d = min(pos[i, 1], ly - pos[i, 1], y_new, ly - y_new)
        if d < zone:
            dfdd = wall_force_stiffness(d, a, f_ref, r_ref_factor)[1]
            worst = max(worst, h * dfdd / (6.0 * math.pi * a) * mobility)
    return worst


class PairContact:
    """Eq. 1 between all pairs of the neighbour list (``nlist``, shared with the step)."""

    name = "contact"

    def __init__(self, radii, lengths, periodic, nlist, f_ref, guard_fraction=1.0):
        self.box = Box.from_lengths(lengths, walls=not periodic[1])
        self.radii, self.lengths, self.periodic = radii, lengths, self.box.periodic
        self.nlist, self.f_ref, self.guard_fraction = nlist, f_ref, guard_fraction

    def __call__(self, pos, forces, stress):
        nl = self.nlist
        return pair_contact_forces(pos, self.radii, self.lengths, self.periodic, nl.pairs, nl.npairs,
                                   self.f_ref, R_REF_FACTOR, forces, stress)

    def linearise(self, y, stiff):
        nl = self.nlist
        _linearise_pairs(y, self.radii, self.lengths, self.periodic, nl.pairs, nl.npairs, self.f_ref,
                         R_REF_FACTOR, stiff.forces, stiff.unit, stiff.kn)

    def guard(self, pos, disp, h, mobility):
        nl = self.nlist
        return _guard_pairs(pos, disp, self.radii, self.lengths, self.periodic, nl.pairs, nl.npairs,
                            R_REF_FACTOR - 2.0, self.guard_fraction, h, self.f_ref, mobility)


class WallContact:
    """Eq. 1 with the mirror image in the walls y = 0 and y = H_y."""

    name = "wall_contact"

    def __init__(self, radii, ly, f_ref, guard_fraction=1.0):
        self.radii, self.ly, self.f_ref, self.guard_fraction = radii, float(ly), f_ref, guard_fraction

    def __call__(self, pos, forces, stress):
        return wall_contact_forces(pos, self.radii, self.ly, self.f_ref, R_REF_FACTOR, forces, stress)

    def linearise(self, y, stiff):
        _linearise_walls(y, self.radii, self.ly, self.f_ref, R_REF_FACTOR, stiff.forces, stiff.kw)

    def guard(self, pos, disp, h, mobility):
        return _guard_walls(pos, disp, self.radii, self.ly, R_REF_FACTOR - 2.0, self.guard_fraction, h,
                            self.f_ref, mobility)


def build_force_effects(config, radii, nlist):
    """The force effects a scene names, in a fixed order."""
    effects = []
    if "contact" in config.effects:
        gf = getattr(config, "guard_fraction", 1.0)
        effects.append(PairContact(radii, config.lengths, config.box.periodic, nlist, config.f_ref, gf))
        if config.walls:
            effects.append(WallContact(radii, config.H_y, config.f_ref, gf))
    return effects
