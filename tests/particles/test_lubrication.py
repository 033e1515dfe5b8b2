"""Lubrication (issue 12, item 1 for the normal modes): exact resistances, the FCM table, and
FCM + lubrication against the exact squeeze resistances of two spheres and of a sphere at a wall."""

import math

import numpy as np
import pytest

from particles import Box, Mobility
import particles.near_field.lubrication as lub
from particles.near_field.lubrication import (GAP_CUT, TABLE, Correction, LubricationOperator, fcm_table_data, find_table,
                                   pair_relative_exact, pair_resistance_exact, pair_squeeze_exact,
                                   pair_tangential_exact, pair_tangential_resistance, tangential_modes,
                                   wall_normal_exact, wall_parallel_gcb,
                                   wall_parallel_resistance, wall_tangential_gcb, wall_tangential_resistance)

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


FCM_FIELDS = ("pair_fcm", "pair_tangential_fcm", "wall_fcm", "wall_tangential_fcm", "wall_parallel_fcm")


def test_committed_table_is_this_fcm():
    t = np.load(TABLE)
    got = fcm_table_data(t["gaps"][[3, 20]])
    for name in FCM_FIELDS:
        assert np.allclose(got[name], t[name][:, [3, 20]], rtol=1e-9, atol=1e-12), name
    assert np.allclose(t["pair_tangential_exact"][0, 20], pair_tangential_exact(1.0, 1.0, t["gaps"][20]), rtol=1e-12)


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
    # the lubrication force is along the line of centres (up to the tangential modes' answer to the
    # grid's anisotropy: FCM on an off-axis line turns the spheres by 1e-5 of their speed), equal and opposite
    f = res.lubrication_forces
    assert np.allclose(f[0], -f[1]) and np.linalg.norm(np.cross(f[0], n)) <= 1e-4     # applied force: 1


@pytest.mark.parametrize("gap", GAPS + [0.03, 0.3])
@pytest.mark.parametrize("side", ["bottom", "top"])
def test_sphere_approaching_a_wall_within_five_percent(mobilities, gap, side):
    _, wall = mobilities
    y, f = (1 + gap, -1.0) if side == "bottom" else (24.0 - 1 - gap, 1.0)
    res = wall.solve(np.array([[L / 2 + 0.3, y, L / 2 - 0.2]]), np.array([[0.0, f, 0.0]]))
    assert 1 / (6 * np.pi * res.velocities[0, 1] / f) == pytest.approx(wall_normal_exact(gap), rel=0.05)


@pytest.mark.parametrize("gap", [0.01, 0.02, 0.05, 0.1])
@pytest.mark.parametrize("side", ["bottom", "top"])
def test_sphere_translating_and_rotating_parallel_to_a_wall_within_ten_percent_of_gcb(mobilities, gap, side):
    """The (U.t, a W.b) resistance block at a wall (the force-torque mobility inverted) against
    Goldman-Cox-Brenner's: translation without rotation (8/15) ln(a/gap) + 0.9588, the coupling and
    rotation without translation; FCM alone is 10-36 % low in translation, 2-2.4 times low in the
    coupling. At the top wall b = n x t = -e_z, so the coupling's sign flips in (U_x, W_z)."""
    _, wall = mobilities
    y = 1 + gap if side == "bottom" else 24.0 - 1 - gap
    x = np.array([[L / 2, y, L / 2]])
    r = wall_tangential_resistance(wall, x)
    if side == "top":
        r = r * np.array([[1, -1], [-1, 1]])
    gcb = wall_tangential_gcb(gap)
    assert r[0, 0] / (6 * np.pi) == pytest.approx(float(wall_parallel_gcb(gap)), rel=0.10)
    assert wall_parallel_resistance(wall, x) == pytest.approx(r[0, 0], rel=1e-12)
    assert np.allclose(r, gcb, rtol=0.10)


OBLIQUE = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
ACROSS = np.cross(OBLIQUE, [0.3, -0.2, 0.9]) / np.linalg.norm(np.cross(OBLIQUE, [0.3, -0.2, 0.9]))


@pytest.mark.parametrize("gap", GAPS)
@pytest.mark.parametrize("radii", [(1.0, 1.0), (1.0, 0.6)])
def test_two_spheres_tangential_modes_within_five_percent(mobilities, bidisperse, gap, radii):
    """The relative tangential modes (sliding with the rotations that make it torque-balanced, and
    counter-rotation; ``tangential_modes``) of FCM + lubrication against the twin-multipole
    resistance (particles.near_field.twosphere), on an oblique line of centres: the 2 x 2 resistance within 5 %
    (Frobenius) at gaps 0.01-1 abar; FCM alone is 42 % low in sliding at gap 0.01 (equal spheres)."""
    mob = mobilities[0] if radii[1] == 1.0 else bidisperse[0]
    a1, a2 = radii
    abar = 0.5 * (a1 + a2)
    x1, x2 = C - (a1 + 0.5 * gap * abar) * OBLIQUE, C + (a2 + 0.5 * gap * abar) * OBLIQUE
    q = tangential_modes(gap)
    got = q.T @ pair_tangential_resistance(mob, np.array([x1, x2]), ACROSS) @ q
    want = q.T @ pair_tangential_exact(a1, a2, gap * abar) @ q
    assert np.linalg.norm(got - want) <= 0.05 * np.linalg.norm(want)


def test_operator_moves_no_rigid_pair_and_conserves_momentum():
    """The pair corrections act on relative motion only: a rigid translation plus rotation of three
    close spheres gets no lubrication force or torque; for any motion the forces sum to zero and
    the torques (about the origin) too; the resistance matrix is symmetric positive semi-definite,
    walls included."""
    pos = np.array([[5.0, 1.05, 5.0], [7.02, 1.3, 5.3], [5.5, 3.0, 5.9], [3.0, 8.95, 3.0]])
    rng = np.random.default_rng(1)
    op = LubricationOperator(pos[:3], np.ones(3), [10.0, 10.0, 10.0], False)
    assert len(op.pairs) == 3
    big_u, big_w = rng.normal(size=3), rng.normal(size=3)
    f, t = op.apply(big_u + np.cross(big_w, pos[:3] - pos[:3].mean(0)), np.tile(big_w, (3, 1)))
    u, w = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    f2, t2 = op.apply(u, w)
    scale = np.abs(f2).max()
    assert scale > 1.0 and np.abs(f).max() < 1e-12 * scale and np.abs(t).max() < 1e-12 * scale
    assert np.abs(f2.sum(0)).max() < 1e-12 * scale
    assert np.abs((t2 + np.cross(pos[:3], f2)).sum(0)).max() < 1e-12 * scale * 10
    walled = LubricationOperator(pos, np.ones(4), [10.0, 10.0, 10.0], True).matrix.toarray()
    assert np.abs(walled - walled.T).max() < 1e-12 * np.abs(walled).max()
    assert np.linalg.eigvalsh(walled).min() > -1e-10 * np.abs(walled).max()
    assert np.abs(walled[3 * 4:, 3 * 4:]).max() > 0      # the rotations are resisted too
    # overlaps as a step can leave them (a pair at gap -0.02, a sphere 0.01 a inside a wall): the gap
    # is held at GAP_MIN, the operator stays finite, symmetric and positive semi-definite
    over = np.array([[5.0, 5.0, 5.0], [6.98, 5.0, 5.0], [2.0, 0.99, 2.0]])
    op = LubricationOperator(over, np.ones(3), [10.0, 10.0, 10.0], True)
    m = op.matrix.toarray()
    assert op.gaps.min() < 0 and np.all(np.isfinite(m)) and np.abs(m - m.T).max() < 1e-12 * np.abs(m).max()
    assert np.linalg.eigvalsh(m).min() > -1e-10 * np.abs(m).max()
    assert np.all(np.isfinite(op.stresslets(rng.normal(size=(3, 3)), rng.normal(size=(3, 3)))))


def test_far_pairs_feel_no_lubrication(mobilities):
    pair, _ = mobilities
    plain = Mobility(Box(L, L, L, walls=False), [1.0, 1.0], grid_spacing=1 / 3, stresslets=True, tol=1e-8,
                     planner="FFTW_ESTIMATE")
    far = np.array([C - [1.0 + GAP_CUT, 0, 0], C + [1.0 + GAP_CUT, 0, 0]])
    g = np.array([[1.0, 0.3, 0], [-1.0, 0, 0.2]])
    a, b = pair.solve(far, g), plain.solve(far, g)
    assert np.array_equal(a.velocities, b.velocities) and np.array_equal(a.rotations, b.rotations)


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
    got = fcm_table_data(t["gaps"][[5, 20]], 0.6, 1 / 3)
    for name in FCM_FIELDS:
        assert np.allclose(got[name], t[name][:, [5, 20]], rtol=1e-9, atol=1e-12), name
    assert np.allclose(t["pair_exact"][0], pair_squeeze_exact(t["gaps"]), rtol=1e-10)
    assert np.allclose(t["pair_tangential_exact"][1, 5], pair_tangential_exact(1.0, 0.6, 0.8 * t["gaps"][5]),
                       rtol=1e-12)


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


@pytest.mark.parametrize("gap", [0.01, 0.05, 0.1])
def test_small_sphere_sliding_and_rolling_at_a_wall_gets_gcb(bidisperse, gap):
    """The small species' (a = 0.6) translation-rotation block at the lower wall (the large sphere far
    away): Goldman-Cox-Brenner's at gaps 0.01-0.1 a_S, within 10 %."""
    _, wall = bidisperse
    a = 0.6
    x = np.array([[3.0, 12.0, 3.0], [L / 2, a * (1 + gap), L / 2]])
    got = wall_tangential_resistance(wall, x, index=1) / a
    assert np.allclose(got, wall_tangential_gcb(gap), rtol=0.10)


def test_bidisperse_table_made_on_demand_and_refusals(monkeypatch, tmp_path):
    monkeypatch.setenv(lub.CACHE_ENV, str(tmp_path))
    corr = Correction.for_radii([1.0, 0.5, 1.0], 0.5)          # no packaged table: made into the cache
    assert corr.path.parent == tmp_path and corr.lam == 0.5
    assert Correction.for_radii([1.0, 0.5], 0.5).path == corr.path   # and found there next time
    with pytest.raises(ValueError, match="3 particle sizes; allowed: one or two sizes"):
        Correction.for_radii([1.0, 0.5, 0.7], 0.5)
    with pytest.raises(ValueError, match=r"no table for radius ratio 0.45 .*python -m particles.near_field.lubrication"):
        Correction.for_radii([1.0, 0.45], 0.5, make=False)
    with pytest.raises(ValueError, match="unequal radii need the bidisperse table"):
        LubricationOperator(np.array([C - [1.0, 0, 0], C + [0.7, 0, 0]]), [1.0, 0.6], [L, L, L], False)


@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse"])
def test_lubrication_effect_in_the_dynamics_is_deterministic_and_adds_stress(tmp_path, kind):
    """The scene effect: the mobility of the step solves with lubrication, the written stresslet
    is FCM's plus the lubrication's, and two runs of one scene are bitwise identical (mono, and
    bidisperse lambda = 0.6 with the committed table)."""
    import h5py

    from particles.motion.dynamics import SimConfig, simulate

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
    """The near-field preconditioners of the lubrication GMRES: at a dense random start (phi_B = 0.4,
    many pairs below 0.1 abar) the same velocities to the tolerance asked, in at most half the
    iterations (measured at tol 1e-6: none 42, multigrid 15, Chebyshev 15 mono; 45, 17, 17 bidisperse)."""
    from particles.motion.initial import composition, random_start

    lam = 1.0 if kind == "monodisperse" else 0.6
    comp = composition(10.0, 10.0, 10.0, 0.4, kind, lam, 0.5)
    pos = random_start(comp, np.array([10.0, 10.0, 10.0]), True, seed=3)
    f = np.random.default_rng(0).normal(size=(comp.n, 3))
    res = {}
    for pc in ("none", "multigrid", "chebyshev"):
        mob = Mobility(Box(10.0, 10.0, 10.0), comp.radii, grid_spacing=1 / 3, stresslets=True, tol=1e-6,
                       lubrication=True, lubrication_preconditioner=pc, planner="FFTW_ESTIMATE")
        res[pc] = mob.solve(pos, f, body_force=(0.0, 0.0, 0.0288))
    for pc in ("multigrid", "chebyshev"):
        assert res[pc].lubrication_iterations <= 0.5 * res["none"].lubrication_iterations
        err = np.abs(res[pc].velocities - res["none"].velocities).max() / np.abs(res["none"].velocities).max()
        assert err < 2e-5
    assert abs(res["chebyshev"].lubrication_iterations - res["multigrid"].lubrication_iterations) <= 1


def test_chebyshev_polynomial_meets_its_bound_and_is_a_fixed_linear_map():
    """chebyshev_solve on a symmetric positive definite matrix with spectrum in [0.01, 3]: the
    A-norm error of chebyshev_degree's polynomial is below the accuracy asked (0.1, 1e-3, 1e-8),
    the map is linear and symmetric (to round-off), and a spectrum reaching below the interval's
    lower end converges more slowly but does not diverge."""
    from particles.near_field.lubrication import chebyshev_degree, chebyshev_solve

    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((120, 120)))
    a = (q * np.geomspace(0.01, 3.0, 120)) @ q.T
    b, c = rng.standard_normal(120), rng.standard_normal(120)
    exact = np.linalg.solve(a, b)
    anorm = lambda e: math.sqrt(e @ a @ e)
    for accuracy in (0.1, 1e-3, 1e-8):
        k = chebyshev_degree(300.0, accuracy)
        assert anorm(chebyshev_solve(a.dot, b, 0.01, 3.0, k) - exact) <= accuracy * anorm(exact)
    p = lambda v: chebyshev_solve(a.dot, v, 0.01, 3.0, 40)
    assert np.abs(p(2.0 * b - 3.0 * c) - (2.0 * p(b) - 3.0 * p(c))).max() < 1e-12 * np.abs(p(b)).max()
    assert abs(c @ p(b) - b @ p(c)) < 1e-12 * abs(c @ p(b))
    too_high = chebyshev_solve(a.dot, b, 0.1, 3.0, 40)        # eigenvalues 0.01-0.1 below the interval
    assert anorm(too_high - exact) < anorm(exact)
    assert chebyshev_degree(1.0) == 1 and chebyshev_degree(300.0, 0.1) < chebyshev_degree(3000.0, 0.1)


@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse"])
def test_chebyshev_interval_holds_the_near_field_spectrum(kind):
    """The Chebyshev preconditioner's interval [lo, hi] (free draining over the diagonal, and
    Gershgorin) contains every eigenvalue of the scaled R~ + R_lub at a dense random start with
    walls, and its polynomial reaches PRECONDITION_ACCURACY for the inverse."""
    from particles.motion.initial import composition, random_start
    from particles.near_field.lubrication import PRECONDITION_ACCURACY, Correction, LubricationOperator, chebyshev_solve

    lam = 1.0 if kind == "monodisperse" else 0.6
    comp = composition(8.0, 8.0, 8.0, 0.4, kind, lam, 0.5)
    pos = random_start(comp, np.array([8.0, 8.0, 8.0]), True, seed=3)
    op = LubricationOperator(pos, comp.radii, np.array([8.0, 8.0, 8.0]), True,
                             correction=Correction.for_radii(comp.radii, 1.0 / 3.0))
    model, d, scaled, lo, hi, degree = op.chebyshev_parts()
    eig = np.linalg.eigvalsh(scaled.toarray())
    assert lo <= eig[0] and eig[-1] <= hi
    b = np.random.default_rng(1).standard_normal(scaled.shape[0])
    dense = scaled.toarray()
    exact = np.linalg.solve(dense, b)
    e = chebyshev_solve(scaled.dot, b, lo, hi, degree) - exact
    assert math.sqrt(e @ dense @ e) <= PRECONDITION_ACCURACY * math.sqrt(exact @ dense @ exact)


def test_unknown_preconditioner_is_refused_in_one_line():
    with pytest.raises(ValueError, match="allowed: chebyshev, multigrid, none") as err:
        Mobility(Box(10.0, 10.0, 10.0), np.ones(3), lubrication=True, lubrication_preconditioner="ilu",
                 planner="FFTW_ESTIMATE")
    assert "\n" not in str(err.value)


def test_warm_started_inner_solves_keep_the_answer_in_fewer_stokes_solves():
    """lubrication_warm_start (the default): each coupled solve starts its first stresslet CG from
    the previous solve's first, and every GMRES iteration's from the previous solve's and stops at
    LUBRICATION_WARM_TOL x tol. Four solves along a trajectory (a dense random start moved by 4e-3
    x the velocities after each, as steps of dt = 4e-3 do, the caller's guess the previous answer as
    in the dynamics), tolerances 1e-2 as there; at the fourth, against cold starts: the same GMRES
    iterations, at most half the stresslet Stokes solves (measured 5 against 25 with the starts fused
    into the force solves, 11 of 31 Stokes solves in all; unfused 11 against 27, 15 with the first
    solve from the caller's guess), and velocities no further from a reference at 1e-8 than
    the cold ones' (times 1.5). A start worse than zero's is dropped: the same answer, bit for bit,
    as from cold. (Without the coupled solve's own start, lubrication_velocity_start, tested below.)"""
    from particles.motion.initial import composition, random_start

    comp = composition(8.0, 8.0, 8.0, 0.4, "monodisperse", 1.0, 0.5)
    start = random_start(comp, np.array([8.0, 8.0, 8.0]), True, seed=3)
    f = np.random.default_rng(0).normal(size=(comp.n, 3))
    kw = dict(grid_spacing=1 / 3, stresslets=True, lubrication=True, planner="FFTW_ESTIMATE")
    body = (0.0, 0.0, 0.0288)

    def run(warm, steps=4):
        mob = Mobility(Box(8.0, 8.0, 8.0), comp.radii, tol=1e-2, lubrication_tol=1e-2, lubrication_warm_start=warm,
                       lubrication_velocity_start=False, **kw)
        calls = [0]
        apply = mob._apply
        mob._apply = lambda x: (calls.__setitem__(0, calls[0] + 1), apply(x))[1]
        pos, guess = start.copy(), None
        for k in range(steps):
            calls[0] = 0
            res = mob.solve(pos, f, body_force=body, stresslet_guess=guess)
            if k < steps - 1:
                pos, guess = pos + 4e-3 * res.velocities, res.stresslets
        return mob, res, calls[0], pos, guess

    mob, warm, n_warm, pos, guess = run(True)
    _, cold, n_cold, pos_cold, _ = run(False)
    assert np.abs(pos - pos_cold).max() < 1e-3
    assert len(mob.lubrication_guesses_used) == warm.lubrication_iterations + 1 >= 5   # first, one per matvec
    assert warm.lubrication_iterations == cold.lubrication_iterations
    assert n_warm <= 0.5 * n_cold
    ref = Mobility(Box(8.0, 8.0, 8.0), comp.radii, tol=1e-8, lubrication_tol=1e-8, lubrication_warm_start=False,
                   **kw).solve(pos, f, body_force=body)
    err = lambda r: np.abs(r.velocities - ref.velocities).max() / np.abs(ref.velocities).max()  # noqa: E731
    cold_here = Mobility(Box(8.0, 8.0, 8.0), comp.radii, tol=1e-2, lubrication_tol=1e-2,
                         lubrication_warm_start=False, **kw)
    plain = cold_here.solve(pos, f, body_force=body, stresslet_guess=guess)
    assert err(warm) <= 1.5 * err(plain) and err(plain) < 5e-2
    mob.lubrication_guesses = [1e3 * g for g in mob.lubrication_guesses_used]      # useless starts
    dropped = mob.solve(pos, f, body_force=body, stresslet_guess=guess)
    assert np.array_equal(dropped.velocities, plain.velocities)


def test_a_solve_without_close_pairs_keeps_the_warm_starts_for_the_next():
    """A coupled solve with no pair or wall in range solves without GMRES and leaves the starts
    alone: ``lubrication_guesses_used`` (what a checkpoint keeps) are then the starts the next
    coupled solve will use, the first solve's first and one per GMRES iteration."""
    mob = Mobility(Box(8.0, 8.0, 8.0), np.ones(2), grid_spacing=1 / 3, stresslets=True, lubrication=True, tol=1e-2,
                   lubrication_tol=1e-2, planner="FFTW_ESTIMATE")
    f = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    close = np.array([[4.0, 4.0, 2.95], [4.0, 4.0, 5.05]])      # gap 0.1 a, 2 a from the walls
    far = np.array([[2.0, 4.0, 2.0], [6.0, 4.0, 6.0]])          # gaps 3.7 a apart, 3 a from the walls
    res = mob.solve(close, f)
    assert res.lubrication_iterations >= 1
    starts = mob.lubrication_guesses
    assert len(starts) == res.lubrication_iterations + 1 and not mob.lubrication_guesses_used
    inactive = mob.solve(far, f)
    assert np.abs(inactive.lubrication_forces).max() == 0.0
    assert [g is s for g, s in zip(mob.lubrication_guesses_used, starts)] == [True] * len(starts)
    assert mob.lubrication_guesses is starts
    again = mob.solve(close, f)
    assert [g is s for g, s in zip(mob.lubrication_guesses_used, starts)] == [True] * len(starts)
    np.testing.assert_allclose(again.velocities, res.velocities, rtol=0, atol=1e-2 * np.abs(res.velocities).max())


def test_warm_starts_with_two_species():
    """The warm starts on a bidisperse suspension (lambda = 0.6, phi_B = 0.4, the committed table):
    four solves along a trajectory as in the monodisperse test. Measured at the fourth: 5 GMRES
    iterations against 9 cold, 7 stresslet Stokes solves against 55 (14 against 66 in all; 14 against
    57 stresslet solves unfused), velocities 1.4e-2 from a
    1e-8 reference against 7.9e-3 for a cold solve there (both at the 1e-2 asked)."""
    from particles.motion.initial import composition, random_start

    comp = composition(8.0, 8.0, 8.0, 0.4, "bidisperse", 0.6, 0.5)
    start = random_start(comp, np.array([8.0, 8.0, 8.0]), True, seed=3)
    f = np.random.default_rng(0).normal(size=(comp.n, 3))
    kw = dict(grid_spacing=1 / 3, stresslets=True, lubrication=True, planner="FFTW_ESTIMATE", tol=1e-2,
              lubrication_tol=1e-2)
    body = (0.0, 0.0, 0.0288)

    def run(warm):
        mob = Mobility(Box(8.0, 8.0, 8.0), comp.radii, lubrication_warm_start=warm, lubrication_velocity_start=False,
                       **kw)
        calls = [0]
        apply = mob._apply
        mob._apply = lambda x: (calls.__setitem__(0, calls[0] + 1), apply(x))[1]
        pos, guess = start.copy(), None
        for k in range(4):
            calls[0] = 0
            res = mob.solve(pos, f, body_force=body, stresslet_guess=guess)
            if k < 3:
                pos, guess = pos + 4e-3 * res.velocities, res.stresslets
        return res, calls[0], pos, guess

    warm, n_warm, pos, guess = run(True)
    cold, n_cold, _, _ = run(False)
    assert sorted(set(comp.radii)) == [0.6, 1.0]
    assert warm.lubrication_iterations <= cold.lubrication_iterations and n_warm <= 0.5 * n_cold
    ref = Mobility(Box(8.0, 8.0, 8.0), comp.radii, **{**kw, "tol": 1e-8, "lubrication_tol": 1e-8},
                   lubrication_warm_start=False).solve(pos, f, body_force=body)
    plain = Mobility(Box(8.0, 8.0, 8.0), comp.radii, lubrication_warm_start=False, **kw).solve(
        pos, f, body_force=body, stresslet_guess=guess)
    err = lambda r: np.abs(r.velocities - ref.velocities).max() / np.abs(ref.velocities).max()  # noqa: E731
    assert err(warm) < 3e-2 and err(plain) < 3e-2


@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse"])
def test_the_previous_answer_starts_the_coupled_solve(kind):
    """lubrication_velocity_start (the default): a coupled solve first tries the previous answer
    x = (U, W) in one FCM solve with its lubrication forces -R x, and keeps it when the coupled
    residual M (f - R x) - x is within the tolerance times ||x||. Eight solves along a trajectory (a
    dense random start, phi_B = 0.4, moved by 4e-3 x the velocities after each, the caller's guess
    the previous stresslets, as in the dynamics), tolerances 1e-2. After the first: most solves kept
    their start in one FCM solve, the returned forces are -R x of the start kept, the coupled residual
    is within the tolerance, at most half the Stokes solves of starting each from M f, and velocities
    within 1.5 x the tolerance of a reference at 1e-8 (measured: 6 of 7 kept; Stokes solves 33 against
    78 monodisperse, 27 against 160 bidisperse (lambda = 0.6); max velocity error 7.6e-3 and 1.0e-2,
    against 2.0e-2 and 6.5e-3 from M f at the same positions). A start from another problem (ten times
    the answer) is dropped: the answer bit for bit as without it."""
    from particles.motion.initial import composition, random_start

    comp = composition(8.0, 8.0, 8.0, 0.4, kind, 1.0 if kind == "monodisperse" else 0.6, 0.5)
    lengths = np.array([8.0, 8.0, 8.0])
    start = random_start(comp, lengths, True, seed=3)
    f = np.random.default_rng(0).normal(size=(comp.n, 3))
    kw = dict(grid_spacing=1 / 3, stresslets=True, lubrication=True, planner="FFTW_ESTIMATE", tol=1e-2,
              lubrication_tol=1e-2)
    body = (0.0, 0.0, 0.0288)
    n = comp.n

    def run(velocity_start, steps=8):
        mob = Mobility(Box(*lengths), comp.radii, lubrication_velocity_start=velocity_start, **kw)
        pos, guess, out = start.copy(), None, []
        for _ in range(steps):
            res = mob.solve(pos, f, body_force=body, stresslet_guess=guess)
            out.append((pos, res, None if mob.lubrication_start is None else mob.lubrication_start.copy()))
            pos, guess = pos + 4e-3 * res.velocities, res.stresslets
        return mob, out

    mob, warm = run(True)
    _, cold = run(False)
    kept = [k for k in range(1, len(warm)) if warm[k][1].lubrication_iterations == 0]
    assert len(kept) >= 4
    for k in kept:
        pos, res, x = warm[k]
        assert np.array_equal(x, warm[k - 1][2])                 # the previous answer, unchanged
        r = LubricationOperator(pos, comp.radii, lengths, True, correction=mob._lub_correction).matrix.dot(x)
        np.testing.assert_allclose(np.concatenate([res.lubrication_forces.ravel(), res.lubrication_torques.ravel()]),
                                   -r, rtol=0, atol=1e-12 * np.abs(r).max())
        u = np.concatenate([res.velocities.ravel(), res.rotations.ravel()])
        assert np.linalg.norm(u - x) <= 1e-2 * np.linalg.norm(x)
        assert res.solves <= 3                                   # one FCM solve, warm stresslets
    stokes = lambda out: sum(r.solves for _, r, _ in out[1:])   # noqa: E731
    assert stokes(warm) <= 0.5 * stokes(cold)
    pos, res, _ = warm[-1]
    ref = Mobility(Box(*lengths), comp.radii, **{**kw, "tol": 1e-8, "lubrication_tol": 1e-8},
                   lubrication_warm_start=False).solve(pos, f, body_force=body)
    plain = Mobility(Box(*lengths), comp.radii, **kw).solve(pos, f, body_force=body, stresslet_guess=warm[-2][1].stresslets)
    err = lambda r: np.abs(r.velocities - ref.velocities).max() / np.abs(ref.velocities).max()  # noqa: E731
    assert err(res) < 1.5e-2 and err(plain) < 5e-2
    # a start from another problem: dropped, the same answer as without the start
    guess, x = res.stresslets, warm[-1][2]
    state = (list(mob.warm_references), list(mob.lubrication_guesses))
    mob.lubrication_velocity_start = False
    without = mob.solve(pos, f, body_force=body, stresslet_guess=guess)
    mob.warm_references, mob.lubrication_guesses = list(state[0]), list(state[1])
    mob.lubrication_velocity_start, mob.lubrication_start = True, 10.0 * x
    dropped = mob.solve(pos, f, body_force=body, stresslet_guess=guess)
    assert dropped.lubrication_iterations == without.lubrication_iterations > 0
    assert np.array_equal(dropped.velocities, without.velocities)
    assert np.array_equal(dropped.lubrication_forces, without.lubrication_forces)
