"""AB2 integrator, guard, strain accounting, effects composition, minimum separations."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dyn_doubles import free_draining
from particles.motion.dynamics import (GuardError, SimConfig, State, Stepper, build_force_effects,
                                max_dt, simulate)
from particles.trajectory.h5md import read_trajectory


class WaveMobility:
    """V_z = c cos(k z) for every particle (no interactions): exact solution known."""

    def __init__(self, lz, c=1.0):
        self.k = 2 * math.pi / lz
        self.c = c

    def solve(self, positions, forces, torques=None, body_force=None, stresslet_guess=None, rotations=True):
        v = np.zeros_like(positions)
        v[:, 2] = self.c * np.cos(self.k * positions[:, 2])
        return SimpleNamespace(velocities=v, stresslets=np.zeros((len(v), 3, 3)), cg_iterations=0)


def wave_exact(z0, t, k, c):
    return 2.0 / k * np.arctan(np.tanh(0.5 * c * k * t + np.arctanh(np.tan(0.5 * k * z0))))


def run_wave(dt, t_end=2.0):
    cfg = SimConfig(L_x=10, H_y=10, L_z=10, walls=False, f_D=0.0, effects=(), dt=dt)
    mob = WaveMobility(10.0)
    st = Stepper(cfg, np.ones(3), mob)
    z0 = np.array([0.5, 1.0, 2.0])
    s = State(positions=np.column_stack([np.full(3, 1.0), np.full(3, 1.0), z0]),
              images=np.zeros((3, 3), np.int64))
    ev = st.evaluate(s.positions)
    for _ in range(int(round(t_end / dt))):
        ev = st.advance(s, ev)
    return np.max(np.abs(s.positions[:, 2] - wave_exact(z0, s.time, mob.k, mob.c)))


def test_ab2_is_second_order():
    errs = [run_wave(dt) for dt in (0.04, 0.02, 0.01)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 1.8), rates


def test_effects_are_composed_from_the_scene():
    radii = np.ones(4)
    from particles.fcm.cells import NeighbourList
    nl = NeighbourList(np.array([10.0, 10, 10]), np.array([True, False, True]), 2.01, 0.2)
    names = lambda eff: [e.name for e in build_force_effects(SimConfig(10, 10, 10, effects=eff), radii, nl)]
    assert names(("walls", "contact", "stresslets")) == ["contact", "wall_contact"]
    assert names(("walls", "stresslets")) == []
    cfg = SimConfig(10, 10, 10, walls=False, effects=("contact",))
    assert [e.name for e in build_force_effects(cfg, radii, nl)] == ["contact"]


def head_on(dt, max_sub):
    """Two spheres approaching at relative speed 2 (plus contact repulsion)."""
    class Approach:
        def solve(self, positions, forces, torques=None, body_force=None, stresslet_guess=None, rotations=True):
            v = forces / (6 * math.pi)
            v[0, 2] += 1.0
            v[1, 2] -= 1.0
            return SimpleNamespace(velocities=v, stresslets=np.zeros((2, 3, 3)), cg_iterations=0)
    cfg = SimConfig(10, 10, 10, walls=False, f_D=0.0, effects=("contact",), dt=dt,
                    max_subdivisions=max_sub, contact_mobility=1.0)
    st = Stepper(cfg, np.ones(2), Approach())
    s = State(positions=np.array([[5.0, 5.0, 2.0], [5.0, 5.0, 4.3]]), images=np.zeros((2, 3), np.int64))
    ev = st.evaluate(s.positions)
    for _ in range(int(0.5 / dt)):
        ev = st.advance(s, ev)
    return s, st


def test_guard_subdivides_and_keeps_contact():
    s, st = head_on(0.02, 14)
    assert s.substeps > s.step
    assert st.min_pair >= 1.0 - 0.005
    assert np.linalg.norm(s.positions[1] - s.positions[0]) < 2.01


def test_guard_refuses_when_subdivision_is_not_allowed():
    with pytest.raises(GuardError, match="guard ratio"):
        head_on(0.02, 0)


def test_no_overlap_free_draining_phi04(tmp_path):
    cfg = SimConfig(L_x=10, H_y=10, L_z=10, f_D=0.1152, dt=4e-3, strain=1.0, output_every=0.25,
                    checkpoint_every=1.0, contact_mobility=1.0)
    lines = simulate(cfg, tmp_path, progress=False, mobility_factory=free_draining)
    pair = float(lines[3].split("abar: ")[1].split(",")[0])
    wall = float(lines[3].split("a_i: ")[1].split(" ")[0])
    assert pair >= 1 - 0.005 and wall >= 1 - 0.005
    assert any(l.startswith("particle-steps/s: ") for l in lines)
    t = read_trajectory(tmp_path / "trajectory.h5")
    assert t["strain"][-1] >= 0.75
    # strain = (1/h) int U_z dt, the same quadrature as the positions
    z = t["position"][:, :, 2] + t["image"][:, :, 2] * 10.0
    np.testing.assert_allclose((z - z[0]).mean(axis=1) / 5.0, t["strain"], rtol=1e-9, atol=1e-12)


def test_no_overlap_fcm_phi04(tmp_path):
    """Real FCM mobility (monopoles), phi_B = 0.4 with walls: the contact force keeps
    every pair above 2 abar (1 - 0.005) and every particle above a_i (1 - 0.005) from a wall."""
    pytest.importorskip("particles.fcm.mobility")
    cfg = SimConfig(L_x=8, H_y=8, L_z=8, f_D=0.144, dt=4e-3, strain=0.6, output_every=0.3,
                    checkpoint_every=1.0, effects=("walls", "contact"))
    lines = simulate(cfg, tmp_path, steps=400, progress=False)
    pair = float(lines[3].split("abar: ")[1].split(",")[0])
    wall = float(lines[3].split("a_i: ")[1].split(" ")[0])
    assert pair >= 1 - 0.005 and wall >= 1 - 0.005
    t = read_trajectory(tmp_path / "trajectory.h5")
    assert t["bulk_velocity"][-1] > 0


def test_bidisperse_no_overlap_free_draining(tmp_path):
    cfg = SimConfig(L_x=8, H_y=8, L_z=8, f_D=0.144, kind="bidisperse", lam=0.6, beta=0.5, dt=4e-3,
                    strain=0.3, output_every=0.1, checkpoint_every=1.0, contact_mobility=1.0)
    lines = simulate(cfg, tmp_path, progress=False, mobility_factory=free_draining)
    pair = float(lines[3].split("abar: ")[1].split(",")[0])
    wall = float(lines[3].split("a_i: ")[1].split(" ")[0])
    assert pair >= 1 - 0.005 and wall >= 1 - 0.005
    assert "large" in lines[0] and "small" in lines[0]


def test_max_dt_scales_with_wall_shear_rate():
    a = SimConfig(30, 40, 60)
    b = SimConfig(30, 40, 60, f_D=2 * 0.0288)
    assert max_dt(a) == pytest.approx(0.01 / (2 * 0.0288 * 20))
    assert max_dt(b) == pytest.approx(max_dt(a) / 2)
    assert max_dt(SimConfig(10, 10, 10, walls=False)) == math.inf
