"""Phasic averages (Eqs. 2-3) of trajectories."""

import math

import numpy as np

from dyn_doubles import free_draining
from particles.trajectory.averages import cross_sections, frame_profiles, trajectory_profiles
from particles.motion.dynamics import SimConfig, simulate


def test_cross_sections_integrate_to_volumes():
    y = np.linspace(0, 10, 20001)
    radii = np.array([1.0, 0.6])
    A = cross_sections(y, np.array([3.0, 7.2]), radii)
    vol = np.trapezoid(A, y, axis=0)
    np.testing.assert_allclose(vol, 4 / 3 * math.pi * radii**3, rtol=1e-5)


def test_frame_profiles_weights():
    y = np.linspace(0, 10, 40001)
    radii = np.array([1.0, 1.0])
    vel = np.array([[0, 0.5, 2.0], [0, -0.5, 4.0]])
    stress = np.zeros((2, 3, 3))
    stress[:, 1, 1] = [-3.0, -1.0]
    p = frame_profiles(y, np.array([4.0, 4.0]), radii, 50.0, vel, stress)
    np.testing.assert_allclose(np.trapezoid(p["phi"], y) * 50.0, 2 * 4 / 3 * math.pi, rtol=1e-7)
    assert np.allclose(p["flux"], 0.0)
    inside = p["phi"] > 1e-6
    np.testing.assert_allclose(p["u_z"][inside], 3.0)
    np.testing.assert_allclose(np.trapezoid(p["sigma22"], y) * 50.0, -4.0, rtol=1e-7)


def test_trajectory_profiles_conserve_particle_volume(tmp_path):
    cfg = SimConfig(L_x=10, H_y=10, L_z=10, f_D=0.1152, dt=4e-3, strain=0.1, output_every=0.02,
                    checkpoint_every=1.0, contact_mobility=1.0, kind="bidisperse", lam=0.6, beta=0.5)
    simulate(cfg, tmp_path, progress=False, mobility_factory=free_draining)
    prof = trajectory_profiles(tmp_path / "trajectory.h5", dy=0.01)
    assert set(prof.species) == {"large", "small", "all"}
    dy = prof.y[1] - prof.y[0]
    total = prof.field("phi").sum(axis=0) * dy / 10.0
    parts = (prof.field("phi", "large") + prof.field("phi", "small")).sum(axis=0) * dy / 10.0
    from particles.motion.initial import composition
    phi = composition(10, 10, 10, 0.4, "bidisperse", 0.6, 0.5).phi
    np.testing.assert_allclose(total, phi, rtol=2e-4)
    np.testing.assert_allclose(parts, total, rtol=1e-12)
    assert np.all(prof.field("pressure") >= 0)
    assert prof.attrs["sigma_w"] == 0.1152 * 5.0
