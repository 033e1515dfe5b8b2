"""FCM kernels: spreading against a direct sum, interpolation as its adjoint, no thread races."""

import numba as nb
import numpy as np
import pytest

from particles import Box, Mobility
from particles.fcm import fcm_kernels as K


def _factors(y, h, n_nodes, sigma, radius):
    """Direct 1-D envelope factors: nodes within the radius, normalised as documented."""
    j = np.arange(int(np.floor((y - radius) / h)) - 1, int(np.ceil((y + radius) / h)) + 2)
    d = j * h - y
    keep = np.abs(d) <= radius
    j, d = j[keep], d[keep]
    gm = np.exp(-0.5 * d ** 2 / sigma[0] ** 2)
    gm /= h * gm.sum()
    gd = np.exp(-0.5 * d ** 2 / sigma[1] ** 2)
    dgd = -d / sigma[1] ** 2 * gd
    dgd /= -h * (d * dgd).sum()
    gd /= h * gd.sum()
    return j % n_nodes, gm, gd, dgd


def _direct_spread(mob, pos, forces, dipoles):
    g = mob.grid
    out = np.zeros((3,) + g.shape)
    for n in range(pos.shape[0]):
        sig = (mob.sigma_m[n], mob.sigma_d[n])
        fx = _factors(pos[n, 0], g.dx, g.nx, sig, mob.trunc[n])
        fy = _factors(pos[n, 1], g.dy, g.nyp, sig, mob.trunc[n])
        fz = _factors(pos[n, 2], g.dz, g.nz, sig, mob.trunc[n])
        mono = np.einsum("a,b,c->abc", fx[1], fy[1], fz[1])
        grads = [np.einsum("a,b,c->abc", fx[3], fy[2], fz[2]),
                 np.einsum("a,b,c->abc", fx[2], fy[3], fz[2]),
                 np.einsum("a,b,c->abc", fx[2], fy[2], fz[3])]
        ix = np.ix_(fx[0], fy[0], fz[0])
        for i in range(3):
            field = forces[n, i] * mono + sum(dipoles[n, i, j] * grads[j] for j in range(3))
            np.add.at(out[i], ix, field)
    return out


@pytest.fixture
def scene():
    rng = np.random.default_rng(3)
    box = Box(7.0, 8.0, 9.0, walls=True)
    n = 40
    pos = rng.uniform(0, 1, (n, 3)) * box.lengths
    pos[:4, 1] = [0.2, 1.1, 7.5, 8.0]               # envelopes crossing both walls
    radii = rng.choice([0.8, 1.0], n)
    mob = Mobility(box, radii, grid_spacing=0.4, planner="FFTW_ESTIMATE")
    mob._set_positions(pos)
    return mob, pos, rng.normal(size=(n, 3)), rng.normal(size=(n, 3, 3)), rng


def test_envelope_factors_are_the_normalised_gaussians(scene):
    """The 1-D factors (computed by recurrence from four exponentials) against direct exponentials."""
    mob, pos, _, _, _ = scene
    g = mob.grid
    for n in range(mob.n):
        for d, (h, nodes) in enumerate(zip(g.spacing, (g.nx, g.nyp, g.nz))):
            j, gm, gd, dgd = _factors(pos[n, d], h, nodes, (mob.sigma_m[n], mob.sigma_d[n]), mob.trunc[n])
            w = mob._idx.shape[2]
            keep = (mob._gm[n, d, :w] != 0.0)
            assert np.array_equal(mob._idx[n, d][keep], j)
            for ours, ref in ((mob._gm, gm), (mob._gd, gd), (mob._dgd, dgd)):
                np.testing.assert_allclose(ours[n, d, :w][keep], ref, rtol=0, atol=3e-14 * np.abs(ref).max())
                # the stored rows are padded to a multiple of 8 nodes with exact zeros
                assert ours.shape[2] % 8 == 0 and not np.any(ours[n, d, w:])


def _assert_spreads_match_direct_sum(mob, pos, forces, dipoles):
    """Multipole and monopole spreading of the mobility's stencils against the direct sum."""
    st = mob.stokes
    st.force[...] = 0.0
    K.spread_multipoles(st.force, mob._order, mob._start, mob._idx, mob._gm, mob._gd, mob._dgd,
                        forces, dipoles, mob.half)
    ref = _direct_spread(mob, pos, forces, dipoles)
    np.testing.assert_allclose(st.force, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    st.force[...] = 0.0
    K.spread_monopoles(st.force, mob._order, mob._start, mob._idx, mob._gm, forces, mob.half)
    ref = _direct_spread(mob, pos, forces, np.zeros_like(dipoles))
    np.testing.assert_allclose(st.force, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_spreading_matches_direct_sum(scene):
    mob, pos, forces, dipoles, _ = scene
    _assert_spreads_match_direct_sum(mob, pos, forces, dipoles)


@pytest.mark.parametrize("lengths, walls", [((3.1, 8.0, 4.3), True), ((3.7, 3.3, 4.1), False)])
def test_spreading_wraps_stencils_wider_than_the_box(lengths, walls):
    """Periodic directions shorter than a stencil: a particle reaches a node twice; still the direct sum."""
    rng = np.random.default_rng(8)
    box = Box(*lengths, walls=walls)
    n = 7
    pos = rng.uniform(0, 1, (n, 3)) * box.lengths
    mob = Mobility(box, rng.choice([0.8, 1.0], n), grid_spacing=0.4, planner="FFTW_ESTIMATE")
    assert 2 * mob.half + 1 > min(mob.grid.nx, mob.grid.nz)
    mob._set_positions(pos)
    forces, dipoles = rng.normal(size=(n, 3)), rng.normal(size=(n, 3, 3))
    _assert_spreads_match_direct_sum(mob, pos, forces, dipoles)


def test_spreading_overwrite_replaces_the_field(scene):
    """overwrite=True gives the spread field whatever the array held; the default adds to it."""
    mob, pos, forces, dipoles, rng = scene
    st = mob.stokes
    st.force[...] = 0.0
    K.spread_multipoles(st.force, mob._order, mob._start, mob._idx, mob._gm, mob._gd, mob._dgd,
                        forces, dipoles, mob.half)
    clean = st.force.copy()
    st.force[...] = rng.normal(size=st.force.shape)
    K.spread_multipoles(st.force, mob._order, mob._start, mob._idx, mob._gm, mob._gd, mob._dgd,
                        forces, dipoles, mob.half, True)
    assert np.array_equal(st.force, clean)
    st.force[...] = 0.0
    K.spread_monopoles(st.force, mob._order, mob._start, mob._idx, mob._gm, forces, mob.half)
    clean = st.force.copy()
    st.force[...] = 1.0
    K.spread_monopoles(st.force, mob._order, mob._start, mob._idx, mob._gm, forces, mob.half)
    np.testing.assert_allclose(st.force, clean + 1.0, rtol=0, atol=1e-12 * np.abs(clean).max())
    K.spread_monopoles(st.force, mob._order, mob._start, mob._idx, mob._gm, forces, mob.half, True)
    assert np.array_equal(st.force, clean)


def test_spreading_order_is_by_x_cell_then_y(scene):
    mob = scene[0]
    order, start = np.empty(mob.n, np.int64), np.empty(mob.grid.nx + 1, np.int64)
    K.sort_by_cell(mob._cells, mob.grid.nx, order, start)
    assert np.array_equal(mob._start, start)
    y = mob._idx[:, 1, mob.half]
    assert np.array_equal(mob._order, np.lexsort((y, mob._cells)))


def test_locality_order_is_the_lexsort_of_the_blocks(scene):
    mob = scene[0]
    centre = mob._idx[:, :, mob.half]
    block = max(mob.half, 1)
    assert np.array_equal(mob._locality, np.lexsort((centre[:, 2], centre[:, 1] // block, centre[:, 0] // block)))


def test_interpolation_is_adjoint_of_spreading(scene):
    """sum_grid q f . u dV = F . V - G : Gamma for any field u (q: the fluid quadrature)."""
    mob, pos, forces, dipoles, rng = scene
    st, g = mob.stokes, mob.grid
    u = rng.normal(size=st.velocity.shape)
    st.velocity[...] = u
    v = np.empty((mob.n, 3))
    grad = np.empty((mob.n, 3, 3))
    K.interpolate_velocity_gradient(st.velocity, mob._locality, mob._idx, mob._gm, mob._gd, mob._dgd, g.quad_y,
                                    g.cell_volume, mob.half, v, grad)
    v2 = np.empty((mob.n, 3))
    K.interpolate_velocity(st.velocity, mob._locality, mob._idx, mob._gm, g.quad_y, g.cell_volume, mob.half, v2)
    np.testing.assert_allclose(v2, v, rtol=1e-12, atol=1e-14)
    st.force[...] = 0.0
    K.spread_multipoles(st.force, mob._order, mob._start, mob._idx, mob._gm, mob._gd, mob._dgd,
                        forces, dipoles, mob.half)
    lhs = (st.force * u * g.quad_y[None, None, :, None]).sum() * g.cell_volume
    rhs = (forces * v).sum() - (dipoles * grad).sum()
    assert abs(lhs - rhs) < 1e-11 * abs(lhs)


def test_kernels_free_of_races(scene):
    """The spread field and the interpolated values do not depend on the thread count."""
    mob, pos, forces, dipoles, rng = scene
    st, g = mob.stokes, mob.grid
    st.velocity[...] = rng.normal(size=st.velocity.shape)
    results = []
    for threads in sorted({1, nb.config.NUMBA_NUM_THREADS}):
        nb.set_num_threads(threads)
        st.force[...] = 0.0
        K.spread_multipoles(st.force, mob._order, mob._start, mob._idx, mob._gm, mob._gd, mob._dgd,
                            forces, dipoles, mob.half)
        multi = st.force.copy()
        K.spread_monopoles(st.force, mob._order, mob._start, mob._idx, mob._gm, forces, mob.half, True)
        v = np.empty((mob.n, 3))
        grad = np.empty((mob.n, 3, 3))
        K.interpolate_velocity_gradient(st.velocity, mob._locality, mob._idx, mob._gm, mob._gd, mob._dgd,
                                        g.quad_y, g.cell_volume, mob.half, v, grad)
        v_only = np.empty((mob.n, 3))
        K.interpolate_velocity(st.velocity, mob._locality, mob._idx, mob._gm, g.quad_y, g.cell_volume,
                               mob.half, v_only)
        results.append((multi, st.force.copy(), v, grad, v_only))
    nb.set_num_threads(nb.config.NUMBA_NUM_THREADS)
    for a, b in zip(results[0], results[-1]):
        assert np.array_equal(a, b)
