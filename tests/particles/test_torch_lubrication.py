"""The lubrication operator assembled on the torch device (particles.backends.torch_lubrication) against the
host one (particles.near_field.lubrication.LubricationOperator), and the lubricated solve of the torch backend
against the Numba backend's.

Two kinds of positions: dense random starts (phi_B = 0.4, many pairs below 0.1 abar) and placed
pairs and wall spheres at gaps from 1e-5 (below GAP_MIN, where the gap is held) through the taper
and the tangential cut-off to beyond GAP_CUT; one or two species, walls or periodic in y. With a
CUDA device the same runs there.
"""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from particles.motion.initial import composition, random_start  # noqa: E402
from particles.near_field.lubrication import (GAP_CUT, Correction, LubricationOperator, _psd,  # noqa: E402
                                   multigrid_preconditioner)
from particles.backends.torch_lubrication import DeviceCorrection, DeviceSplines, TorchLubrication, psd2  # noqa: E402

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
CASES = [(True, False), (True, True), (False, False), (False, True)]
IDS = ["walls-mono", "walls-bi", "periodic-mono", "periodic-bi"]


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def dense_start(walls, bidisperse, side=8.0):
    comp = composition(side, side, side, 0.4, "bidisperse" if bidisperse else "monodisperse",
                       0.6 if bidisperse else 1.0, 0.5)
    lengths = np.full(3, side)
    return random_start(comp, lengths, walls, seed=3), comp.radii, lengths


def placed(walls, bidisperse):
    """16 pairs at gaps 1e-5 ... 1.2 abar (lines of centres in random directions) 7 apart in the
    middle of a 28^3 box, and, with walls, 16 spheres at gaps 1e-5 ... 1.2 a from the lower or upper
    wall; no other sphere is within GAP_CUT of another."""
    rng = np.random.default_rng(7)
    big, small = 1.0, (0.6 if bidisperse else 1.0)
    pos, radii = [], []
    for k, gap in enumerate(np.geomspace(1e-5, 1.2, 16)):
        a1, a2 = (big, small) if k % 2 else (small, big)
        c = np.array([3.5 + 7.0 * (k % 4), 14.0, 3.5 + 7.0 * (k // 4)])
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        h = gap * 0.5 * (a1 + a2)
        pos += [c - u * (a1 + 0.5 * h), c + u * (a2 + 0.5 * h)]
        radii += [a1, a2]
    if walls:
        for k, gap in enumerate(np.geomspace(1e-5, 1.2, 16)):
            a = big if k % 3 else small
            y = a * (1.0 + gap)
            pos.append([3.5 + 7.0 * (k % 4), y if k % 2 else 28.0 - y, 3.5 + 7.0 * (k // 4)])
            radii.append(a)
    return np.array(pos), np.array(radii), np.full(3, 28.0)


def both(pos, radii, lengths, walls, device, kind="chebyshev"):
    corr = Correction.for_radii(radii, 1.0 / 3.0)         # the packaged tables
    host = LubricationOperator(pos, radii, lengths, walls, correction=corr)
    dev = TorchLubrication(pos, radii, lengths, walls, 1.0, corr, torch.device(device), kind)
    return host, dev


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("start", ["dense", "placed"])
@pytest.mark.parametrize("walls, bidisperse", CASES, ids=IDS)
def test_device_operator_is_the_host_operator(walls, bidisperse, start, device):
    """The same pairs and wall spheres; R_lub, R~ and R~ + R_lub entry by entry; R_lub x, the
    Chebyshev preconditioner (interval and degree) and the lubrication stress within 1e-13 of the
    host's (measured 2e-16 to 7e-15 on the CPU)."""
    pos, radii, lengths = (dense_start if start == "dense" else placed)(walls, bidisperse)
    host, dev = both(pos, radii, lengths, walls, device)
    assert host.active and dev.active
    np.testing.assert_array_equal(np.stack([dev.i.cpu().numpy(), dev.j.cpu().numpy()], 1), host.pairs)
    np.testing.assert_array_equal(dev.wall_idx.cpu().numpy(), host.wall_idx)
    if start == "placed":          # every placed pair and wall sphere below GAP_CUT, no other
        near = np.count_nonzero(np.geomspace(1e-5, 1.2, 16) < GAP_CUT)
        assert len(host.pairs) == near and len(host.wall_idx) == (near if walls else 0)
    assert rel(dev.matrix().toarray(), host.matrix.toarray()) < 1e-13
    model, full, _ = host.near_field()
    dmodel, dfull = dev.near_field()
    assert rel(dmodel.toarray(), model.toarray()) < 1e-13 and rel(dfull.toarray(), full.toarray()) < 1e-13
    _, _, _, lo, hi, degree = host.chebyshev_parts()
    assert abs(dev.lo - lo) <= 1e-13 * lo and abs(dev.hi - hi) <= 1e-13 * hi and dev.degree == degree
    rng = np.random.default_rng(1)
    y = rng.normal(size=6 * len(radii))
    assert rel(dev.resistance(y), host.matrix @ y) < 1e-13
    assert rel(dev.precondition(y), host.preconditioner("chebyshev")(y)) < 1e-13
    u, w = rng.normal(size=(len(radii), 3)), rng.normal(size=(len(radii), 3))
    assert rel(dev.stresslets(u, w), host.stresslets(u, w)) < 1e-13


def test_device_splines_are_scipys_and_psd2_is_eigh():
    """DeviceSplines evaluate scipy's CubicSplines (scalar and 2 x 2 valued) inside, at and outside
    the knots to 1e-14; psd2 gives numpy's eigh-based positive semi-definite part of definite,
    indefinite, negative definite and repeated-eigenvalue matrices to 1e-14."""
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(-7, 1, 30))
    scalar = [CubicSpline(x, rng.normal(size=30)) for _ in range(3)]
    matrix = [CubicSpline(x, rng.normal(size=(30, 2, 2))) for _ in range(2)]
    xq = np.concatenate([rng.uniform(-8, 2, 200), x])
    which = rng.integers(0, 3, xq.size)
    got = DeviceSplines(scalar, "cpu")(torch.as_tensor(xq), torch.as_tensor(which)).numpy()
    want = np.array([scalar[k](v) for k, v in zip(which, xq)])
    assert rel(got, want) < 1e-14
    which = which % 2
    got = DeviceSplines(matrix, "cpu")(torch.as_tensor(xq), torch.as_tensor(which)).numpy()
    want = np.stack([matrix[k](v) for k, v in zip(which, xq)])
    assert got.shape == (xq.size, 2, 2) and rel(got, want) < 1e-14
    with pytest.raises(ValueError, match="share their knots"):
        DeviceSplines([scalar[0], CubicSpline(x + 1.0, np.ones(30))], "cpu")
    m = rng.normal(size=(400, 2, 2))
    m = m + m.transpose(0, 2, 1)
    m[:10] = np.eye(2) * rng.normal(size=(10, 1, 1))             # repeated eigenvalues, either sign
    m[10:20] = m[10:20] @ m[10:20]                                 # positive semi-definite
    m[20:30] = -m[20:30] @ m[20:30]                                # negative semi-definite
    got = psd2(torch.as_tensor(m)).numpy()
    assert rel(got, _psd(m)) < 1e-14
    assert np.linalg.eigvalsh(got).min() > -1e-14 * np.abs(m).max()


@pytest.mark.parametrize("device", DEVICES)
def test_device_modes_are_the_host_modes(device):
    """Every mode of DeviceCorrection (pair, wall: squeeze and normal, FCM's own, tangential
    blocks) against Correction's, bidisperse table, gaps 1e-6 ... 2 across GAP_MIN, the taper,
    TANGENTIAL_CUT and GAP_CUT, all pair kinds and both species: within 1e-13."""
    radii = np.array([1.0, 0.6])
    corr = Correction.for_radii(radii, 1.0 / 3.0)
    dc = DeviceCorrection(corr, torch.device(device))
    g = np.concatenate([np.geomspace(1e-6, 2.0, 300), [1e-3, 0.3, 0.75, 1.0]])
    for k in range(3):
        for name in ("pair", "pair_fcm", "pair_tangential", "pair_tangential_fcm"):
            got = getattr(dc, name)(torch.as_tensor(g, device=device), torch.full(g.shape, k, device=device))
            want = getattr(corr, name)(g, k)
            assert rel(got.cpu().numpy(), want) < 1e-13, (name, k)
    for s in range(2):
        for name in ("wall", "wall_fcm", "wall_tangential", "wall_tangential_fcm"):
            got = getattr(dc, name)(torch.as_tensor(g, device=device), torch.full(g.shape, s, device=device))
            want = getattr(corr, name)(g, s)
            assert rel(got.cpu().numpy(), want) < 1e-13, (name, s)


def test_spread_out_spheres_are_not_lubricated():
    """No pair within GAP_CUT and no sphere near a wall: the device operator is inactive, its
    matrix zero and its preconditioner the identity, as the host's."""
    pos = np.array([[2.0, 5.0, 2.0], [6.5, 5.0, 2.0], [2.0, 5.0, 6.5]])
    host, dev = both(pos, np.ones(3), np.full(3, 10.0), True, "cpu")
    assert not host.active and not dev.active and len(dev.i) == 0 and len(dev.wall_idx) == 0
    y = np.arange(18.0)
    assert np.array_equal(dev.precondition(y), y) and not dev.matrix().toarray().any()


def test_multigrid_from_the_device_matrices_is_the_host_multigrid():
    """kind "multigrid" downloads R~ and R~ + R_lub and runs the host's pyamg V-cycles: the same
    preconditioner as LubricationOperator.preconditioner("multigrid") to 1e-10."""
    pos, radii, lengths = dense_start(True, True)
    host, dev = both(pos, radii, lengths, True, "cpu", kind="multigrid")
    y = np.random.default_rng(2).normal(size=6 * len(radii))
    assert rel(dev.precondition(y), host.preconditioner("multigrid")(y)) < 1e-10
    assert rel(dev.precondition(y), multigrid_preconditioner(*host.near_field()[:2])(y)) < 1e-10


@pytest.mark.parametrize("walls", [True, False], ids=["walls", "periodic"])
@pytest.mark.parametrize("bidisperse", [False, True], ids=["mono", "bi"])
@pytest.mark.parametrize("device", DEVICES)
def test_lubricated_solve_matches_numba(walls, bidisperse, device):
    """The lubricated coupled solve of the torch backend (operator assembled and applied on the
    device, Chebyshev preconditioner there) against the Numba backend's host one, at a dense random
    start (phi_B = 0.4, 8a box), GMRES and stresslet CG at 1e-4: the same GMRES iterations, and
    velocities, rotation rates, stresslets, lubrication forces and stress within 1e-10 (measured
    1e-14 to 4e-13 in a 10a box at tol 1e-6)."""
    from particles import Box, Mobility

    pos, radii, lengths = dense_start(walls, bidisperse)
    f = np.random.default_rng(0).normal(size=(len(radii), 3))
    out = {}
    for backend in ("numba", "torch"):
        mob = Mobility(Box(*lengths, walls=walls), radii, grid_spacing=1 / 3, tol=1e-4, lubrication=True,
                       lubrication_tol=1e-4, planner="FFTW_ESTIMATE", backend=backend,
                       device=device if backend == "torch" else "cpu")
        out[backend] = mob.solve(pos, f, body_force=(0.0, 0.0, 0.0288 if walls else 0.0))
    a, b = out["numba"], out["torch"]
    assert a.lubrication_iterations == b.lubrication_iterations > 3
    for field in ("velocities", "rotations", "stresslets", "lubrication_stress", "lubrication_forces"):
        assert rel(getattr(b, field), getattr(a, field)) < 1e-10, field
    assert math.isfinite(b.timings["lubrication_setup"])


def test_too_little_device_memory_is_one_line_before_allocation(monkeypatch):
    """The operator's memory is checked against the device's free memory before anything is
    allocated there: per solve with the actual pairs (TorchLubrication), and before a run with
    PLANNED_PAIRS_PER_SPHERE pairs per sphere (preflight with lubrication); the free-memory query is
    replaced, as if the CPU were a small GPU."""
    import particles.backends.torch_fcm as T
    import particles.backends.torch_preflight as P
    from particles import Box, Mobility
    from particles.errors import BackendError

    pos, radii, lengths = dense_start(True, True)
    corr = Correction.for_radii(radii, 1.0 / 3.0)
    monkeypatch.setattr(T, "device_free_bytes", lambda device: 1 << 20)
    with pytest.raises(BackendError, match=rf"lubrication operator of {len(radii)} spheres and \d+ close pairs "
                                           r"needs about 0\.\d\d GiB, 0\.00 GiB are free; allowed: a smaller box") as err:
        TorchLubrication(pos, radii, lengths, True, 1.0, corr, "cpu")
    assert "\n" not in str(err.value)
    box = Box(20.0, 20.0, 20.0)
    radii = np.ones(1500)
    g = Mobility(box, radii[:4], grid_spacing=1 / 3, backend="numba").grid
    need = T.memory_estimate(g, radii.size, 13, "float64")
    monkeypatch.setattr(T, "device_free_bytes", lambda device: int(need / T.MEMORY_FRACTION) + (16 << 20))
    P.preflight(box, radii, 1 / 3, device="cpu")                       # the FCM alone fits
    with pytest.raises(BackendError, match=r"lubrication operator of 1500 spheres and 15000 close pairs"):
        P.preflight(box, radii, 1 / 3, device="cpu", lubrication=True)
