"""Stress bookkeeping of the FCM truth: momentum balance, dilute viscosity (issue 12 item 2).

The developed-channel numbers (time averages over many strain units) are in
benchmarks/results/stress_balance.md; these runs are short and check the same
quantities against references at tolerances that a sign or scale error of the
written stress, or of the solver's mean flow, would break by far.
"""

import numpy as np
import pytest

from particles.trajectory import stress_balance as sb
from particles.motion.dynamics import SimConfig, simulate


def _run(tmp, name, **kw):
    base = dict(L_x=10.0, H_y=10.0, L_z=10.0, f_D=0.1152, kind="monodisperse", phi_B=0.3,
                effects=("walls", "contact", "stresslets"), dt=4e-3, strain=0.2, output_every=0.02,
                checkpoint_every=1.0, inflation_steps=50, planner="estimate")
    base.update(kw)
    out = tmp / name
    simulate(SimConfig(**base), out, progress=False)
    return out / "trajectory.h5"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("balance")
    return {
        "dense": _run(tmp, "dense"),
        "dilute": _run(tmp, "dilute", H_y=20.0, f_D=0.0576, phi_B=0.05, strain=0.3, output_every=0.05),
        "dilute_mono": _run(tmp, "dilute_mono", H_y=20.0, f_D=0.0576, phi_B=0.05, strain=0.1, output_every=0.05,
                            effects=("walls", "contact")),
    }


def test_profile_law_of_a_uniform_suspension_is_the_law_itself():
    y = np.linspace(0.0, 10.0, 41)
    for phi in (0.0, 0.05, 0.2):
        mu = sb.viscosity_from_profile(y, np.full_like(y, phi), 0.1, 10.0)
        assert mu == pytest.approx(sb.einstein_batchelor(phi), rel=1e-6)
    # a particle-free wall layer lowers the channel's viscosity below the bulk law
    phi = np.where((y > 1.0) & (y < 9.0), 0.05, 0.0)
    assert 1.0 < sb.viscosity_from_profile(y, phi, 0.1, 10.0) < sb.einstein_batchelor(0.05)


def test_total_shear_stress_is_the_wall_stress_line(runs):
    """mu dU/dy (solver's fluid) + written particle stress = sigma_w (1 - y/h): the odd part within
    8 % of sigma_w after 0.2 strain units (measured 4.9 %); the fluid part alone misses by > 20 %."""
    bal = sb.shear_balance(runs["dense"])
    assert sb.balance_error(bal) < 0.08
    fluid_only = dict(bal, antisymmetric=0.5 * (bal["fluid"] - bal["fluid"][::-1]))
    assert sb.balance_error(fluid_only) > 0.2
    # the particles carry a large part of the stress in the bulk at phi = 0.3
    k = int(np.argmin(np.abs(bal["y"] - 2.5)))
    assert 0.2 < bal["particle"][k] / bal["total"][k] < 0.9


def test_dilute_relative_viscosity_is_einstein_batchelor(runs):
    """phi = 0.05, h = 10 a: Q_0 / Q within 3 % of 1 + 2.5 phi + 5.2 phi^2 (measured +1.0 % for this start)."""
    fl = sb.fluid_profiles(runs["dilute"])
    mu, err, per = sb.relative_viscosity(fl)
    from particles.trajectory.h5md import read_trajectory

    n = read_trajectory(runs["dilute"])["radius"].size
    phi = n * 4.0 / 3.0 * np.pi / (10.0 * 20.0 * 10.0)
    assert abs(mu / sb.einstein_batchelor(phi) - 1.0) < 0.03
    assert mu > 1.0 + 2.0 * phi                    # well above the fluid: the stresslets' viscosity
    assert np.all(np.abs(per - mu) < 0.01)         # a short run: the configuration changes little


def test_monopoles_without_contacts_leave_the_flow_rate_alone(runs):
    """Force- and torque-free spheres without stresslets do not disturb the mean flow: mu_r = 1."""
    fl = sb.fluid_profiles(runs["dilute_mono"])
    mu, _, per = sb.relative_viscosity(fl)
    assert np.all(np.abs(per - 1.0) < 2e-3)


def test_normal_stresses_of_a_dense_suspension_are_compressive(runs):
    r = sb.normal_stresses(runs["dense"], wall_margin=2.0)
    assert r["pressure"] > 0 and r["sigma22"] < 0 and r["particle_pressure"] > 0
    assert np.isfinite(r["N1"]) and np.isfinite(r["N2"])


def test_a_periodic_run_has_no_channel_profile(tmp_path):
    from particles.errors import RunError

    cfg = SimConfig(L_x=10.0, H_y=10.0, L_z=10.0, walls=False, f_D=0.0, kind="monodisperse", phi_B=0.1,
                    effects=("contact",), dt=4e-3, strain=0.01, output_every=0.005, inflation_steps=5,
                    planner="estimate")
    simulate(cfg, tmp_path / "p", steps=3, progress=False)
    with pytest.raises(RunError, match="triply periodic"):
        sb.fluid_profiles(tmp_path / "p" / "trajectory.h5")


@pytest.mark.slow
def test_the_lubrication_stress_balances_beyond_the_wall_layers(tmp_path):
    """With the lubrication effect (about 2 min: every step is a GMRES of FCM solves) the written stress,
    which then includes the lubrication forces' virials, closes the balance beyond 2.5 a (measured
    2 %), and the fluid's resolved wall stress falls well below sigma_w (the gap stress is the
    lubrication's)."""
    traj = _run(tmp_path, "lub", strain=0.06, output_every=0.01,
                effects=("walls", "contact", "stresslets", "lubrication"))
    bal = sb.shear_balance(traj)
    assert sb.balance_error(bal, margin=2.5) < 0.05
    assert bal["wall_stress"] < 0.8 * bal["sigma_w"]
