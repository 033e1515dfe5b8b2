"""[particles] stage: FCM dynamics of the scene's suspension in its channel.

Used by ``suspflow run`` (a scene's [particles] section) and ``suspflow simulate``.
Writes, in the output directory: trajectory.h5 (H5MD 1.1), checkpoint.h5 (the
run resumes from it), fftw_wisdom.pkl (the run's FFTW plans, so a resumed run plans
the same transforms; not with planner = "estimate") and profiles.h5 (phasic
averages, continuum.profiles layout).
"""

from __future__ import annotations

import os
from pathlib import Path

from particles.motion.dynamics import IMPLEMENTED_EFFECTS, SimConfig, max_dt, simulate

from ..ensemble import run_ensemble
from ..params import keys
from ..particle_config import RUN_FIELDS, config_from_scene
from ..resources import check_memory
from ..schema import Key, SceneError

PROFILES = "profiles.h5"
PACKING_LIMIT = 0.55
#: Most members of an ensemble (the scene key and `suspflow ensemble --members`).
MAX_MEMBERS = 10000

SCHEMA = {
    **keys(SimConfig, RUN_FIELDS),
    "profile_dy": Key(float, default=0.25, lo=0, lo_open=True, doc="y spacing of the averaged profiles [a_L]"),
    "members": Key(int, default=1, lo=1, hi=MAX_MEMBERS, doc="ensemble members (seeds seed .. seed + members - 1, run on "
                   "dask.distributed as `suspflow ensemble` does); 1: a single run"),
    "scheduler": Key(str, default="", doc="Dask scheduler address of the members (default: a LocalCluster on this "
                     "machine)"),
}


def memory_estimate(cfg):
    """(bytes, particles, grid points) a run of ``cfg`` needs, from the box alone (particles.memory)."""
    from particles.memory import run_bytes

    return run_bytes(cfg)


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
    # an ensemble on this machine's LocalCluster runs one member per core at once
    together = min(int(p["members"]), os.cpu_count() or 1) if not p["scheduler"] else 1
    check_memory(scene, "particles", need * together,
                 f"{n_est:.3g} particles, {n_grid:.3g} grid points at grid_spacing {cfg.grid_spacing:g}"
                 + (f", {together} members at once" if together > 1 else ""),
                 "a smaller box ([channel] L_x, L_z, H_y), a larger grid_spacing or lambda"
                 + (", or fewer members" if together > 1 else ""))
    from particles.motion.initial import composition

    comp = composition(cfg.L_x, cfg.H_y, cfg.L_z, cfg.phi_B, cfg.kind, cfg.lam, cfg.beta)
    if comp.n == 0:
        raise scene.error("suspension", "phi_B", sus["phi_B"], "a volume fraction that gives at least one particle")
    packed = comp.phi * 1.005**3
    if packed > PACKING_LIMIT:
        raise scene.error("suspension", "phi_B", sus["phi_B"],
                          f"<= {PACKING_LIMIT / 1.005**3:.4f} (random start with inflation cannot pack more)")
    sched = p["scheduler"]
    if sched and ":" not in sched:
        raise scene.error("particles", "scheduler", sched, "a Dask scheduler address such as tcp://host:8786 or "
                          "host:8786, or empty for a LocalCluster")
    if sched and p["members"] < 2:
        raise scene.error("particles", "scheduler", sched, "empty unless members >= 2 (one run needs no cluster)")
    if cfg.backend != "numba" or cfg.device != "cpu" or cfg.precision != "float64":
        _check_backend(scene, cfg, comp)
    if cfg.output_every > cfg.strain:
        raise scene.error("particles", "output_every", cfg.output_every, f"<= strain ({cfg.strain:g})")


def _check_backend(scene, cfg, comp):
    """backend / device / precision (particles.motion.dynamics.check_run_backend), before anything is written."""
    from particles.motion.dynamics import check_run_backend
    from particles.errors import BackendError

    try:
        check_run_backend(cfg, comp.radii)
    except BackendError as exc:
        raise SceneError(f"{scene.path}: [particles] {exc}") from None


def run(scene, out, progress=True, steps=None, strain=None, single=False):
    """Run (or resume) the dynamics into directory ``out``; returns summary lines. With
    ``members`` > 1 (and not ``single``: `suspflow simulate`, which every member runs) the members
    run as an ensemble (suspflow.ensemble) into ``out``/member_k and ``out``/profiles.h5 holds their
    average (mean and standard error per point)."""
    from particles.trajectory.averages import trajectory_profiles

    cfg = config_from_scene(scene)
    out = Path(out)
    members = int(scene["particles"]["members"])
    if members > 1 and not single:
        lines = []
        path = run_ensemble(scene, out, members, scheduler=scene["particles"]["scheduler"] or None, steps=steps,
                            strain=strain, progress=(lambda m: print(m, flush=True)) if progress else (lambda m: None))
        lines.append(f"ensemble of {members} members: {out}/member_0 .. member_{members - 1}")
        lines.append(f"wrote: {path} (ensemble average: mean and <field>_stderr)")
        return lines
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
