"""Momentum bookkeeping of an FCM channel run: total shear stress, viscosity, normal stresses.

In Stokes flow the plane-averaged momentum balance of the suspension holds at every
instant: with U(y) the x-z average of the FCM fluid velocity (the mixture velocity;
FCM's fluid fills the particles too) and Sigma^p(y) the particle stress,

    mu dU_z/dy + Sigma^p_yz(y) = sigma_w (1 - y/h),     sigma_w = f^D h,

up to how a particle's stress is spread over y (FCM spreads the stresslet with its
Gaussian envelope, the phasic average of ``particles.trajectory.averages`` with the sphere's cross
section). Time averages over a developed run make both sides smooth, so this checks the
stress the simulator writes (stresslet + contact, with the lubrication stresslet when
that effect is on) against an independent measurement, the velocity of the solver's
fluid field, away from the walls. The flow rate Q = int U dy of a dilute run gives the
relative viscosity mu_r = Q_0 / Q (Q_0 = f^D H^3 / (12 mu), the particle-free flow).

The fluid field is not stored with the frames; :func:`fluid_profiles` solves it again at
each frame's positions (the forces of the frame's effects at those positions, as the run
evaluated them), with the run's own mobility settings.
"""

from __future__ import annotations

import numpy as np

from .averages import trajectory_profiles
from .h5md import read_trajectory

__all__ = ["run_config", "fluid_profiles", "shear_balance", "balance_error", "relative_viscosity",
           "viscosity_from_profile", "normal_stresses", "einstein_batchelor"]


def run_config(traj):
    """SimConfig of a trajectory's run (from its parameters; earlier spellings accepted)."""
    from ..motion.dynamics import LEGACY_NAMES, SimConfig

    saved = traj["parameters"].get("config")
    if not saved:
        from ..errors import RunError

        raise RunError("the trajectory records no run configuration; allowed: a trajectory that suspflow "
                       "simulate wrote")
    d = {LEGACY_NAMES.get(k, k): v for k, v in saved.items()}
    known = set(SimConfig.__dataclass_fields__)
    d = {k: v for k, v in d.items() if k in known}
    d["effects"] = tuple(d.get("effects", ()))
    return SimConfig(**d)


def fluid_profiles(path, frames=None, planner="FFTW_ESTIMATE"):
    """Plane-averaged fluid velocity of frames of a trajectory, solved again at their positions.

    Returns a dict: ``y`` (grid nodes 0..H_y), ``U`` (ny, frames) the x-z average of u_z,
    ``wall_stress`` (frames, 2) the streamwise shear stress on the walls y = 0 and y = H_y,
    ``strain`` (frames,), ``frames`` (indices), ``config`` (the run's SimConfig).
    """
    from ..motion.dynamics import Stepper, default_mobility

    t = read_trajectory(path)
    cfg = run_config(t)
    if not cfg.walls:
        from ..errors import RunError

        raise RunError(f"{path}: a triply periodic run has no channel flow profile; allowed: a run with walls")
    idx = np.arange(len(t["strain"])) if frames is None else np.asarray(frames, dtype=np.int64)
    radii = np.asarray(t["radius"], dtype=np.float64)
    mobility = default_mobility(cfg, radii, fftw_flag=planner)
    stepper = Stepper(cfg, radii, mobility)
    y = U = None
    wall = np.zeros((idx.size, 2))
    for col, f in enumerate(idx):
        pos = np.ascontiguousarray(t["position"][f], dtype=np.float64)
        forces = stepper.effect_forces(pos)[0]
        res = mobility.solve(pos, forces, body_force=stepper.body_force, fluid=True)
        if U is None:
            y = res.fluid.y
            U = np.zeros((y.size, idx.size))
        U[:, col] = res.fluid.u[2].mean(axis=(0, 2))
        wall[col] = res.wall_stress[:, 2]
    return {"y": y, "U": U, "wall_stress": wall, "strain": t["strain"][idx], "frames": idx, "config": cfg}


def shear_balance(path, frames=None, dy=0.25, fluid=None):
    """Time-averaged shear stresses over ``frames``: dict of (ny,) arrays on the profile grid
    ``y``: ``fluid`` (mu dU/dy), ``particle`` (Sigma^p_yz, all species), ``total``,
    ``expected`` (sigma_w (1 - y/h)); and ``sigma_w``, ``h``, ``wall_stress`` (mean of the walls'
    |stress|). ``fluid``: a :func:`fluid_profiles` result to reuse."""
    fl = fluid if fluid is not None else fluid_profiles(path, frames)
    prof = trajectory_profiles(path, dy=dy, frames=fl["frames"])
    y = prof.y
    h = 0.5 * fl["config"].H_y
    dudy = np.gradient(fl["U"], fl["y"], axis=0, edge_order=2).mean(axis=1)
    tau_f = np.interp(y, fl["y"], dudy)  # mu = 1 (code units)
    tau_p = prof.field("sigma23", "all").mean(axis=1)
    sw = fl["config"].f_D * h
    total = tau_f + tau_p
    from continuum.conservation import mirror_operator

    mirror = mirror_operator(y, 2.0 * h)  # averages with the mirror image about y = h
    return {"y": y, "fluid": tau_f, "particle": tau_p, "total": total,
            "antisymmetric": total - mirror @ total,
            "offset": float(np.mean(total)), "expected": sw * (1.0 - y / h), "sigma_w": sw, "h": h,
            "wall_stress": float(np.mean(np.abs(fl["wall_stress"]))), "frames": fl["frames"],
            "phi": prof.field("phi", "all").mean(axis=1)}


def balance_error(bal, margin=1.0, part="antisymmetric"):
    """max |total - expected| / sigma_w over points more than ``margin`` (in a) from both walls.

    ``part`` "antisymmetric" (default) compares the part of the total stress that is odd about
    the centreline (the profile grid is symmetric): a finite time average keeps a channel-mean
    particle shear stress <Sigma^p_yz>, which shifts the whole total profile by that constant
    (no slip at both walls: mu U'(0) = sigma_w + <Sigma^p_yz>, recorded as ``offset``) and
    vanishes as the average grows; "total" compares the raw sum."""
    y, h = bal["y"], bal["h"]
    sel = (y > margin) & (y < 2 * h - margin)
    return float(np.max(np.abs(bal[part][sel] - bal["expected"][sel])) / bal["sigma_w"])


def einstein_batchelor(phi):
    """1 + 2.5 phi + 5.2 phi^2 (Einstein; Batchelor & Green's hydrodynamic phi^2 term)."""
    return 1.0 + 2.5 * phi + 5.2 * phi * phi


def viscosity_from_profile(y, phi, f_D, height, law=None):
    """Q_0 / Q of a channel whose local viscosity is ``law(phi(y))`` (default
    :func:`einstein_batchelor`) under the shear stress f^D (h - y): the relative viscosity a
    measured volume fraction profile (with its particle-free wall layers) predicts."""
    law = law or einstein_batchelor
    h = 0.5 * height
    yy = np.linspace(0.0, h, 4001)
    mu = law(0.5 * (np.interp(yy, y, phi) + np.interp(height - yy, y, phi)))  # both half channels
    # Q / 2 = int_0^h U dy = int_0^h (h - s) U'(s) ds, U'(s) = f^D (h - s) / mu(s)
    q_half = np.trapezoid((h - yy) ** 2 * f_D / mu, yy)
    return (f_D * height ** 3 / 12.0) / (2.0 * q_half)


def relative_viscosity(fluid):
    """Relative viscosity Q_0 / Q of each frame of a :func:`fluid_profiles` result (mean, standard
    error, per-frame values): Q the flow rate of the frame's mean velocity, Q_0 = f^D H^3 / 12."""
    cfg = fluid["config"]
    q = np.trapezoid(fluid["U"], fluid["y"], axis=0)
    q0 = cfg.f_D * cfg.H_y ** 3 / 12.0
    mu_r = q0 / q
    err = float(np.std(mu_r, ddof=1) / np.sqrt(mu_r.size)) if mu_r.size > 1 else float("nan")
    return float(np.mean(mu_r)), err, mu_r


def normal_stresses(path, frames=None, dy=0.25, wall_margin=2.0):
    """Bulk averages (more than ``wall_margin`` a from the walls, time-averaged over ``frames``)
    of the particle stress, all species: sigma11 (vorticity), sigma22 (gradient), sigma33 (flow),
    N1 = sigma33 - sigma22, N2 = sigma22 - sigma11, the particle pressure -tr/3 and the contact
    pressure Pi (Eq. 4); dict of floats plus the time-averaged profiles under "profiles"."""
    prof = trajectory_profiles(path, dy=dy, frames=frames)
    y, ly = prof.y, float(prof.attrs["H_y"])
    sel = (y > wall_margin) & (y < ly - wall_margin)
    mean = {n: prof.field(n, "all").mean(axis=1) for n in ("sigma11", "sigma22", "sigma33", "pressure", "phi")}
    mean["N1"] = mean["sigma33"] - mean["sigma22"]
    mean["N2"] = mean["sigma22"] - mean["sigma11"]
    mean["particle_pressure"] = -(mean["sigma11"] + mean["sigma22"] + mean["sigma33"]) / 3.0
    out = {n: float(np.mean(v[sel])) for n, v in mean.items()}
    # frame-to-frame scatter of the bulk values (frames are correlated: a lower bound of the error)
    per = {n: prof.field(n, "all")[sel].mean(axis=0) for n in ("sigma11", "sigma22", "sigma33", "pressure")}
    per["N1"] = per["sigma33"] - per["sigma22"]
    per["N2"] = per["sigma22"] - per["sigma11"]
    nf = prof.gamma.size
    for n, v in per.items():
        out[n + "_stderr"] = float(np.std(v, ddof=1) / np.sqrt(nf)) if nf > 1 else float("nan")
    out["sigma_w"] = float(prof.attrs.get("sigma_w", float("nan")))
    out["profiles"] = dict(mean, y=y)
    return out
