"""Stokes solver of the FCM core: Poiseuille flow, Fourier modes against independent solutions."""

import numpy as np
import pytest

from particles import Box, Mobility, StokesSolver


def cheb(n):
    """Chebyshev points on [-1, 1] (x_j = cos(pi j / n)) and the differentiation matrix (Trefethen)."""
    x = np.cos(np.pi * np.arange(n + 1) / n)
    c = np.hstack([2.0, np.ones(n - 1), 2.0]) * (-1.0) ** np.arange(n + 1)
    dx = x[:, None] - x[None, :]
    d = np.outer(c, 1.0 / c) / (dx + np.eye(n + 1))
    return x, d - np.diag(d.sum(axis=1))


def channel_mode_chebyshev(kx, kz, amp, bump, dbump, height, y_out, n=72, mu=1.0):
    """Independent solution of one Fourier mode of channel Stokes flow by Chebyshev collocation.

    Force f = amp * bump(y) exp(i kx x + i kz z) on [0, H]; no slip. The v-eta system of
    docs/physics.md section 8:  mu L^2 v = D(i kx fx + i kz fz) + k^2 fy,  mu L eta = -(i kz fx - i kx fz).
    """
    x, d = cheb(n)
    y = height * (1 - x) / 2
    d = d * (-2.0 / height)
    k2 = kx * kx + kz * kz
    eye = np.eye(n + 1)
    lap = d @ d - k2 * eye
    fx, fy, fz = (a * bump(y) for a in amp)
    dfx, dfz = amp[0] * dbump(y), amp[2] * dbump(y)
    rhs_v = (1j * kx * dfx + 1j * kz * dfz + k2 * fy) / mu
    a4 = (lap @ lap).astype(complex)
    for row, op in ((0, eye[0]), (n, eye[n]), (1, d[0]), (n - 1, d[n])):
        a4[row] = op
        rhs_v[row] = 0.0
    v = np.linalg.solve(a4, rhs_v)
    rhs_e = -(1j * kz * fx - 1j * kx * fz) / mu
    a2 = lap.astype(complex)
    for row in (0, n):
        a2[row] = eye[row]
        rhs_e[row] = 0.0
    eta = np.linalg.solve(a2, rhs_e)
    dv = d @ v
    u = (1j * kx * dv - 1j * kz * eta) / k2
    w = (1j * kz * dv + 1j * kx * eta) / k2
    # evaluate the Chebyshev interpolants at the requested points; d/dy on the walls
    xo = 1 - 2 * np.asarray(y_out) / height
    out = []
    for f in (u, v, w):
        coef = np.polynomial.chebyshev.chebfit(x, f, n)
        out.append(np.polynomial.chebyshev.chebval(xo, coef))
    walls = np.array([[(d @ f)[0] for f in (u, v, w)], [(d @ f)[-1] for f in (u, v, w)]])  # y = 0, H
    return np.array(out), walls


def test_poiseuille_without_particles():
    """No particles: plane Poiseuille flow f y (H - y) / (2 mu) to 1e-8 relative."""
    f, mu, height = 0.0288, 1.3, 40.0
    box = Box(6.0, height, 8.0, walls=True)
    mob = Mobility(box, np.zeros(0), grid_spacing=0.5, stresslets=True, mu=mu)
    res = mob.solve(np.zeros((0, 3)), np.zeros((0, 3)), body_force=(0.0, 0.0, f), fluid=True)
    y = res.fluid.y
    exact = f * y * (height - y) / (2 * mu)
    uz = res.fluid.u[2]
    err = np.abs(uz - exact[None, :, None]).max() / exact.max()
    assert err < 1e-8
    assert np.abs(res.fluid.u[:2]).max() < 1e-8 * exact.max()
    # the walls carry the driving force: tau = f H / 2 on each
    np.testing.assert_allclose(res.wall_stress[:, 2], f * height / 2, rtol=1e-10)
    grad = mob.stokes.wall_gradient
    np.testing.assert_allclose(grad[0, 2], f * height / (2 * mu), rtol=1e-10)
    np.testing.assert_allclose(grad[1, 2], -f * height / (2 * mu), rtol=1e-10)
    np.testing.assert_allclose(res.force_on_fluid, [0, 0, f * box.volume], rtol=1e-10, atol=1e-12)


def _mode_field(solver, kx, kz, amp, bump):
    g = solver.grid
    x = np.arange(g.nx) * g.dx
    z = np.arange(g.nz) * g.dz
    lyp = g.nyp * g.dy
    y = np.arange(g.nyp) * g.dy
    y = np.where(y < g.box.H_y + 0.5 * (lyp - g.box.H_y), y, y - lyp)  # padding nodes below the wall
    phase = np.exp(1j * (kx * x[:, None, None] + kz * z[None, None, :]))
    for c in range(3):
        solver.force[c] = (amp[c] * bump(y)[None, :, None] * phase).real


def _mode_amplitude(solver, kx, kz):
    g = solver.grid
    x = np.arange(g.nx) * g.dx
    z = np.arange(g.nz) * g.dz
    phase = np.exp(-1j * (kx * x[:, None, None] + kz * z[None, None, :]))
    u = solver.velocity[:, :, : g.ny, :]
    return 2.0 * (u * phase[None]).mean(axis=(1, 3))


@pytest.mark.parametrize("y0, width", [(2.5, 0.5), (0.3, 0.4)], ids=["interior", "crossing-wall"])
def test_channel_mode_matches_chebyshev(y0, width):
    """One Fourier mode of a Gaussian force layer, inside and crossing the wall y = 0.

    The crossing layer is compared with the Chebyshev solution for the force truncated at
    the wall: the padding/correction method must make these identical.
    """
    box = Box(8.0, 6.0, 10.0, walls=True)
    solver = StokesSolver(box, 0.2, mu=1.0, pad=3.0, threads=1)
    kx, kz = 2 * np.pi / box.L_x, 2 * 2 * np.pi / box.L_z
    amp = np.array([0.7, -1.1, 0.4 + 0.3j])

    def bump(y):
        return np.exp(-0.5 * (y - y0) ** 2 / width ** 2)

    def dbump(y):
        return -(y - y0) / width ** 2 * bump(y)

    _mode_field(solver, kx, kz, amp, bump)
    solver.solve()
    got = _mode_amplitude(solver, kx, kz)
    y = np.arange(solver.grid.ny) * solver.grid.dy
    ref, ref_walls = channel_mode_chebyshev(kx, kz, amp, bump, dbump, box.H_y, y)
    err = np.abs(got - ref).max() / np.abs(ref).max()
    assert err < 1e-9, err
    # wall-normal derivative on both walls (used by the interpolation's end correction)
    g = solver.grid
    phase = np.exp(-1j * (kx * np.arange(g.nx)[:, None] * g.dx + kz * np.arange(g.nz)[None, :] * g.dz))
    got_walls = 2.0 * (solver.wall_gradient * phase).mean(axis=(2, 3))
    assert np.abs(got_walls - ref_walls).max() < 1e-8 * np.abs(ref_walls).max()
    # no slip holds on the wall nodes
    assert np.abs(solver.velocity[:, :, 0, :]).max() < 1e-10 * np.abs(ref).max()


def test_periodic_mode_exact():
    """Triply periodic: a Fourier-mode force gives u = (I - k k/k^2) f / (mu k^2) exactly."""
    box = Box(6.0, 5.0, 7.0, walls=False)
    mu = 0.8
    solver = StokesSolver(box, 0.5, mu=mu, threads=1)
    g = solver.grid
    k = np.array([2 * np.pi / box.L_x, 2 * 2 * np.pi / box.H_y, -2 * np.pi / box.L_z])
    f = np.array([1.0, 0.5, -2.0])
    x = np.arange(g.nx)[:, None, None] * g.dx
    y = np.arange(g.ny)[None, :, None] * g.dy
    z = np.arange(g.nz)[None, None, :] * g.dz
    phase = np.cos(k[0] * x + k[1] * y + k[2] * z)
    for c in range(3):
        solver.force[c] = f[c] * phase
    solver.solve()
    k2 = k @ k
    uhat = (f - k * (k @ f) / k2) / (mu * k2)
    for c in range(3):
        np.testing.assert_allclose(solver.velocity[c], uhat[c] * phase, atol=1e-12 * np.abs(uhat).max())
