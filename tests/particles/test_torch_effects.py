"""The contact side of a torch step (particles.backends.torch_effects) against the Numba effects.

Dense contact networks with deep overlaps, both walls or periodic in y, one or two species:
forces, contact stress and active counts, the linearised stiffness, the step guard (IMEX and
explicit mobility), the closest approaches and the whole IMEX Newton step agree with the Numba
code to round-off. With a CUDA device the same runs there.
"""

import dataclasses
import math

import numpy as np
import pytest

from particles.fcm.cells import NeighbourList
from particles.motion.contact import R_REF_FACTOR
from particles.motion.dynamics import SimConfig, Stepper, _min_gaps, imex_newton
from particles.motion.effects import Stiffness, build_force_effects

torch = pytest.importorskip("torch")
from particles.backends.torch_effects import TorchStiffness, device_effects, imex_newton_torch  # noqa: E402

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def dense(walls, bidisperse, seed=4):
    """Spheres in a 9 x 9 x 9 box (phi about 0.3) grown as touching clusters: most are placed at
    1.0003-1.0049 of the contact distance 2 abar from an earlier one, inside the force range
    2.01 abar (Eq. 1 forces up to about 0.9 of its value at contact, as in a developed run),
    none closer than contact to any; with walls some are as close to them."""
    rng = np.random.default_rng(seed)
    cfg = SimConfig(L_x=9.0, H_y=9.0, L_z=9.0, f_D=0.144, walls=walls,
                    effects=("walls", "contact") if walls else ("contact",), dt=4e-3)
    n = 90 if bidisperse else 50
    radii = np.where(rng.random(n) < 0.5, 0.6, 1.0) if bidisperse else np.ones(n)
    lengths = cfg.lengths
    periodic = np.array([True, not walls, True])
    pos = np.empty((n, 3))
    k = 0
    while k < n:
        if k and rng.random() < 0.8:           # touch an earlier sphere
            m = rng.integers(k)
            u = rng.normal(size=3)
            p = pos[m] + u / np.linalg.norm(u) * rng.uniform(1.0003, 1.0049) * (radii[m] + radii[k])
        else:
            p = rng.uniform(0, 1, 3) * lengths
            if walls and k < 6:                # pressed into a wall (contact range 1.005 a)
                gap = rng.uniform(1.0002, 1.0048) * radii[k]
                p[1] = gap if k % 2 else lengths[1] - gap
        if walls:
            if not radii[k] <= p[1] <= lengths[1] - radii[k]:
                continue
        p = np.where(periodic, p % lengths, p)
        d = pos[:k] - p
        d -= periodic * lengths * np.rint(d / lengths)
        if np.all(np.sqrt((d ** 2).sum(1)) > (radii[:k] + radii[k])):
            pos[k] = p
            k += 1
    nlist = NeighbourList(lengths, periodic, R_REF_FACTOR * radii.max(), cfg.skin, capacity=8 * n)
    nlist.build(pos)
    return cfg, radii, pos, nlist, build_force_effects(cfg, radii, nlist), rng


CASES = [(True, False), (True, True), (False, True)]
IDS = ["walls-mono", "walls-bi", "periodic-bi"]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("walls, bidisperse", CASES, ids=IDS)
def test_forces_stress_and_stiffness(walls, bidisperse, device):
    cfg, radii, pos, nlist, effects, rng = dense(walls, bidisperse)
    dev = device_effects(effects, torch.device(device))
    n = len(radii)
    f, s = np.zeros((n, 3)), np.zeros((n, 3, 3))
    active = sum(e(pos, f, s) for e in effects)
    p = torch.as_tensor(pos, device=device)
    ft = torch.zeros((n, 3), dtype=torch.float64, device=device)
    st = torch.zeros((n, 3, 3), dtype=torch.float64, device=device)
    active_t = sum(e(p, ft, st) for e in dev)
    assert active_t == active > n / 2
    assert rel(ft.cpu(), f) < 1e-12 and rel(st.cpu(), s) < 1e-12
    # the linearisation at displaced positions
    y = pos + rng.normal(scale=2e-3, size=pos.shape)
    stiff = Stiffness(n, nlist.npairs)
    for e in effects:
        e.linearise(y, stiff)
    stiff_t = TorchStiffness(n, nlist.npairs, torch.device(device))
    for e in dev:
        e.linearise(torch.as_tensor(y, device=device), stiff_t)
    kn = stiff_t.kn.cpu().numpy()
    on = stiff.kn != 0
    assert np.array_equal(kn != 0, on) and on.sum() > n / 2
    assert rel(kn, stiff.kn) < 1e-12 and rel(stiff_t.kw.cpu(), stiff.kw) < 1e-12
    assert rel(stiff_t.unit.cpu().numpy()[on], stiff.unit[on]) < 1e-12
    assert rel(stiff_t.forces.cpu(), stiff.forces) < 1e-12
    if walls:
        assert np.count_nonzero(stiff.kw) > 0          # spheres pressed into the walls


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("walls, bidisperse", CASES, ids=IDS)
def test_guard_and_closest_approach(walls, bidisperse, device):
    cfg, radii, pos, nlist, effects, rng = dense(walls, bidisperse)
    dev = device_effects(effects, torch.device(device))
    p = torch.as_tensor(pos, device=device)
    largest = {}
    for scale in (1e-4, 1e-2):                       # inside and beyond the approach allowance
        disp = rng.normal(scale=scale, size=pos.shape)
        dp = torch.as_tensor(disp, device=device)
        for m in (0.0, 0.35):
            for e, et in zip(effects, dev):
                a, b = e.guard(pos, disp, 4e-3, m), et.guard(p, dp, 4e-3, m)
                assert abs(a - b) <= 1e-12 * a, (e.name, scale, m, a, b)
                largest[e.name] = max(largest.get(e.name, 0.0), a)
    assert all(v > 1 for v in largest.values()), largest     # steps the guard refuses, for each effect
    gaps = _min_gaps(pos, radii, cfg.lengths, np.array([True, not walls, True]), nlist.pairs, nlist.npairs, walls)
    assert abs(dev[0].min_gap(p) - gaps[0]) < 1e-15 and gaps[0] < 1.001
    if walls:
        assert abs(dev[1].min_gap(p) - gaps[1]) < 1e-15


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("kind", ["monodisperse", "bidisperse"])
def test_imex_newton_step(kind, device):
    """The Newton problem of an SBDF2 step of a channel run (20 steps from a random start, a contact
    network pressed by the flow, both walls) on torch: the Numba step's displacement to 1e-12 a, its
    Newton count, its CG count within 2; and the displacement solves the step."""
    from particles.motion.dynamics import State, default_mobility
    from particles.motion.initial import composition, random_start

    cfg = SimConfig(L_x=8.0, H_y=8.0, L_z=8.0, f_D=0.144, effects=("walls", "contact"), dt=4e-3, kind=kind,
                    lam=0.6 if kind == "bidisperse" else 1.0, beta=0.5 if kind == "bidisperse" else 0.0,
                    planner="estimate")
    comp = composition(cfg.L_x, cfg.H_y, cfg.L_z, cfg.phi_B, cfg.kind, cfg.lam, cfg.beta)
    radii = comp.radii
    st = Stepper(cfg, radii, default_mobility(cfg, radii))
    state = State(positions=random_start(comp, cfg.lengths, True, seed=11), images=np.zeros((comp.n, 3), np.int64))
    ev = st.evaluate(state.positions)
    for _ in range(20):
        ev = st.advance(state, ev)
    h, w = cfg.dt, cfg.dt / state.dt_prev                 # the next step's SBDF2 problem
    alpha = (1.0 + 2.0 * w) / (1.0 + w)
    rhs = (w * w / (1.0 + w)) * state.disp_prev + h * ((1.0 + w) * st.explicit_part(ev) - w * state.v_prev)
    pos = state.positions
    st._refresh(pos, rhs / alpha)
    nl, effects = st.nlist, st.force_effects
    dev = device_effects(effects, torch.device(device))
    tol = Stepper.NEWTON_TOL * radii.min()
    d, its, cgs, ok = imex_newton(effects, pos, rhs, alpha, h, radii, nl.pairs, nl.npairs, tol,
                                  Stepper.NEWTON_MAX, Stepper.CG_MAX, Stepper.NEWTON_ETA)
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), device=device)  # noqa: E731
    dt_, its_t, cgs_t, ok_t = imex_newton_torch(dev, t(pos), t(rhs), alpha, h, t(radii), tol, Stepper.NEWTON_MAX,
                                                Stepper.CG_MAX, Stepper.NEWTON_ETA)
    assert ok and ok_t and its >= 3 and ev.contacts > comp.n / 4
    assert its_t == its and abs(cgs_t - cgs) <= 2
    d_t = dt_.cpu().numpy()
    assert float(np.abs(d_t - d).max()) < 1e-12
    f, s = np.zeros(pos.shape), np.zeros((comp.n, 3, 3))
    for e in effects:
        e(pos + d_t, f, s)
    resid = alpha * d_t - h * f / (6 * math.pi * radii[:, None]) - rhs
    assert np.abs(resid).max() < alpha * tol


def test_stepper_runs_the_contact_side_on_the_backend_device():
    """With backend torch the Stepper's contact forces, guard and Newton step are the device
    effects' (and without contacts there are none)."""
    from particles.motion.dynamics import default_mobility
    from particles.motion.initial import composition, random_start

    cfg = SimConfig(L_x=8.0, H_y=8.0, L_z=8.0, f_D=0.144, effects=("walls", "contact"), dt=4e-3,
                    planner="estimate", backend="torch")
    comp = composition(cfg.L_x, cfg.H_y, cfg.L_z, cfg.phi_B, cfg.kind, cfg.lam, cfg.beta)
    st = Stepper(cfg, comp.radii, default_mobility(cfg, comp.radii))
    assert [e.name for e in st.device_effects] == ["contact", "wall_contact"]
    pos = random_start(comp, cfg.lengths, True, seed=1)
    ev = st.evaluate(pos)
    numba_forces, _, _ = Stepper(dataclasses.replace(cfg, backend="numba"), comp.radii,
                                 default_mobility(dataclasses.replace(cfg, backend="numba"), comp.radii)).effect_forces(pos)
    assert rel(ev.forces, numba_forces) < 1e-12 if np.abs(numba_forces).max() > 0 else np.all(ev.forces == 0)
    bare = dataclasses.replace(cfg, effects=("walls",))
    assert Stepper(bare, comp.radii, default_mobility(bare, comp.radii)).device_effects is None


def test_no_pairs_in_the_list():
    """A dilute box whose neighbour list is empty: no forces, a guard of 0, closest approach inf, and
    the Newton step is d = rhs / alpha in one iteration, as with Numba."""
    cfg = SimConfig(L_x=12.0, H_y=12.0, L_z=12.0, f_D=0.144, effects=("walls", "contact"), dt=4e-3)
    pos = np.array([[2.0, 3.0, 2.0], [8.0, 9.0, 8.0]])
    radii = np.ones(2)
    nlist = NeighbourList(cfg.lengths, np.array([True, False, True]), R_REF_FACTOR, cfg.skin)
    nlist.build(pos)
    assert nlist.npairs == 0
    effects = build_force_effects(cfg, radii, nlist)
    dev = device_effects(effects, torch.device("cpu"))
    p = torch.as_tensor(pos)
    f, s = torch.zeros((2, 3), dtype=torch.float64), torch.zeros((2, 3, 3), dtype=torch.float64)
    assert sum(e(p, f, s) for e in dev) == 0 and not f.any() and not s.any()
    assert dev[0].guard(p, torch.full((2, 3), 0.1, dtype=torch.float64), 4e-3, 0.35) == 0.0
    assert dev[0].min_gap(p) == math.inf and dev[1].min_gap(p) == 3.0
    rhs = np.full((2, 3), 1e-3)
    d, its, cgs, ok = imex_newton_torch(dev, p, torch.as_tensor(rhs), 1.5, 4e-3, torch.as_tensor(radii), 1e-8, 25,
                                        2000)
    d0, its0, _, ok0 = imex_newton(effects, pos, rhs, 1.5, 4e-3, radii, nlist.pairs, nlist.npairs, 1e-8, 25, 2000)
    assert ok and ok0 and its == its0 == 1 and cgs == 0
    assert np.allclose(d.numpy(), rhs / 1.5, rtol=0, atol=1e-15) and np.allclose(d0, rhs / 1.5, rtol=0, atol=1e-15)


def test_every_scene_effect_has_a_device_counterpart():
    """Whatever force effects a scene names (walls or not), the torch step has them all; an effect
    without a counterpart is a one-line BackendError naming what is allowed."""
    from particles.errors import BackendError

    for walls in (True, False):
        cfg = SimConfig(L_x=9.0, H_y=9.0, L_z=9.0, f_D=0.144, walls=walls,
                        effects=("walls", "contact") if walls else ("contact",))
        nlist = NeighbourList(cfg.lengths, np.array([True, not walls, True]), R_REF_FACTOR, cfg.skin)
        effects = build_force_effects(cfg, np.ones(3), nlist)
        assert [e.name for e in device_effects(effects, torch.device("cpu"))] == [e.name for e in effects]

    from particles.motion.effects import ForceEffect

    class Magnetic(ForceEffect):
        name = "magnetic"

    with pytest.raises(BackendError, match=r"^effect 'magnetic' has no torch implementation \(allowed with "
                                           r"backend 'torch': contact; or backend 'numba'\)$"):
        device_effects([Magnetic()], torch.device("cpu"))
