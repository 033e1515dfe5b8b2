"""Lubrication (issue 12, item 1 for the normal modes): exact resistances, the FCM table, and
FCM + lubrication against the exact squeeze resistances of two spheres and of a sphere at a wall."""

import numpy as np
import pytest

from particles import Box, Mobility
import particles.lubrication as lub
from particles.lubrication import (GAP_CUT, TABLE, Correction, LubricationOperator, fcm_bidisperse_resistances,
                                   fcm_resistances, find_table, pair_relative_exact, pair_resistance_exact,
                                   pair_squeeze_exact, wall_normal_exact, wall_parallel_gcb,
                                   wall_parallel_resistance)

GAPS = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]
#: resistance / (6 pi mu a U), the issue's exact values (Brenner 1961; Jeffrey-Onishi X11A - X12A)
WALL = [101.896, 51.761, 21.586, 11.459, 6.341, 3.205, 2.126]
PAIR = [53.422, 28.114, 12.711, 7.413, 4.626, 2.772, 2.039]
L = 16.0
C = np.full(3, L / 2)


def test_exact_series_give_the_published_values():
    assert np.allclose(wall_normal_exact(GAPS), WALL, rtol=0, atol=6e-4)
    assert np.allclose(pair_squeeze_exact(GAPS), PAIR, rtol=0, atol=6e-4)
    # lubrication limits: a/gap at a wall, a/(2 gap) between spheres, and 1 far away
    assert wall_normal_exact(1e-4) * 1e-4 == pytest.approx(1.0, rel=2e-3)
    assert pair_squeeze_exact(1e-4) * 2e-4 == pytest.approx(1.0, rel=3e-3)
    assert wall_normal_exact(200.0) == pytest.approx(1 + 9 / 8 / 201, rel=2e-4)


def test_committed_table_is_this_fcm():
    t = np.load(TABLE)
    pair, wall, tang = fcm_resistances(t["gaps"][[3, 20]])
    assert np.allclose(pair, t["pair_fcm"][[3, 20]], rtol=1e-9) and np.allclose(wall, t["wall_fcm"][[3, 20]], rtol=1e-9)
    assert np.allclose(tang, t["wall_parallel_fcm"][[3, 20]], rtol=1e-9)


@pytest.fixture(scope="module")
def mobilities():
    kw = dict(grid_spacing=1 / 3, stresslets=True, tol=1e-8, planner="FFTW_ESTIMATE", lubrication=True)
    return (Mobility(Box(L, L, L, walls=False), [1.0, 1.0], **kw),
            Mobility(Box(L, 24.0, L, walls=True), [1.0], **kw))


@pytest.mark.parametrize("gap", GAPS + [0.03, 0.3, 0.8])
def test_two_spheres_squeeze_within_five_percent(mobilities, gap):
    pair, _ = mobilities
    n = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])      # off the grid axes
    d = (1 + gap / 2) * n
    res = pair.solve(np.array([C - d, C + d]), np.array([n, -n]))
    u = 0.5 * (res.velocities[0] - res.velocities[1]) @ n
    assert 1 / (6 * np.pi * u) == pytest.approx(pair_squeeze_exact(gap), rel=0.05)
    assert (res.lubrication_iterations >= 1) == (gap < GAP_CUT)
    # the lubrication force is along the line of centres, equal and opposite
    f = res.lubrication_forces
    assert np.allclose(f[0], -f[1]) and np.allclose(np.cross(f[0], n), 0, atol=1e-12 * abs(f).max() + 1e-300)


@pytest.mark.parametrize("gap", GAPS + [0.03, 0.3])
@pytest.mark.parametrize("side", ["bottom", "top"])
def test_sphere_approaching_a_wall_within_five_percent(mobilities, gap, side):
    _, wall = mobilities
    y, f = (1 + gap, -1.0) if side == "bottom" else (24.0 - 1 - gap, 1.0)
    res = wall.solve(np.array([[L / 2 + 0.3, y, L / 2 - 0.2]]), np.array([[0.0, f, 0.0]]))
    assert 1 / (6 * np.pi * res.velocities[0, 1] / f) == pytest.approx(wall_normal_exact(gap), rel=0.05)


@pytest.mark.parametrize("gap", [0.01, 0.02, 0.05, 0.1])
@pytest.mark.parametrize("side", ["bottom", "top"])
def test_sphere_translating_parallel_to_a_wall_within_ten_percent_of_gcb(mobilities, gap, side):
    """Translation without rotation (the force-torque mobility inverted): Goldman-Cox-Brenner's
    (8/15) ln(a/gap) + 0.9588; FCM alone is 10-36 % low at these gaps."""
    _, wall = mobilities
    y = 1 + gap if side == "bottom" else 24.0 - 1 - gap
    r = wall_parallel_resistance(wall, np.array([[L / 2, y, L / 2]])) / (6 * np.pi)
    assert r == pytest.approx(float(wall_parallel_gcb(gap)), rel=0.10)


def test_rigid_motion_and_far_pairs_feel_no_lubrication(mobilities):
    pair, _ = mobilities
    plain = Mobility(Box(L, L, L, walls=False), [1.0, 1.0], grid_spacing=1 / 3, stresslets=True, tol=1e-8,
                     planner="FFTW_ESTIMATE")
    x = np.array([C - [1.02, 0, 0], C + [1.02, 0, 0]])
    f = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])          # both along z: no normal relative motion
    a, b = pair.solve(x, f), plain.solve(x, f)
    assert np.allclose(a.velocities, b.velocities, rtol=1e-7, atol=1e-12)
    far = np.array([C - [1.0 + GAP_CUT, 0, 0], C + [1.0 + GAP_CUT, 0, 0]])
    g = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    assert np.array_equal(pair.solve(far, g).velocities, plain.solve(far, g).velocities)


def test_lubrication_stress_follows_the_contact_convention():
    x = np.array([C - [1.01, 0, 0], C + [1.01, 0, 0]])
    op = LubricationOperator(x, [1.0, 1.0], [L, L, L], False)
    u = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    f = op.forces(u)
    s = op.stresslets(u)
    d = x[0] - x[1]
    assert f[0, 0] < 0 and f[0, 0] == pytest.approx(-6 * np.pi * Correction().pair(0.02) * 2 / 2)
    assert np.allclose(s[0], -0.5 * np.outer(d, f[0])) and np.allclose(s[0], s[1])
    assert s[0, 0, 0] < 0    # a squeeze pair resists approach: compressive along the line


# ----------------------------------------------------------------------------- unequal radii
def test_unequal_sphere_resistance_checks():
    """The bispherical solution for two spheres along their line of centres: equal radii give the
    Maude/Brenner series; far apart R12 = -9 pi a1 a2 / r; R is symmetric; near contact, for
    lambda = 0.6, X11A - g1/xi - g2 ln(1/xi) - g3 xi ln(1/xi) tends to a constant (Jeffrey & Onishi's
    lubrication form, xi = 2 gap / (a1 + a2), with their g1, g2, g3 of lambda)."""
    for g in (0.01, 0.1, 1.0):
        assert pair_relative_exact(1.0, 1.0, g) == pytest.approx(float(pair_squeeze_exact(g)), rel=1e-12)
    r = pair_resistance_exact(1.0, 0.6, 300.0)
    assert r[0, 1] == pytest.approx(-9 * np.pi * 0.6 / 301.6, rel=2e-3) and r[0, 1] == pytest.approx(r[1, 0], rel=1e-12)
    assert r[0, 0] == pytest.approx(6 * np.pi, rel=1e-3) and r[1, 1] == pytest.approx(6 * np.pi * 0.6, rel=1e-3)
    lam = 0.6
    g1 = 2 * lam ** 2 / (1 + lam) ** 3
    g2 = lam * (1 + 7 * lam + lam ** 2) / (5 * (1 + lam) ** 3)
    g3 = (1 + 18 * lam - 29 * lam ** 2 + 18 * lam ** 3 + lam ** 4) / (42 * (1 + lam) ** 3)
    rest = []
    for h in (1e-3, 1e-4, 1e-5):
        xi = 2 * h / (1 + lam)
        x11 = pair_resistance_exact(1.0, lam, h)[0, 0] / (6 * np.pi)
        rest.append(x11 - g1 / xi - (g2 + g3 * xi) * np.log(1 / xi))
    assert abs(rest[1] - rest[0]) < 1e-3 and abs(rest[2] - rest[1]) < 1e-4
    assert pair_resistance_exact(1.0, lam, 1e-4)[0, 0] / (6 * np.pi) > 100 * rest[2]   # the singular part dominates


def test_committed_bidisperse_table_is_this_fcm():
    path = find_table(0.6, 1 / 3)
    assert path is not None and path.parent == TABLE.parent
    t = np.load(path)
    pair, wall, tang = fcm_bidisperse_resistances(t["gaps"][[5, 20]], 0.6, 1 / 3)
    assert np.allclose(pair, t["pair_fcm"][:, [5, 20]], rtol=1e-9) and np.allclose(wall, t["wall_fcm"][:, [5, 20]],
                                                                                   rtol=1e-9)
    assert np.allclose(tang, t["wall_parallel_fcm"][:, [5, 20]], rtol=1e-9)
    assert np.allclose(t["pair_exact"][0], pair_squeeze_exact(t["gaps"]), rtol=1e-10)


@pytest.fixture(scope="module")
def bidisperse():
    kw = dict(grid_spacing=1 / 3, stresslets=True, tol=1e-8, planner="FFTW_ESTIMATE", lubrication=True)
    return (Mobility(Box(L, L, L, walls=False), [1.0, 0.6], **kw),
            Mobility(Box(L, 24.0, L, walls=True), [1.0, 0.6], **kw))


@pytest.mark.parametrize("gap", [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0])
def test_unequal_spheres_squeeze_within_five_percent(bidisperse, gap):
    """a = 1 and 0.6 approaching along an oblique line, equal and opposite forces: the relative
    resistance against the exact one (gap in units of abar = 0.8)."""
    pair, _ = bidisperse
    n = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    h = gap * 0.8
    x = np.array([C - (1.0 + 0.5 * h) * n, C + (0.6 + 0.5 * h) * n])
    res = pair.solve(x, np.array([n, -n]))
    du = (res.velocities[0] - res.velocities[1]) @ n
    assert 2 / (6 * np.pi * 0.8 * du) == pytest.approx(pair_relative_exact(1.0, 0.6, h), rel=0.05)
    f = res.lubrication_forces
    assert np.allclose(f[0], -f[1])


@pytest.mark.parametrize("gap", [0.01, 0.05, 0.2, 0.5])
def test_small_sphere_approaching_a_wall_within_five_percent(bidisperse, gap):
    _, wall = bidisperse
    a = 0.6
    x = np.array([[3.0, 12.0, 3.0], [L / 2 + 0.3, a * (1 + gap), L / 2 - 0.2]])     # the large one far away
    res = wall.solve(x, np.array([[0.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    assert 1 / (6 * np.pi * a * -res.velocities[1, 1]) == pytest.approx(float(wall_normal_exact(gap)), rel=0.05)


def test_bidisperse_table_made_on_demand_and_refusals(monkeypatch, tmp_path):
    monkeypatch.setenv(lub.CACHE_ENV, str(tmp_path))
    corr = Correction.for_radii([1.0, 0.5, 1.0], 0.5)          # no packaged table: made into the cache
    assert corr.path.parent == tmp_path and corr.lam == 0.5
    assert Correction.for_radii([1.0, 0.5], 0.5).path == corr.path   # and found there next time
    with pytest.raises(ValueError, match="3 particle sizes; allowed: one or two sizes"):
        Correction.for_radii([1.0, 0.5, 0.7], 0.5)
    with pytest.raises(ValueError, match=r"no table for radius ratio 0.45 .*python -m particles.lubrication"):
        Correction.for_radii([1.0, 0.45], 0.5, make=False)
    with pytest.raises(ValueError, match="unequal radii need the bidisperse table"):
        LubricationOperator(np.array([C - [1.0, 0, 0], C + [0.7, 0, 0]]), [1.0, 0.6], [L, L, L], False)


@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse"])
def test_lubrication_effect_in_the_dynamics_is_deterministic_and_adds_stress(tmp_path, kind):
    """The scene effect: the mobility of the step solves with lubrication, the written stresslet
    is FCM's plus the lubrication's, and two runs of one scene are bitwise identical (mono, and
    bidisperse lambda = 0.6 with the committed table)."""
    import h5py

    from particles.dynamics import SimConfig, simulate

    base = dict(L_x=8.0, H_y=8.0, L_z=8.0, phi_B=0.3, dt=2e-3, strain=1.0, output_every=0.004,
                checkpoint_every=1.0, inflation_steps=2, planner="estimate", kind=kind)
    if kind == "bidisperse":
        base.update(lam=0.6, beta=0.5)
    lub = SimConfig(**base, effects=("walls", "contact", "stresslets", "lubrication"))
    plain = SimConfig(**base, effects=("walls", "contact", "stresslets"))
    lines = simulate(lub, tmp_path / "a", steps=6, progress=False)
    simulate(lub, tmp_path / "b", steps=6, progress=False)
    simulate(plain, tmp_path / "c", steps=6, progress=False)
    gm = [l for l in lines if "lubrication GMRES iterations per step" in l]
    assert gm and float(gm[0].rsplit(":", 1)[1]) > 0

    def read(d, name):
        with h5py.File(tmp_path / d / "trajectory.h5", "r") as f:
            return f[f"particles/all/{name}/value"][()]
    assert np.array_equal(read("a", "position"), read("b", "position"))
    assert np.array_equal(read("a", "stresslet"), read("b", "stresslet"))
    # same start (same seed): the first frame's stress is larger with the lubrication stresslet in it
    assert np.array_equal(read("a", "position")[0], read("c", "position")[0])
    assert np.abs(read("a", "stresslet")[0]).mean() > 1.2 * np.abs(read("c", "stresslet")[0]).mean()


@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse"])
def test_preconditioned_gmres_same_answer_fewer_iterations(kind):
    """The near-field preconditioner of the lubrication GMRES: at a dense random start (phi_B = 0.4,
    many pairs below 0.1 abar) the same velocities to the tolerance asked, in at most half the
    iterations (measured: 48 -> 17 mono, 50 -> 19 bidisperse at tol 1e-7)."""
    from particles.initial import composition, random_start

    lam = 1.0 if kind == "monodisperse" else 0.6
    comp = composition(10.0, 10.0, 10.0, 0.4, kind, lam, 0.5)
    pos = random_start(comp, np.array([10.0, 10.0, 10.0]), True, seed=3)
    f = np.random.default_rng(0).normal(size=(comp.n, 3))
    res = {}
    for pc in (False, True):
        mob = Mobility(Box(10.0, 10.0, 10.0), comp.radii, grid_spacing=1 / 3, stresslets=True, tol=1e-6,
                       lubrication=True, lubrication_preconditioner=pc, planner="FFTW_ESTIMATE")
        res[pc] = mob.solve(pos, f, body_force=(0.0, 0.0, 0.0288))
    assert res[True].lubrication_iterations <= 0.5 * res[False].lubrication_iterations
    err = np.abs(res[True].velocities - res[False].velocities).max() / np.abs(res[False].velocities).max()
    assert err < 2e-5
