"""Phasic averages (paper Eqs. 2-3, docs/physics.md section 3) of an FCM trajectory.

For particle i at height Y_i with radius a_i, A_i(y) = pi (a_i^2 - (y - Y_i)^2)
for |y - Y_i| < a_i (else 0) is its cross-section in the plane y, and with
L = L_x L_z:

    phi(y)    = sum_i A_i(y) / L
    j_perp(y) = sum_i V_{y,i} A_i(y) / L                  (flux)
    <u_z>(y)  = sum_i V_{z,i} A_i(y) / L / phi(y)         (phase average, 0 where phi = 0)
    sigma(y)  = sum_i (S_i / V_i) A_i(y) / L,   S_i = FCM stresslet + contact stress
    Pi(y)     = -(1/3) tr sum_i (S^C_i / V_i) A_i(y) / L  (contact pressure, Eq. 4)

evaluated at the points of a uniform y grid, per frame (the gamma grid is the
frames' strain) and per species. Stresses are in mu / time; the wall shear stress
sigma_w = f^D h is stored as an attribute for scaling.
"""

from __future__ import annotations

import numpy as np

from .h5md import read_trajectory

STRESS_COMPONENTS = {"sigma11": (0, 0), "sigma22": (1, 1), "sigma33": (2, 2),
                     "sigma12": (0, 1), "sigma13": (0, 2), "sigma23": (1, 2)}


def cross_sections(y, centres, radii):
    """A_i(y) for grid points y (ny,) and particles (N,): array (ny, N)."""
    d2 = (y[:, None] - centres[None, :]) ** 2
    return np.pi * np.clip(radii[None, :] ** 2 - d2, 0.0, None)


def frame_profiles(y, pos_y, radii, area, velocities, stress):
    """Phasic averages of one frame (dict of (ny,) arrays); ``stress`` is (N, 3, 3)
    particle stress, ``area`` = L_x L_z."""
    A = cross_sections(y, pos_y, radii) / area
    vol = 4.0 / 3.0 * np.pi * radii**3
    phi = A.sum(axis=1)
    out = {"phi": phi, "flux": A @ velocities[:, 1]}
    uz = A @ velocities[:, 2]
    out["u_z"] = np.divide(uz, phi, out=np.zeros_like(uz), where=phi > 1e-12)
    for name, (m, k) in STRESS_COMPONENTS.items():
        out[name] = A @ (stress[:, m, k] / vol)
    return out


def trajectory_profiles(path, dy=0.25, species_radius=None, frames=None):
    """``continuum.profiles.Profiles`` of phi, flux, u_z, sigma_ij and contact pressure
    on y = (k + 1/2) dy' (dy' <= dy dividing H_y) and the frames' strain."""
    from continuum.profiles import Profiles

    t = read_trajectory(path)
    ly = float(t["edges"][1])
    area = float(t["edges"][0] * t["edges"][2])
    ny = max(int(np.ceil(ly / dy)), 2)
    y = (np.arange(ny) + 0.5) * ly / ny
    idx = np.arange(len(t["strain"])) if frames is None else np.asarray(frames)
    gamma = t["strain"][idx]
    keep = np.concatenate([[True], np.diff(gamma) > 0])
    idx, gamma = idx[keep], gamma[keep]
    radii, species = t["radius"], t["species"]
    groups = {"all": np.ones(len(radii), bool)}
    if np.any(species == 1):
        groups = {"large": species == 0, "small": species == 1, "all": np.ones(len(radii), bool)}
    names = ["phi", "flux", "u_z"] + list(STRESS_COMPONENTS) + ["pressure"]
    fields = {sp: {n: np.zeros((ny, len(idx))) for n in names} for sp in groups}
    for col, f in enumerate(idx):
        pos = t["position"][f]
        vel = t["velocity"][f]
        contact = t["contact_stress"][f]
        total = t["stresslet"][f] + contact
        for sp, sel in groups.items():
            prof = frame_profiles(y, pos[sel, 1], radii[sel], area, vel[sel], total[sel])
            for n, v in prof.items():
                fields[sp][n][:, col] = v
            pc = frame_profiles(y, pos[sel, 1], radii[sel], area, vel[sel], contact[sel])
            fields[sp]["pressure"][:, col] = -(pc["sigma11"] + pc["sigma22"] + pc["sigma33"]) / 3.0
    cfg = t["parameters"].get("config", {})
    f_d = float(cfg.get("f_D", cfg.get("f_d", 0.0)))  # f_d: trajectories written before the paper's spelling
    attrs = {"sigma_w": f_d * ly / 2.0, "H_y": ly, "L_x": float(t["edges"][0]),
             "L_z": float(t["edges"][2]), "radius_large": 1.0,
             "provenance": {"source": "particles FCM trajectory", "trajectory": str(path),
                            "config": cfg,
                            # what determined the trajectory's round-off, per run segment
                            "roundoff": t["parameters"].get("provenance")}}
    # U_z(gamma): the particles' mean streamwise velocity, the rate at which the run's strain (the
    # particles' mean displacement / h) accumulates: the bulk velocity of Eq. 22 for these data
    attrs["bulk_velocity"] = [float(v) for v in np.asarray(t["bulk_velocity"])[idx]]
    if "small" in groups:
        attrs["radius_small"] = float(radii[species == 1][0])
    return Profiles(y, gamma, fields, attrs)
