"""Force effects as objects: forces, IMEX stiffness and guard term of each agree with each other."""

import math

import numpy as np
import pytest

from particles.fcm.cells import NeighbourList
from particles.motion.contact import R_REF_FACTOR
from particles.motion.dynamics import SimConfig, Stepper, imex_newton
from particles.motion.effects import PairContact, Stiffness, WallContact, build_force_effects


def _touching(n_pairs=6, seed=3):
    """Pairs of spheres inside the contact range and spheres inside the wall range."""
    rng = np.random.default_rng(seed)
    pos, radii = [], []
    for k in range(n_pairs):
        c = np.array([1.5 + 3.0 * k, 4.0, 5.0])
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        r = 2.0 * (1.0 + 0.004 * rng.random())
        pos += [c - 0.5 * r * u, c + 0.5 * r * u]
        radii += [1.0, 1.0]
    pos += [[2.0, 1.003, 2.0], [9.0, 8.0 - 1.002, 8.0]]
    radii += [1.0, 1.0]
    return np.array(pos), np.array(radii)


def _effects(radii, lengths):
    periodic = np.array([True, False, True])
    nl = NeighbourList(lengths, periodic, R_REF_FACTOR * radii.max(), 0.2, capacity=4 * len(radii) + 16)
    return nl, [PairContact(radii, lengths, periodic, nl, 1.0), WallContact(radii, lengths[1], 1.0)]


def test_stiffness_is_minus_the_derivative_of_the_forces():
    pos, radii = _touching()
    lengths = np.array([20.0, 8.0, 10.0])
    nl, effects = _effects(radii, lengths)
    nl.build(pos)
    stiff = Stiffness(len(radii), nl.npairs)
    for e in effects:
        e.linearise(pos, stiff)
    forces = np.zeros_like(pos)
    for e in effects:
        e(pos, forces, np.zeros((len(radii), 3, 3)))
    assert np.allclose(stiff.forces, forces, rtol=1e-12, atol=1e-12)
    # normal pair stiffness: the force along the line of centres against the separation
    active = 0
    for p in range(nl.npairs):
        if stiff.kn[p] == 0.0:
            continue
        active += 1
        i, j = nl.pairs[p]
        eps = 1e-7
        fs = []
        for sgn in (1.0, -1.0):  # central difference
            moved = pos.copy()
            moved[i] += sgn * eps * stiff.unit[p]
            f = np.zeros_like(pos)
            effects[0](moved, f, np.zeros((len(radii), 3, 3)))
            fs.append(f[i] @ stiff.unit[p])
        dfn = (fs[0] - fs[1]) / (2 * eps)
        assert -dfn == pytest.approx(stiff.kn[p], rel=1e-4)
    assert active >= 4
    # wall-normal stiffness
    for i in (len(radii) - 2, len(radii) - 1):
        eps = 1e-8
        fs = []
        for sgn in (1.0, -1.0):
            moved = pos.copy()
            moved[i, 1] += sgn * eps
            f = np.zeros_like(pos)
            effects[1](moved, f, np.zeros((len(radii), 3, 3)))
            fs.append(f[i, 1])
        assert -(fs[0] - fs[1]) / (2 * eps) == pytest.approx(stiff.kw[i], rel=1e-4)
        assert stiff.kw[i] > 0


def test_the_imex_newton_solves_the_implicit_equation_of_the_effects():
    """alpha d - h M0 F(pos + d) = rhs to the Newton tolerance, F evaluated by the effects' own call."""
    pos, radii = _touching()
    lengths = np.array([20.0, 8.0, 10.0])
    nl, effects = _effects(radii, lengths)
    nl.build(pos)
    rng = np.random.default_rng(0)
    rhs = 1e-3 * rng.normal(size=pos.shape)
    alpha, h, tol = 1.5, 4e-3, 1e-8
    d, its, cgs, ok = imex_newton(effects, pos, rhs, alpha, h, radii, nl.pairs, nl.npairs, tol, 25, 2000)
    assert ok and its >= 2
    f = np.zeros_like(pos)
    for e in effects:
        e(pos + d, f, np.zeros((len(radii), 3, 3)))
    resid = alpha * d - h * f / (6.0 * math.pi * radii[:, None]) - rhs
    assert np.max(np.abs(resid)) < 1e-9


def test_the_step_guard_is_the_largest_term_of_its_effects():
    pos, radii = _touching()
    cfg = SimConfig(L_x=20.0, H_y=8.0, L_z=10.0, f_D=0.144, kind="monodisperse", phi_B=0.1,
                    effects=("walls", "contact"), contact_scheme="explicit")

    class Mobility:  # the guard needs no mobility
        pass

    st = Stepper(cfg, radii, Mobility())
    st.nlist.build(pos)
    disp = np.zeros_like(pos)
    disp[-2, 1] = -0.004          # towards the lower wall, inside its range
    disp[0] += 0.003 * (pos[1] - pos[0])  # a pair closing
    terms = [e.guard(pos, disp, cfg.dt, cfg.contact_mobility) for e in st.force_effects]
    assert [e.name for e in st.force_effects] == ["contact", "wall_contact"]
    assert st._guard(pos, disp, cfg.dt) == max(terms) and min(terms) > 0
    # without contact there is no effect and no guard term
    free = Stepper(SimConfig(L_x=20.0, H_y=8.0, L_z=10.0, f_D=0.144, kind="monodisperse", phi_B=0.1,
                             effects=("walls",)), radii, Mobility())
    assert free.force_effects == [] and free._guard(pos, disp, cfg.dt) == 0.0
    assert [e.name for e in build_force_effects(cfg, radii, st.nlist)] == ["contact", "wall_contact"]
