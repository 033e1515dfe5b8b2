"""Short-range repulsive contact force of the paper's Eq. 1, between pairs and with walls.

For two spheres of radii a_i, a_j with centre distance r and abar = (a_i + a_j)/2,

    |F| = 6 pi mu abar F_ref ((R_ref^2 - r^2) / (R_ref^2 - 4 abar^2))^6,   r <= R_ref = 2.01 abar,

zero beyond R_ref, directed along the line of centres and repulsive (docs/physics.md
section 2 reads the printed sign as the force on i). A wall acts as the particle's
mirror image: r = 2 d with d the centre-wall distance, abar = a_i, along the wall
normal. Units: mu = 1, lengths in a_L, forces in mu a_L^2 gdot units of the run.

Contact stress of particle n (each particle takes half of each pair's virial):

    S^C_n = -(1/2) sum_m r_nm (x) F_nm,    r_nm = Y_n - Y_m,  F_nm the force on n,

and for a wall the particle takes the half of the virial of its mirror pair,
-(1/2)(2 d n)(x) F = -d n (x) F. Repulsion gives a compressive (negative) stress;
the contact pressure is Pi = -(1/3) tr S^C (Eq. 4).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..fcm.box import min_image

F_REF = 100.0
R_REF_FACTOR = 2.01


def contact_law(r, abar, f_ref, r_ref_factor):
    """Eq. 1: (|F|, -d|F|/dr) at centre distance r for mean radius abar, both zero at and beyond
    R_ref = r_ref_factor abar: the one definition of the law, for both backends. Plain arithmetic,
    the cutoff made by the positive part (g + |g|) / 2 of g = R_ref^2 - r^2 (exactly g inside,
    +0 outside), so the same source runs on Numba scalars (:func:`contact_force_stiffness`) and on
    torch tensors (particles.backends.torch_effects)."""
    r_ref = r_ref_factor * abar
    den = r_ref * r_ref - 4.0 * abar * abar
    g = r_ref * r_ref - r * r
    x = 0.5 * (g + abs(g)) / den
    x2 = x * x
    c = 6.0 * math.pi * abar * f_ref
    return c * x2 * x2 * x2, c * 6.0 * x2 * x2 * x * 2.0 * r / den


#: (|F|, -d|F|/dr) of Eq. 1 (:func:`contact_law`) for the Numba kernels: the force and the normal
#: stiffness that the IMEX step and the guard's stability rule use.
contact_force_stiffness = numba.njit(cache=True, inline="always")(contact_law)


@numba.njit(cache=True, inline="always")
def contact_force_magnitude(r, abar, f_ref, r_ref_factor):
    """Eq. 1 magnitude (repulsive, >= 0) at centre distance r for mean radius abar."""
    return contact_force_stiffness(r, abar, f_ref, r_ref_factor)[0]


@numba.njit(cache=True)
def pair_contact_forces(pos, radii, lengths, periodic, pairs, npairs, f_ref, r_ref_factor,
                        forces, stress):
    """Add Eq. 1 pair forces (N, 3) and contact stresses (N, 3, 3) for a half pair list.

    ``lengths`` are the box edges (x, y, z) and ``periodic`` flags the periodic axes
    (minimum image). Returns the number of pairs inside the force range.
    """
    active = 0
    d = np.empty(3)
    for p in range(npairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        r2 = min_image(pos, i, pos, j, lengths, periodic, d)
        abar = 0.5 * (radii[i] + radii[j])
        r_ref = r_ref_factor * abar
        if r2 >= r_ref * r_ref:
            continue
        r = math.sqrt(r2)
        fmag = contact_force_magnitude(r, abar, f_ref, r_ref_factor)
        active += 1
        for k in range(3):
            fk = fmag * d[k] / r
            forces[i, k] += fk
            forces[j, k] -= fk
            for m in range(3):
                s = -0.5 * d[m] * fk
                stress[i, m, k] += s
                stress[j, m, k] += s
    return active


@numba.njit(cache=True)
def wall_contact_forces(pos, radii, ly, f_ref, r_ref_factor, forces, stress):
    """Add the mirror-image contact force of the walls y = 0 and y = ly.

    Returns the number of particle-wall contacts inside the force range.
    """
    active = 0
    n = pos.shape[0]
    for i in range(n):
        a = radii[i]
        d_lo = pos[i, 1]
        d_hi = ly - pos[i, 1]
        f_lo = contact_force_magnitude(2.0 * d_lo, a, f_ref, r_ref_factor)
        f_hi = contact_force_magnitude(2.0 * d_hi, a, f_ref, r_ref_factor)
        if f_lo > 0.0:
            active += 1
            forces[i, 1] += f_lo
            stress[i, 1, 1] -= d_lo * f_lo
        if f_hi > 0.0:
            active += 1
            forces[i, 1] -= f_hi
            stress[i, 1, 1] -= d_hi * f_hi
    return active


def contact_pressure(stress):
    """Eq. 4: Pi = -(1/3) tr S^C for contact stresses of shape (..., 3, 3)."""
    return -np.trace(stress, axis1=-2, axis2=-1) / 3.0
