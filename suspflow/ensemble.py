"""Ensembles of particle runs on dask.distributed: members, resumes and the averaged profiles.

``suspflow ensemble SCENE -o DIR --members M`` runs M members of a scene's [particles] stage,
member k with seed ``seed + k`` (independent random starts) or, with ``--reseed-at G0``, restarted
from the jiggled snapshot of an original run at G0 - 10 (particles.reseed, paper Sec. 2.1), each in
``DIR/member_k`` as its own ``suspflow simulate`` process.
The members are Dask tasks: on a LocalCluster by default (one single-threaded worker per
core, at most one per member) or on any cluster given by ``--scheduler ADDRESS``. A member is a
process of its own so that its round-off depends only on its scene, seed and thread count
(``threads``, exported as NUMBA_NUM_THREADS etc.), not on the worker that runs it: the same
members run one after another (``--sequential``) give bitwise the same profiles. A member
killed (SIGKILL, a lost worker) is retried by Dask and resumes from its checkpoint; rerunning
the command resumes every member that had not finished.

The averaged profiles (``DIR/profiles.h5``) hold, per species and field, the mean over members
and ``<field>_stderr``, the standard error of that mean (sample standard deviation, ddof = 1,
over sqrt(M)); attribute ``ensemble`` records members, seeds, threads and where they ran.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from continuum.files import atomic_write_text

from .phi_route import STRAIN_SERIES_ATTRS

MEMBER = "member_{k}"
PROFILES = "profiles.h5"
THREAD_ENV = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class EnsembleError(RuntimeError):
    """An ensemble that cannot run or be averaged; one-line message."""


def member_command(scene, out, seed, steps=None, strain=None):
    cmd = [sys.executable, "-m", "suspflow.cli", "simulate", str(scene), "-o", str(out), "--seed", str(seed), "-q"]
    if steps is not None:
        cmd += ["--steps", str(int(steps))]
    if strain is not None:
        cmd += ["--strain", repr(float(strain))]
    return cmd


def run_member(scene, out, seed, threads, steps=None, strain=None):
    """Run (or resume) one member in a process of its own; returns its profiles path.

    Raises EnsembleError naming the member and the last line it printed when it fails (Dask
    then retries it; the retry resumes from the member's checkpoint)."""
    env = dict(os.environ, **{k: str(int(threads)) for k in THREAD_ENV})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(member_command(scene, out, seed, steps, strain), env=env, capture_output=True, text=True)
    atomic_write_text(out / "member.log", proc.stdout + proc.stderr)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or proc.stdout.strip().splitlines() or [""])[-1]
        exc = EnsembleError(f"member {out.name} (seed {seed}) ended with status {proc.returncode}: {last}")
        exc.final = proc.returncode == 2          # the member's one-line input error: a retry would repeat it
        raise exc
    prof = out / PROFILES
    if not prof.is_file():
        exc = EnsembleError(f"member {out.name} (seed {seed}) wrote no profiles (too short a run?)")
        exc.final = True
        raise exc
    return str(prof)


def _member_task(*args):
    """run_member on a Dask worker: a failure that a retry would repeat comes back as a value (no
    retry, no worker traceback on the terminal), others raise and are retried from the checkpoint."""
    try:
        return run_member(*args)
    except EnsembleError as exc:
        if getattr(exc, "final", False):
            return EnsembleFailure(str(exc))
        raise


class EnsembleFailure(str):
    """The message of a member that failed for good (see _member_task)."""


def average(paths, info):
    """Profiles of the mean over members and the standard error per point; all members on one grid."""
    from continuum.profiles import Profiles

    profs = [Profiles.load(p) for p in paths]
    first = profs[0]
    for p, path in zip(profs, paths):
        if p.y.size != first.y.size or not np.array_equal(p.y, first.y):
            raise EnsembleError(f"{path}: on another y grid than {paths[0]}; allowed: members of one scene")
    gamma = common_strains(profs, info.get("output_every"))
    m = len(profs)
    fields = {}
    for sp, fs in first.fields.items():
        fields[sp] = {}
        for name in fs:
            stack = np.stack([_at_strains(p, name, sp, gamma) for p in profs])
            fields[sp][name] = stack.mean(axis=0)
            fields[sp][name + "_stderr"] = stack.std(axis=0, ddof=1) / np.sqrt(m)
    attrs = dict(first.attrs)
    for key in STRAIN_SERIES_ATTRS:  # series along gamma (e.g. U_z): the members' mean at the same strains
        if all(key in p.attrs and np.size(p.attrs[key]) == p.gamma.size for p in profs):
            attrs[key] = [float(v) for v in np.mean([np.interp(gamma, p.gamma, np.asarray(p.attrs[key], float))
                                                     for p in profs], axis=0)]
        else:
            attrs.pop(key, None)
    attrs["ensemble"] = dict(info, members=m, stderr="sample standard deviation (ddof = 1) / sqrt(members)")
    attrs["ensemble"]["strains"] = ("each member's frames linearly interpolated to the nominal output strains "
                                    "k output_every (a frame is written at the first step past each; at the "
                                    "ends the nearest frame)")
    return Profiles(first.y.copy(), gamma, fields, attrs)


def common_strains(profs, every=None):
    """The nominal output strains k * every that every member covers (frames are written at the first
    step past each, so members' strains differ in round-off and step size); without ``every``, the
    first member's strains inside the common range."""
    hi = min(float(p.gamma[-1]) for p in profs)
    lo = max(float(p.gamma[0]) for p in profs)
    if every:
        # a frame stands for the nominal strain it was written for (within one step past it)
        k = np.arange(int(np.rint(lo / every)), int(np.floor(hi / every + 1e-9)) + 1)
        g = k * float(every)
    else:
        g0 = profs[0].gamma
        g = g0[(g0 >= lo) & (g0 <= hi)]
    if g.size < 1:
        raise EnsembleError("the members share no strain; allowed: members of one scene run to the same strain")
    return g


def _at_strains(prof, name, sp, gamma):
    arr = prof.field(name, sp)
    if prof.gamma.size == gamma.size and np.array_equal(prof.gamma, gamma):
        return arr
    return np.stack([np.interp(gamma, prof.gamma, row) for row in arr])


def _prepare_reseeded(scene, out, dirs, seed0, threads, end, original, length, rms, progress):
    """The original run (given, or run here to ``end``) and each member's folder started from its
    jiggled snapshot at ``end - length`` (members that already started are left to resume)."""
    from particles.reseed import PAPER_RMS, write_reseeded_run

    from .stages.particles import config_from_scene

    rms = PAPER_RMS if rms is None else float(rms)
    if original is None:
        original = out / "original"
        if not (original / "profiles.h5").is_file() or _final_strain(original) < end - 1e-9:
            progress(f"original run to strain {end:g} in {original}")
            run_member(str(scene.path), str(original), seed0, threads, None, end)
    original = Path(original)
    cfg = config_from_scene(scene)
    start = end - length
    if start < 0:
        raise EnsembleError(f"reseeding at strain {end:g} - {length:g} < 0; allowed: a strain past the length")
    info = {"original": original, "rms": rms, "jiggle_seeds": [], "S0": []}
    for k, d in enumerate(dirs):
        js = seed0 + 1000 + k
        info["jiggle_seeds"].append(js)
        if (d / "checkpoint.h5").exists():
            continue
        r = write_reseeded_run(original, d, cfg, start, rms, js)
        info["strain"] = r["strain"]
        info["S0"].append(r["S0"])
    info.setdefault("strain", start)
    return info


def _final_strain(run):
    from particles.h5md import read_trajectory

    try:
        s = read_trajectory(Path(run) / "trajectory.h5")["strain"]
    except (OSError, KeyError):
        return -1.0
    return float(s[-1]) if s.size else -1.0


def run_ensemble(scene, out, members, scheduler=None, workers=None, threads=1, steps=None, strain=None,
                 sequential=False, retries=3, progress=print, reseed_at=None, reseed_from=None, reseed_length=10.0,
                 jiggle_rms=None):
    """Run ``members`` members of ``scene`` (validated, with [particles]) into ``out``; returns the
    averaged profiles' path. ``scheduler``: a Dask scheduler address (default: a LocalCluster of
    ``workers`` processes, by default one per core up to ``members``); ``sequential``: no Dask,
    the members one after another (the reference the cluster run equals bitwise)."""
    out = Path(out)
    seed0 = int(scene["particles"]["seed"])
    dirs = [out / MEMBER.format(k=k) for k in range(members)]
    reseed = None
    if reseed_at is not None:
        reseed = _prepare_reseeded(scene, out, dirs, seed0, threads, float(reseed_at), reseed_from,
                                   float(reseed_length), jiggle_rms, progress)
        seeds = [seed0] * members                     # the original's scene; the jiggle differs per member
        strain, steps = float(reseed_at), None
    else:
        seeds = [seed0 + k for k in range(members)]
    args = [(str(scene.path), str(d), s, threads, steps, strain) for d, s in zip(dirs, seeds)]
    where = "sequential"
    if sequential:
        paths = []
        for a in args:
            paths.append(run_member(*a))
            progress(f"member {Path(a[1]).name} (seed {a[2]}) done")
    else:
        from dask.distributed import Client, LocalCluster, as_completed

        cluster = None
        if scheduler:
            try:
                client = Client(scheduler, timeout="30s")
            except (OSError, ValueError, TypeError) as exc:
                raise EnsembleError(f"cannot reach the Dask scheduler {scheduler!r} ({type(exc).__name__}: "
                                    f"{str(exc).splitlines()[0] if str(exc) else 'no answer'}); allowed: the address "
                                    "of a running scheduler (e.g. tcp://host:8786), or none for a LocalCluster") from None
            where = f"scheduler {scheduler}"
        else:
            n = workers or max(1, min(members, os.cpu_count() or 1))
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=40)
            client = Client(cluster)
            where = f"LocalCluster({n} workers)"
        try:
            futures = [client.submit(_member_task, *a, key=f"{out.name}-{Path(a[1]).name}", retries=retries,
                                     pure=False) for a in args]
            for fut in as_completed(futures):
                if isinstance(fut.result(), EnsembleFailure):
                    raise EnsembleError(str(fut.result()))
                progress(f"{fut.key} done")
            paths = [f.result() for f in futures]
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    every = float(scene["particles"]["output_every"])
    info = dict(kind="independent seeds", seeds=seeds, threads=int(threads), ran_on=where,
                member_dirs=[d.name for d in dirs], output_every=every)
    if reseed is not None:
        from particles.reseed import separation

        curves = [separation(reseed["original"] / "trajectory.h5", d / "trajectory.h5", every) for d in dirs]
        n = min(c[0].size for c in curves)
        info.update(kind="reseeded", jiggle_seeds=reseed["jiggle_seeds"], reseeded_at=reseed["strain"],
                    rms=reseed["rms"], S0=reseed["S0"], original=str(reseed["original"]),
                    separation={"strain": curves[0][0][:n].tolist(), "S": [c[1][:n].tolist() for c in curves]})
        rows = ["strain," + ",".join(d.name for d in dirs)]
        rows += [f"{curves[0][0][j]:.6g}," + ",".join(f"{c[1][j]:.6g}" for c in curves) for j in range(n)]
        atomic_write_text(out / "separation.csv", "\n".join(rows) + "\n")
    avg = average(paths, info)
    path = out / PROFILES
    avg.save(path)
    return path
