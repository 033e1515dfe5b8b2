"""FCM mobility problem: periodic array, single sphere in channel flow, symmetry, force balance, CG."""

import numpy as np
import pytest
from scipy.special import erf

from particles import Box, Mobility
from particles.fcm import fcm_kernels as K
from particles.fcm.fcm_references import hasimoto

ESTIMATE = "FFTW_ESTIMATE"


@pytest.mark.parametrize("length", [10.0, 20.0, 40.0])
def test_hasimoto_periodic_array(length):
    """One sphere in a triply periodic cube of side L: mobility within 0.5 % of Hasimoto."""
    box = Box(length, length, length, walls=False)
    mob = Mobility(box, [1.0], grid_spacing=1 / 3, stresslets=True, tol=1e-6, planner=ESTIMATE)
    res = mob.solve([[0.3, 0.7, 1.1]], [[0.0, 0.0, 1.0]])
    m = 6 * np.pi * res.velocities[0, 2]
    assert abs(m / hasimoto(1 / length) - 1) < 5e-3
    assert np.abs(res.velocities[0, :2]).max() < 1e-8


def test_single_sphere_in_channel_flow():
    """Force-free sphere in Poiseuille flow: Faxen velocity, S = (20/3) pi mu a^3 E, W = T/(8 pi mu a^3)."""
    mu, f, height = 1.0, 0.5, 20.0
    box = Box(16.0, height, 16.0, walls=True)
    mob = Mobility(box, [1.0], grid_spacing=1 / 3, stresslets=True, tol=1e-8, mu=mu, planner=ESTIMATE)
    y0 = 6.0                                                        # 6a and 14a from the walls
    res = mob.solve([[3.0, y0, 5.0]], [[0.0, 0.0, 0.0]], body_force=(0.0, 0.0, f))
    u = f * y0 * (height - y0) / (2 * mu)
    faxen = u + (1.0 / 6.0) * (-f / mu)
    assert abs(res.velocities[0, 2] / faxen - 1) < 1e-2
    assert np.abs(res.velocities[0, :2]).max() < 1e-2 * faxen
    strain = np.zeros((3, 3))
    strain[1, 2] = strain[2, 1] = 0.5 * f * (height - 2 * y0) / (2 * mu)
    expected = 20.0 / 3.0 * np.pi * mu * strain
    assert np.abs(res.stresslets[0] - expected).max() < 1e-2 * np.abs(expected).max()
    assert res.cg_residual <= 1e-8
    # a torque on the sphere in the middle of the channel (10a from both walls)
    torque = np.array([[0.3, -1.0, 2.0]])
    res = mob.solve([[3.0, 10.0, 5.0]], [[0.0, 0.0, 0.0]], torques=torque)
    np.testing.assert_allclose(res.rotations, torque / (8 * np.pi * mu), rtol=0, atol=1e-2 * 2 / (8 * np.pi))


def _random_positions(rng, box, n, margin):
    pos = rng.uniform(0, 1, (n, 3)) * box.lengths
    pos[:, 1] = rng.uniform(margin, box.H_y - margin, n)
    return pos


def _grand_mobility(mob, pos):
    """(F, T) -> (V, W) matrix, one column per unit force or torque component."""
    n = pos.shape[0]
    cols = []
    for j in range(6 * n):
        load = np.zeros(6 * n)
        load[j] = 1.0
        res = mob.solve(pos, load[: 3 * n].reshape(n, 3), torques=load[3 * n:].reshape(n, 3))
        cols.append(np.concatenate([res.velocities.ravel(), res.rotations.ravel()]))
    return np.array(cols).T


@pytest.mark.parametrize("walls", [True, False], ids=["channel", "periodic"])
def test_mobility_matrix_symmetric_positive_definite(walls):
    """Random configuration, bidisperse: the grand mobility (F, T) -> (V, W) is SPD.

    Symmetric to 1e-12 in the periodic box; in the channel the wall correction leaves a
    discretisation-level asymmetry of a few 1e-6 (docs/fcm_core.md), also with an
    envelope crossing a wall (centre 1.3a from it).
    """
    rng = np.random.default_rng(4)
    box = Box(9.0, 10.0, 9.0, walls=walls)
    radii = np.array([1.0, 0.8, 1.0, 0.9])
    pos = _random_positions(rng, box, 4, 2.5)
    for stresslets, tol in ((False, 1e-2), (True, 1e-9)):
        mob = Mobility(box, radii, grid_spacing=1 / 3, stresslets=stresslets, tol=tol, planner=ESTIMATE)
        m = _grand_mobility(mob, pos)
        asym = np.abs(m - m.T).max() / np.abs(m).max()
        assert asym < (1e-5 if walls else 1e-9), (stresslets, asym)
        assert np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0
    if walls:
        pos[0, 1] = 1.3
        m = _grand_mobility(mob, pos)
        asym = np.abs(m - m.T).max() / np.abs(m).max()
        assert asym < 2e-5, asym
        assert np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0


def test_force_on_fluid_balances_wall_shear():
    """Channel: mean wall shear stress x wall area = f^D V + sum of the forces the particles put in the fluid."""
    rng = np.random.default_rng(7)
    box = Box(10.0, 12.0, 11.0, walls=True)
    n = 12
    pos = _random_positions(rng, box, n, 1.0)
    pos[:3, 1] = [0.6, 1.2, 11.3]                      # envelopes crossing the walls
    forces = rng.normal(size=(n, 3))
    body = np.array([0.1, 0.0, 0.7])
    mob = Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=True, tol=1e-6, planner=ESTIMATE)
    torques = rng.normal(size=(n, 3))
    res = mob.solve(pos, forces, torques=torques, body_force=body)
    # an envelope crossing a wall is truncated there: the monopole keeps the fraction inside
    # 0 < y < H, and the dipole G . grad Delta' gains a net force G_iy [g'(H - Y) - g'(Y)]
    s, sd = K.MONOPOLE_WIDTH, K.DIPOLE_WIDTH
    y = pos[:, 1]
    inside = 0.5 * (erf(y / (np.sqrt(2) * s)) + erf((box.H_y - y) / (np.sqrt(2) * s)))

    def gauss(r):
        return np.exp(-0.5 * r * r / sd ** 2) / np.sqrt(2 * np.pi * sd ** 2)

    eps = np.zeros((3, 3, 3))
    eps[0, 1, 2] = eps[1, 2, 0] = eps[2, 0, 1] = 1
    eps[0, 2, 1] = eps[2, 1, 0] = eps[1, 0, 2] = -1
    dipoles = res.stresslets + 0.5 * np.einsum("ijk,nk->nij", eps, torques)
    dipole_force = (dipoles[:, :, 1] * (gauss(box.H_y - y) - gauss(y))[:, None]).sum(axis=0)
    expected = body * box.volume + (inside[:, None] * forces).sum(axis=0) + dipole_force
    wall_force = (res.wall_stress[0] + res.wall_stress[1]) * box.L_x * box.L_z
    scale = np.abs(forces).sum() + np.abs(body).max() * box.volume
    assert np.abs(wall_force[[0, 2]] - expected[[0, 2]]).max() < 1e-4 * scale
    np.testing.assert_allclose(res.force_on_fluid, wall_force)


def test_stresslets_optional_and_cg_controls():
    """stresslets=False costs one solve; tol bounds the residual; a converged guess needs no iteration."""
    rng = np.random.default_rng(11)
    box = Box(12.0, 12.0, 12.0, walls=True)
    n = 30
    pos = _random_positions(rng, box, n, 1.2)
    forces = rng.normal(size=(n, 3))
    plain = Mobility(box, np.ones(n), grid_spacing=0.5, stresslets=False, planner=ESTIMATE)
    res = plain.solve(pos, forces, body_force=(0, 0, 1.0))
    assert res.solves == 1 and res.cg_iterations == 0 and not res.stresslets.any()
    iters = []
    for tol in (1e-2, 1e-4, 1e-6):
        mob = Mobility(box, np.ones(n), grid_spacing=0.5, stresslets=True, tol=tol, planner=ESTIMATE)
        res = mob.solve(pos, forces, body_force=(0, 0, 1.0))
        assert res.cg_residual <= tol
        assert res.solves == 1 + res.cg_iterations
        rel = np.linalg.norm(res.strain_rates) / np.linalg.norm(res.stresslets) * (20 / 3 * np.pi)
        assert rel < 10 * tol
        iters.append(res.cg_iterations)
    assert iters[0] < iters[1] < iters[2]
    again = mob.solve(pos, forces, body_force=(0, 0, 1.0), stresslet_guess=res.stresslets)
    assert again.cg_iterations <= 1
    np.testing.assert_allclose(again.velocities, res.velocities, atol=1e-5 * np.abs(res.velocities).max())


def test_stresslet_cg_that_stops_early_warns_with_its_residual():
    """Non-convergence is a warning naming the iterations and the residual reached, not an error;
    the residual it reports is the one in the result."""
    from particles.errors import ConvergenceWarning

    rng = np.random.default_rng(3)
    box = Box(10.0, 12.0, 11.0, walls=True)
    pos = _random_positions(rng, box, 12, 1.0)
    mob = Mobility(box, np.ones(12), grid_spacing=1 / 3, stresslets=True, tol=1e-12, max_iter=2, planner=ESTIMATE)
    with pytest.warns(ConvergenceWarning, match=r"after 2 iterations \(max_iter\) at relative residual") as rec:
        res = mob.solve(pos, rng.normal(size=(12, 3)))
    assert res.cg_iterations == 2 and res.cg_residual > 1e-12
    assert f"{res.cg_residual:.3g}" in str(rec[0].message)


@pytest.mark.parametrize("walls", [True, False])
@pytest.mark.parametrize("radii", ["mono", "bi"])
@pytest.mark.parametrize("stresslets", [False, True])
def test_solve_without_rotations_gives_the_same_velocities(walls, radii, stresslets):
    """rotations=False (what the dynamics asks for) leaves out rotations and strain rates and,
    without stresslets, the velocity gradient; velocities and wall stress are those of the full
    solve to round-off, also with envelopes crossing the walls."""
    rng = np.random.default_rng(5)
    box = Box(9.0, 10.0, 11.0, walls=walls)
    n = 24
    pos = _random_positions(rng, box, n, 0.0)
    if walls:
        pos[:3, 1] = [0.15, 1.1, 9.7]
    a = np.ones(n) if radii == "mono" else rng.choice([0.7, 1.0], n)
    mob = Mobility(box, a, grid_spacing=0.35, stresslets=stresslets, tol=1e-6, planner=ESTIMATE)
    forces = rng.normal(size=(n, 3))
    first = mob.solve(pos, forces, body_force=(0.0, 0.0, 0.3), rotations=False)  # no dipole envelope yet
    full = mob.solve(pos, forces, body_force=(0.0, 0.0, 0.3))
    fast = mob.solve(pos + [0.1, 0.0, 0.1], forces, body_force=(0.0, 0.0, 0.3))    # stale dipole envelope
    fast = mob.solve(pos, forces, body_force=(0.0, 0.0, 0.3), rotations=False)
    assert np.array_equal(first.velocities, fast.velocities)
    assert fast.rotations is None and fast.strain_rates is None
    assert full.rotations.shape == (n, 3) and full.strain_rates.shape == (n, 3, 3)
    scale = np.abs(full.velocities).max()
    np.testing.assert_allclose(fast.velocities, full.velocities, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(fast.stresslets, full.stresslets, rtol=0, atol=1e-13 * np.abs(full.stresslets).max())
    np.testing.assert_allclose(fast.wall_stress, full.wall_stress, rtol=0, atol=1e-13 * np.abs(full.wall_stress).max())
    assert fast.solves == full.solves


@pytest.mark.parametrize("walls", [True, False])
def test_warm_start_fused_into_the_force_solve(monkeypatch, walls):
    """A stresslet CG started from the stresslets the previous solve returned takes the forces and the
    start in one Stokes solve (1 + CG iterations, not 2 + CG iterations) and estimates ||e0|| from
    that solve's A s0; the estimate is recomputed every FUSED_START_AGE + 1 solves. Along a moving
    trajectory (two species) the true relative residual, ||E left|| against ||e0|| of a solve
    without stresslets, stays at tol to 1e-3 of it, as the unfused solves' does; the answers of
    the two agree to the tolerance."""
    import particles.fcm.fcm_mobility as M

    rng = np.random.default_rng(8)
    box = Box(9.0, 10.0, 9.0, walls=walls)
    n = 40
    a = rng.choice([0.7, 1.0], n)
    pos0 = _random_positions(rng, box, n, 1.0)
    forces = rng.normal(size=(n, 3))
    body = (0.0, 0.0, 0.5) if walls else (0.0, 0.0, 0.0)
    tol = 1e-3
    bare = Mobility(box, a, grid_spacing=0.35, stresslets=False, planner=ESTIMATE)

    def trajectory(age, steps=20):
        monkeypatch.setattr(M, "FUSED_START_AGE", age)
        mob = Mobility(box, a, grid_spacing=0.35, stresslets=True, tol=tol, planner=ESTIMATE)
        pos, guess, out = pos0.copy(), None, []
        for _ in range(steps):
            res = mob.solve(pos, forces, body_force=body, stresslet_guess=guess)
            e0 = bare.solve(pos, forces, body_force=body).strain_rates
            out.append((res, np.linalg.norm(res.strain_rates) / np.linalg.norm(e0), mob.warm_references[0][2]))
            pos, guess = pos + 0.01 * res.velocities / np.abs(res.velocities).max(), res.stresslets
        return out

    fused, plain = trajectory(M.FUSED_START_AGE), trajectory(0)
    ages = [age for _, _, age in fused]
    assert ages == list(range(17)) + [0, 1, 2]             # recomputed after 16 estimates
    for k, ((f, rf, age), (p, rp, _)) in enumerate(zip(fused, plain)):
        assert p.solves == (1 if k == 0 else 2) + p.cg_iterations
        assert f.solves == (1 if age else 2 - (k == 0)) + f.cg_iterations
        assert rf <= tol * (1 + 1e-3) and rp <= tol * (1 + 1e-3)
        scale = np.abs(p.velocities).max()
        np.testing.assert_allclose(f.velocities, p.velocities, rtol=0, atol=2 * tol * scale)
    assert [f.cg_iterations for f, _, _ in fused] == [p.cg_iterations for p, _, _ in plain]
    np.testing.assert_allclose([r for _, r, _ in fused], [r for _, r, _ in plain], rtol=1e-3)
    saved = sum(1 for age in ages if age)                   # one Stokes solve per fused start
    assert sum(f.solves for f, _, _ in fused) == sum(p.solves for p, _, _ in plain) - saved


def test_fused_start_not_taken_after_a_large_move():
    """The previous solve's stresslets passed as the guess at a configuration where particles moved
    more than FUSED_START_MOVE smallest radii: the start is not fused (2 + CG iterations Stokes solves,
    as an unfused warm start) and the residual relative to the exact ||e0|| is at tol; a move within
    the bound (minimum image across the periodic x boundary included) is fused (1 + iterations)."""
    import particles.fcm.fcm_mobility as M

    rng = np.random.default_rng(11)
    box = Box(9.0, 10.0, 9.0, walls=True)
    n = 30
    a = rng.choice([0.7, 1.0], n)
    pos = _random_positions(rng, box, n, 1.0)
    pos[0, 0] = 8.95                                          # wraps across x = L_x below
    forces = rng.normal(size=(n, 3))
    tol = 1e-4
    mob = Mobility(box, a, grid_spacing=0.35, stresslets=True, tol=tol, planner=ESTIMATE)
    bare = Mobility(box, a, grid_spacing=0.35, stresslets=False, planner=ESTIMATE)
    first = mob.solve(pos, forces, body_force=(0.0, 0.0, 0.5))

    near = pos.copy()
    near[0, 0] += 0.1                                         # 8.95 -> 9.05 = 0.05 (+L_x): moved 0.1
    near[1, 2] += 0.9 * M.FUSED_START_MOVE * a.min()
    res = mob.solve(near, forces, body_force=(0.0, 0.0, 0.5), stresslet_guess=first.stresslets)
    assert mob.warm_references[0][2] == 1 and res.solves == 1 + res.cg_iterations

    far = near.copy()
    far[2, 2] += 1.5 * M.FUSED_START_MOVE * a.min()                     # over the bound
    res = mob.solve(far, forces, body_force=(0.0, 0.0, 0.5), stresslet_guess=res.stresslets)
    assert mob.warm_references[0][2] == 0 and res.solves == 2 + res.cg_iterations
    e0 = bare.solve(far, forces, body_force=(0.0, 0.0, 0.5)).strain_rates
    assert np.linalg.norm(res.strain_rates) / np.linalg.norm(e0) <= tol * (1 + 1e-3)
