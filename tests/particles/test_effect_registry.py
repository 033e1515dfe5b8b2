"""The force-effect registry (particles.motion.effects): a new FCM body force is one class, here defined in
this file only, and it runs on the numba and the torch backends from the same law.

The effect: a constant force F_z on each particle. A single sphere (a = 1) in the middle of a
walled channel, without other effects, then moves at U_z = m F_z / (6 pi mu a) with m the FCM
monopole mobility of a sphere mid-channel (particles.Mobility without stresslets; the two-wall
reference of particles.fcm.fcm_references within 2 %), and the IMEX step reproduces it exactly: with a
constant force the SBDF2 displacement is h U_z.
"""

import math

import numpy as np
import pytest

from continuum.settings import check_settings
from particles import Box, Mobility
from particles.motion.dynamics import EFFECTS, IMPLEMENTED_EFFECTS, SimConfig, State, Stepper, default_mobility
from particles.motion.effects import FORCE_EFFECTS, OneBodyEffect, build_force_effects, register, unregister
from particles.errors import RunError
from particles.fcm.fcm_references import channel_reference

F_Z = 0.3
L, H = 12.0, 12.0


class ConstantForce(OneBodyEffect):
    """A constant force (0, 0, F_z) on each particle, no stiffness."""

    name = "constant_force"
    parameters = {"F_z": F_Z}

    @staticmethod
    def law(x, y, z, a, p):
        return 0.0 * x, 0.0 * x, p[0] + 0.0 * x, 0.0 * x


@pytest.fixture
def registered():
    register(ConstantForce)
    yield ConstantForce
    unregister(ConstantForce.name)


def _config(backend):
    return SimConfig(L_x=L, H_y=H, L_z=L, walls=True, f_D=0.0, effects=("walls", "constant_force"), dt=0.05,
                     planner="estimate", backend=backend)


def _run(cfg, steps=4):
    """z of the sphere after each of ``steps`` steps from the channel's middle."""
    radii = np.ones(1)
    stepper = Stepper(cfg, radii, default_mobility(cfg, radii))
    state = State(positions=np.array([[0.5 * L, 0.5 * H, 0.5 * L]]), images=np.zeros((1, 3), np.int64))
    ev = stepper.evaluate(state.positions)
    z = []
    for _ in range(steps):
        ev = stepper.advance(state, ev)
        z.append(state.positions[0, 2] + state.images[0, 2] * L)
    return stepper, np.array(z)


def test_registration_names_the_scene_effect(registered):
    """Registered, the class is a scene effect (the allowed list, the SimConfig check, the step's
    force effects); unregistered, it is refused again."""
    assert "constant_force" in EFFECTS and "constant_force" in IMPLEMENTED_EFFECTS
    assert list(FORCE_EFFECTS) == ["contact", "constant_force"]
    cfg = _config("numba")
    check_settings(cfg, RunError, "SimConfig: ")
    effects = build_force_effects(cfg, np.ones(1), None)
    assert [type(e) for e in effects] == [ConstantForce] and effects[0].params == (F_Z,)
    unregister("constant_force")
    assert list(EFFECTS) == ["walls", "contact", "stresslets", "lubrication"]
    with pytest.raises(RunError, match="effects"):
        check_settings(cfg, RunError, "SimConfig: ")
    register(ConstantForce)


def test_register_refuses_a_taken_name():
    class Other(OneBodyEffect):
        name = "contact"

    with pytest.raises(ValueError, match=r"^effect 'contact' is registered already \(PairContact\)$"):
        register(Other)
    Other.name = "walls"
    with pytest.raises(ValueError, match=r"^effect 'walls' is a scene effect of the solve, not a force effect"):
        register(Other)
    assert list(FORCE_EFFECTS) == ["contact"]


def test_body_force_moves_a_sphere_at_its_mobility_numba(registered):
    """numba backend: each step moves the sphere by dt m F_z / (6 pi a) along z, m the monopole
    mobility of particles.Mobility at its position (the first step to 1e-12; the later ones to 1e-6, as
    the velocity of FCM depends weakly on the position against the grid), within 2 % of the channel
    reference."""
    cfg = _config("numba")
    stepper, z = _run(cfg)
    assert stepper.imex and [e.name for e in stepper.force_effects] == ["constant_force"]
    mob = Mobility(Box(L, H, L, walls=True), [1.0], grid_spacing=cfg.grid_spacing, stresslets=False,
                   planner="FFTW_ESTIMATE")
    u = mob.solve([[0.5 * L, 0.5 * H, 0.5 * L]], [[0.0, 0.0, F_Z]]).velocities[0]
    steps = np.diff(np.concatenate([[0.5 * L], z])) / (cfg.dt * u[2])
    assert abs(steps[0] - 1.0) < 1e-12                     # at the start: the mobility's own velocity
    assert np.all(np.abs(steps - 1.0) < 1e-6)              # later: the FCM grid's weak position dependence
    m = 6.0 * math.pi * u[2] / F_Z
    ref = channel_reference(0.5 * H, H, "parallel", L, L)["periodic"]
    assert abs(m / ref - 1.0) < 0.02, (m, ref)


def test_body_force_same_on_torch(registered):
    """torch backend (CPU): the same effect class, its law evaluated on tensors, gives the numba
    trajectory to 1e-12 relative (both float64; the FFTs differ in round-off)."""
    pytest.importorskip("torch")
    _, z_numba = _run(_config("numba"))
    stepper, z_torch = _run(_config("torch"))
    assert [type(e).__name__ for e in stepper.device_effects] == ["TorchOneBody"]
    moved = z_numba - 0.5 * L
    np.testing.assert_allclose(z_torch - 0.5 * L, moved, rtol=1e-12, atol=0)
