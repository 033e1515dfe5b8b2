"""Contact law (Eq. 1), neighbour lists and the initial state."""

import math

import numpy as np
import pytest

from particles.fcm.cells import NeighbourList
from particles.motion.contact import (contact_force_magnitude, contact_pressure, pair_contact_forces,
                               wall_contact_forces)
from particles.motion.initial import composition, minimum_gaps, random_start


def brute_pairs(pos, lengths, periodic, rc):
    out = set()
    for i in range(len(pos)):
        d = pos[i + 1:] - pos[i]
        d -= lengths * np.rint(d / lengths) * periodic
        for j in np.nonzero(np.linalg.norm(d, axis=1) < rc)[0]:
            out.add((i, i + 1 + j))
    return out


@pytest.mark.parametrize("abar", [1.0, 0.6, 0.8])
def test_contact_magnitude_values(abar):
    f0 = 6 * math.pi * abar * 100.0
    assert contact_force_magnitude(2 * abar, abar, 100.0, 2.01) == pytest.approx(f0, rel=1e-12)
    assert contact_force_magnitude(2.01 * abar, abar, 100.0, 2.01) == 0.0
    assert contact_force_magnitude(2.5 * abar, abar, 100.0, 2.01) == 0.0
    r = 2.005 * abar
    x = (2.01**2 - 2.005**2) / (2.01**2 - 4)
    assert contact_force_magnitude(r, abar, 100.0, 2.01) == pytest.approx(f0 * x**6, rel=1e-12)
    rs = np.linspace(1.99, 2.01, 50) * abar
    f = [contact_force_magnitude(r, abar, 100.0, 2.01) for r in rs]
    assert np.all(np.diff(f) < 0)


def test_pair_force_repulsive_newton_and_virial():
    pos = np.array([[1.0, 2.0, 3.0], [1.0 + 2.004 * 0.8 / math.sqrt(2), 2.0, 3.0 + 2.004 * 0.8 / math.sqrt(2)]])
    radii = np.array([1.0, 0.6])
    forces = np.zeros((2, 3))
    stress = np.zeros((2, 3, 3))
    pairs = np.array([[0, 1]])
    n = pair_contact_forces(pos, radii, np.array([10.0, 10, 10]), np.array([True, False, True]),
                            pairs, 1, 100.0, 2.01, forces, stress)
    assert n == 1
    rij = pos[0] - pos[1]
    assert np.dot(forces[0], rij) > 0
    np.testing.assert_allclose(forces[0], -forces[1], rtol=0, atol=0)
    mag = contact_force_magnitude(np.linalg.norm(rij), 0.8, 100.0, 2.01)
    np.testing.assert_allclose(np.linalg.norm(forces[0]), mag, rtol=1e-12)
    expect = -0.5 * np.outer(rij, forces[0])
    np.testing.assert_allclose(stress[0], expect, rtol=1e-12)
    np.testing.assert_allclose(stress[1], expect, rtol=1e-12)
    assert np.all(contact_pressure(stress) > 0)


def test_pair_force_minimum_image():
    lengths = np.array([10.0, 10, 10])
    pos = np.array([[0.01, 5, 5], [9.995 - 2.004 + 0.01 + 0.0, 5, 5]])
    pos[1, 0] = (0.01 - 2.004) % 10.0
    forces = np.zeros((2, 3))
    stress = np.zeros((2, 3, 3))
    pair_contact_forces(pos, np.ones(2), lengths, np.array([True, False, True]), np.array([[0, 1]]),
                        1, 100.0, 2.01, forces, stress)
    assert forces[0, 0] > 0 and forces[1, 0] < 0


def test_wall_mirror_image():
    ly = 10.0
    pos = np.array([[1, 1.002, 1], [1, ly - 0.6 * 1.001, 1], [1, 5, 1]])
    radii = np.array([1.0, 0.6, 1.0])
    forces = np.zeros((3, 3))
    stress = np.zeros((3, 3, 3))
    n = wall_contact_forces(pos, radii, ly, 100.0, 2.01, forces, stress)
    assert n == 2
    assert forces[0, 1] == pytest.approx(contact_force_magnitude(2 * 1.002, 1.0, 100.0, 2.01))
    assert forces[1, 1] == pytest.approx(-contact_force_magnitude(2 * 0.6 * 1.001, 0.6, 100.0, 2.01))
    assert np.all(forces[2] == 0)
    assert stress[0, 1, 1] == pytest.approx(-1.002 * forces[0, 1])
    assert np.all(forces[:, [0, 2]] == 0)


@pytest.mark.parametrize("lengths,walls", [((12.0, 12.0, 24.0), True), ((6.0, 9.0, 6.0), False),
                                           ((5.0, 20.0, 30.0), True)])
def test_neighbour_list_matches_brute_force(lengths, walls):
    rng = np.random.default_rng(3)
    lengths = np.array(lengths)
    periodic = np.array([True, not walls, True])
    pos = rng.random((300, 3)) * lengths
    nl = NeighbourList(lengths, periodic, 2.01, 0.2, capacity=4)
    nl.build(pos)
    assert nl.overflows == 1
    got = {tuple(p) for p in nl.active_pairs()}
    assert len(got) == nl.npairs
    assert got == brute_pairs(pos, lengths, periodic, 2.21)
    assert not nl.update(pos + np.array([0.09, 0, 0]))
    assert nl.update(pos + np.array([0.11, 0, 0]))


def test_neighbour_list_rejects_short_periodic_edge():
    with pytest.raises(ValueError, match="shorter than twice"):
        NeighbourList(np.array([4.0, 10.0, 10.0]), np.array([True, False, True]), 2.01, 0.2)


def test_composition_counts_paper():
    c = composition(30, 40, 60, 0.4)
    assert c.n == round(0.4 * 72000 / (4 / 3 * math.pi)) == 6875
    assert c.phi == pytest.approx(6875 * 4 / 3 * math.pi / 72000, rel=1e-14)
    assert abs(c.phi - 0.4) <= 0.5 * (4 / 3 * math.pi) / 72000
    b = composition(30, 40, 30, 0.4, "bidisperse", 0.6, 0.25)
    assert b.n_large == round(0.75 * 0.4 * 36000 / (4 / 3 * math.pi))
    assert b.n_small == round(0.25 * 0.4 * 36000 / (4 / 3 * math.pi * 0.216))
    assert b.phi == pytest.approx((b.n_large + b.n_small * 0.216) * 4 / 3 * math.pi / 36000, rel=1e-14)
    assert np.all(b.radii[: b.n_large] == 1.0) and np.all(b.radii[b.n_large:] == 0.6)
    assert "beta = " in b.report() and "N = " in c.report()
    with pytest.raises(ValueError, match="lambda"):
        composition(10, 10, 10, 0.4, "bidisperse", 1.2, 0.5)


@pytest.mark.parametrize("kind,lam,beta", [("monodisperse", 1.0, 0.0), ("bidisperse", 0.6, 0.5)])
def test_random_start_has_no_contacts(kind, lam, beta):
    lengths = (10.0, 10.0, 10.0)
    c = composition(*lengths, 0.4, kind, lam, beta)
    pos = random_start(c, lengths, True, seed=5, inflation_steps=1000)
    pair, wall = minimum_gaps(pos, c.radii, lengths, True)
    assert pair >= 1.005 * (1 - 1e-6)
    assert wall >= 1.005 * (1 - 1e-6)
    assert np.all((pos[:, [0, 2]] >= 0) & (pos[:, [0, 2]] < 10.0))
    again = random_start(c, lengths, True, seed=5, inflation_steps=1000)
    assert np.array_equal(pos, again)
