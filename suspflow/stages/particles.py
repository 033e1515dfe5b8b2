"""[particles] stage: FCM dynamics of the scene's suspension in its channel.

Used by ``suspflow run`` (a scene's [particles] section) and ``suspflow simulate``.
Writes, in the output directory: trajectory.h5 (H5MD 1.1), checkpoint.h5 (the
run resumes from it), fftw_wisdom.pkl (the run's FFTW plans, so a resumed run plans
the same transforms; not with planner = "estimate") and profiles.h5 (phasic
averages, continuum.profiles layout).
"""

from __future__ import annotations

from pathlib import Path

from particles.dynamics import (CONTACT_SCHEMES, EFFECTS, IMPLEMENTED_EFFECTS, SimConfig, max_dt,
                                simulate)
from particles.planning import PLANNERS

from ..resources import check_memory
from ..schema import Key, SceneError

PROFILES = "profiles.h5"
PACKING_LIMIT = 0.55

SCHEMA = {
    "effects": Key(list, default=["walls", "contact", "stresslets"], item=str, choices=EFFECTS,
                   doc="effects composed into the step; 'walls' must match [channel] walls"),
    "dt": Key(float, default=2e-3, lo=0, lo_open=True, doc="time step (units a / (f^D a) with mu = 1)"),
    "strain": Key(float, default=10.0, lo=0, lo_open=True, doc="accumulated strain to reach"),
    "grid_spacing": Key(float, default=1.0 / 3.0, lo=0, lo_open=True, hi=1.0, doc="FCM grid spacing / a_L"),
    "tol": Key(float, default=1e-2, lo=0, lo_open=True, hi=1.0, doc="stresslet CG relative tolerance"),
    "seed": Key(int, default=0, lo=0, doc="random initial placement"),
    "output_every": Key(float, default=0.5, lo=0, lo_open=True, doc="trajectory cadence in strain"),
    "checkpoint_every": Key(float, default=5.0, lo=0, lo_open=True, doc="checkpoint cadence in strain"),
    "inflation_steps": Key(int, default=1000, lo=1, doc="steps over which radii grow from 0.85 a_i to a_i"),
    "f_ref": Key(float, default=100.0, lo=0, lo_open=True, doc="contact force scale F_ref of Eq. 1"),
    "guard_fraction": Key(float, default=1.0, lo=0, hi=1, lo_open=True,
                          doc="largest approach per step, as a fraction of the contact range 0.01 abar"),
    "contact_mobility": Key(float, default=0.35, lo=0, hi=1, lo_open=True,
                            doc="relative mobility of touching spheres / free draining (stability bound)"),
    "contact_scheme": Key(str, default="imex", choices=CONTACT_SCHEMES,
                          doc="stiff contacts: 'imex' (second-order IMEX, contacts implicit, no stiffness "
                              "cap on the step) or 'explicit' (AB2 with the stiffness rule h k m < 1)"),
    "max_subdivisions": Key(int, default=8, lo=0, hi=20, doc="a step may be halved this many times"),
    "skin": Key(float, default=0.2, lo=0, lo_open=True, doc="neighbour-list skin / a_L"),
    "profile_dy": Key(float, default=0.25, lo=0, lo_open=True, doc="y spacing of the averaged profiles"),
    "planner": Key(str, default="wisdom", choices=PLANNERS,
                   doc="FFTW plans: 'wisdom' (FFTW_MEASURE plans shared through this machine's wisdom files: "
                       "separate runs bitwise identical), 'estimate' (FFTW_ESTIMATE: identical without any "
                       "file, slower transforms) or 'measure' (FFTW_MEASURE planned by each run: separate "
                       "runs differ in round-off)"),
}


def config_from_scene(scene):
    """The SimConfig of a validated scene."""
    ch, sus, p = scene.channel, scene.suspension, scene["particles"]
    bi = sus["kind"] == "bidisperse"
    return SimConfig(
        lx=float(ch["L_x"]), ly=float(ch["H_y"]), lz=float(ch["L_z"]), walls=bool(ch["walls"]),
        f_d=float(ch["f_D"]), kind=sus["kind"], phi_b=float(sus["phi_B"]),
        lam=float(sus["lambda"]) if bi else 1.0, beta=float(sus["beta"]) if bi else 0.0,
        effects=tuple(p["effects"]), dt=p["dt"], strain=p["strain"], grid_spacing=p["grid_spacing"],
        tol=p["tol"], seed=p["seed"], output_every=p["output_every"],
        checkpoint_every=p["checkpoint_every"], inflation_steps=p["inflation_steps"],
        f_ref=p["f_ref"], guard_fraction=p["guard_fraction"],
        contact_mobility=p["contact_mobility"], max_subdivisions=p["max_subdivisions"],
        skin=p["skin"], contact_scheme=p["contact_scheme"], planner=p["planner"])


#: Rough upper bounds of the memory per Stokes grid point (velocity, force and spectra, FFTW work
#: arrays, the wall solver) and per particle (kernel weights of the spreading and neighbour lists).
BYTES_PER_GRID_POINT = 512
BYTES_PER_PARTICLE = 64 * 1024


def memory_estimate(cfg):
    """(bytes, particles, grid points) a run of ``cfg`` needs, from the box alone (before allocating)."""
    import math

    vol = cfg.lx * cfg.ly * cfg.lz
    unit = 4.0 / 3.0 * math.pi
    if cfg.kind == "bidisperse":
        lam, beta = cfg.lam, cfg.beta
        n = cfg.phi_b * vol / unit * ((1 - beta) + beta / lam**3)
    else:
        n = cfg.phi_b * vol / unit
    h = cfg.grid_spacing
    n_grid = (cfg.lx / h) * (cfg.ly / h + 8) * (cfg.lz / h)
    return n_grid * BYTES_PER_GRID_POINT + n * BYTES_PER_PARTICLE, n, n_grid


def validate(scene):
    ch, sus, p = scene.channel, scene.suspension, scene["particles"]
    for key in ("L_x", "L_z"):
        if ch[key] is None:
            raise SceneError(f"{scene.path}: [channel] missing key {key!r} (a positive length: the [particles] "
                             "stage needs the periodic box)")
    effects = p["effects"]
    for eff in effects:
        if eff not in IMPLEMENTED_EFFECTS:
            raise scene.error("particles", "effects", effects,
                              f"effects from {', '.join(IMPLEMENTED_EFFECTS)} ({eff!r} is not implemented yet)")
    if len(set(effects)) != len(effects):
        raise scene.error("particles", "effects", effects, "each effect at most once")
    if ("walls" in effects) != bool(ch["walls"]):
        raise scene.error("particles", "effects", effects,
                          f"'walls' in effects exactly when [channel] walls = true (it is {str(ch['walls']).lower()})")
    a_max = 1.0
    reach = 2.01 * a_max + p["skin"]
    for key in ("L_x", "L_z") + (() if ch["walls"] else ("H_y",)):
        if ch[key] < 2.0 * reach:
            raise scene.error("channel", key, ch[key], f">= {2 * reach:g} (twice the contact range plus skin)")
    if ch["walls"] and ch["H_y"] < 2.0 * 1.005 * a_max:
        raise scene.error("channel", "H_y", ch["H_y"], f">= {2 * 1.005:g} (one particle between the walls)")
    cfg = config_from_scene(scene)
    bound = max_dt(cfg)
    if cfg.dt > bound:
        raise scene.error("particles", "dt", cfg.dt,
                          f"<= {bound:.4g} (contact law: neighbours in the wall shear rate f_D h may "
                          f"approach by at most guard_fraction x 0.01 a per step)")
    need, n_est, n_grid = memory_estimate(cfg)
    check_memory(scene, "particles", need,
                 f"{n_est:.3g} particles, {n_grid:.3g} grid points at grid_spacing {cfg.grid_spacing:g}",
                 "a smaller box ([channel] L_x, L_z, H_y), a larger grid_spacing or lambda")
    from particles.initial import composition

    comp = composition(cfg.lx, cfg.ly, cfg.lz, cfg.phi_b, cfg.kind, cfg.lam, cfg.beta)
    if comp.n == 0:
        raise scene.error("suspension", "phi_B", sus["phi_B"], "a volume fraction that gives at least one particle")
    packed = comp.phi * 1.005**3
    if packed > PACKING_LIMIT:
        raise scene.error("suspension", "phi_B", sus["phi_B"],
                          f"<= {PACKING_LIMIT / 1.005**3:.4f} (random start with inflation cannot pack more)")
    if cfg.output_every > cfg.strain:
        raise scene.error("particles", "output_every", cfg.output_every, f"<= strain ({cfg.strain:g})")


def run(scene, out, progress=True, steps=None, strain=None):
    """Run (or resume) the dynamics into directory ``out``; returns summary lines."""
    from particles.averages import trajectory_profiles

    cfg = config_from_scene(scene)
    out = Path(out)
    lines = simulate(cfg, out, steps=steps, strain=strain, progress=progress)
    traj = out / "trajectory.h5"
    try:
        prof = trajectory_profiles(traj, dy=scene["particles"]["profile_dy"])
    except ValueError as exc:
        lines.append(f"profiles: not written ({exc})")
        return lines
    prof.attrs["scene"] = scene.text
    prof.save(out / PROFILES)
    lines.append(f"wrote: {out / PROFILES} ({prof.y.size} y x {prof.gamma.size} strains)")
    return lines
