"""Ensembles of particle runs on dask.distributed: members, resumes and the averaged profiles.

``suspflow ensemble SCENE -o DIR --members M`` runs M members of a scene's [particles] stage,
member k with seed ``seed + k`` (independent random starts) or, with ``--reseed-at G0``, restarted
from the jiggled snapshot of an original run at G0 - 10 (particles.motion.reseed, paper Sec. 2.1), each in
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

While it runs, the command prints the worker count and the dashboard address (none unless asked
for: the LocalCluster does not take port 8787) and a progress line (members done / running, the
strain the members' checkpoints reached, an ETA); Dask's own logs and warnings stay off the
terminal unless ``verbose``. A run holds its folder (``hold_folder``): a second run on the same
folder refuses. Members die with the command (PR_SET_PDEATHSIG on Linux): a killed ensemble
leaves no processes behind, and the same command resumes it.
"""

from __future__ import annotations

import collections
import errno
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from continuum.files import atomic_write_text, hold, lack_of_room_in, open_log

from .phi_route import STRAIN_SERIES_ATTRS

MEMBER = "member_{k}"
PROFILES = "profiles.h5"
THREAD_ENV = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: Seconds to wait for a scheduler's answer and for its first worker (``--connect-timeout``).
CONNECT_TIMEOUT = 30.0

#: Dask settings of the LocalCluster. Its workers only start member processes and wait on them for hours,
#: so the workers' statistical profiler (a sample every 10 ms), the 20 ms event-loop ticks and the 0.5 s
#: system monitor are pure overhead: with Dask's defaults the scheduler and two waiting workers took 15-17 %
#: of a core, 1.6-2.2 % with these (benchmarks/bench_ensemble_overhead.py; on a 2-core machine running 4
#: members, the 4 workers and the scheduler took about 0.3 of a core from them). A scheduler given by
#: address keeps its own workers' settings.
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False,
                        "distributed.admin.tick.interval": "500ms",
                        "distributed.admin.system-monitor.interval": "5s",
                        "distributed.worker.memory.monitor-interval": "1s"}
#: Files of a single `suspflow simulate` run; an ensemble folder holds them only in member_k/.
RUN_FILES = ("trajectory.h5", "checkpoint.h5")
# A member dies with the process that started it (Linux: PR_SET_PDEATHSIG = 1; it checks that this
# parent is still alive after setting it, else the parent died in between).
_LAUNCH = ("import os, sys\n"
           "if sys.platform.startswith('linux'):\n"
           "    import ctypes, signal\n"
           "    ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))\n"
           "    if os.getppid() != int(sys.argv[1]):\n"
           "        os._exit(1)\n"
           "from suspflow.cli import main\n"
           "sys.exit(main(sys.argv[2:]))\n")


class EnsembleError(RuntimeError):
    """An ensemble that cannot run or be averaged; one-line message."""


def hold_folder(folder, what="ensemble"):
    """Make ``folder`` and hold it (continuum.files.locked: an exclusive flock on the folder itself,
    the same lock as a ``simulate`` run folder's; nothing is written) until the returned holder's
    ``release()``; the kernel drops the lock when the process ends, killed or not. Raises
    EnsembleError when another run holds it."""
    try:
        return hold(folder)
    except BlockingIOError:
        raise EnsembleError(f"-o {folder}: another `suspflow {what}` is running in this folder; allowed: one "
                            "run per folder at a time (wait for it to end, or another folder)") from None


def check_folder(out):
    """Refuse an output folder that holds something else than an ensemble (a single run's files,
    profiles that are not an ensemble's average): the ensemble would replace them."""
    out = Path(out)
    for name in RUN_FILES:
        if (out / name).exists():
            raise EnsembleError(f"-o {out}: holds a single `suspflow simulate` run ({name}); allowed: a new "
                                "folder or an ensemble's folder")
    prof = out / PROFILES
    if prof.exists():
        import h5py

        from continuum.h5format import damage

        bad = damage(prof)           # read-checked (an old-format file in a child with a time limit): no hang
        if bad:
            raise EnsembleError(f"-o {out}: its {PROFILES} is damaged ({bad}); allowed: a new folder or an "
                                "ensemble's folder (remove the damaged profiles.h5: the ensemble writes it again)")
        try:
            with h5py.File(prof, "r") as f:
                mine = "ensemble" in f.attrs
        except OSError:
            mine = False
        if not mine:
            raise EnsembleError(f"-o {out}: its {PROFILES} is not an ensemble's average; allowed: a new folder "
                                "or an ensemble's folder")


def member_command(scene, out, seed, steps=None, strain=None):
    cmd = [sys.executable, "-c", _LAUNCH, str(os.getpid()), "simulate", str(scene), "-o", str(out),
           "--seed", str(seed), "-q"]
    if steps is not None:
        cmd += ["--steps", str(int(steps))]
    if strain is not None:
        cmd += ["--strain", repr(float(strain))]
    return cmd


#: Members this process started and that still run (stopped when a sequential ensemble is interrupted).
_LIVE = set()


def run_member(scene, out, seed, threads, steps=None, strain=None):
    """Run (or resume) one member in a process of its own; returns its profiles path.

    Raises EnsembleError naming the member and the last line it printed when it fails (Dask
    then retries it; the retry resumes from the member's checkpoint)."""
    env = dict(os.environ, **{k: str(int(threads)) for k in THREAD_ENV})
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        log = open_log(out / "member.log")
        cmd = member_command(scene, out, seed, steps, strain)
        # every run of the member appends to its log under a line saying when and what ran
        log.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}: "
                  f"simulate {' '.join(cmd[cmd.index('simulate') + 1:])}\n")
        log.flush()
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            raise _no_space(out, seed) from None
        raise
    tail, full = collections.deque(maxlen=200), False
    with subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, errors="replace") as proc:
        _LIVE.add(proc)
        try:
            for line in proc.stdout:            # streamed to the log (the member's record while it runs)
                tail.append(line)
                try:
                    log.write(line)
                    log.flush()
                except OSError as exc:
                    full = full or exc.errno == errno.ENOSPC
        finally:
            _LIVE.discard(proc)
    try:
        log.close()
    except OSError as exc:
        full = full or exc.errno == errno.ENOSPC
    text = "".join(tail)
    if proc.returncode != 0 and (full or _nearly_full(out)):
        raise _no_space(out, seed)
    if proc.returncode != 0:
        if lack_of_room_in(text) == errno.ENOSPC:   # the member's own line (continuum.files.room_message)
            raise _no_space(out, seed)
        last = (text.strip().splitlines() or [""])[-1]
        exc = EnsembleError(f"member {out.name} (seed {seed}) ended with status {proc.returncode}: {last}")
        exc.final = proc.returncode == 2          # the member's one-line input error: a retry would repeat it
        raise exc
    prof = out / PROFILES
    if not prof.is_file():
        exc = EnsembleError(f"member {out.name} (seed {seed}) wrote no profiles (too short a run?)")
        exc.final = True
        raise exc
    return str(prof)


def _nearly_full(folder):
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < 64 * 1024


def _no_space(out, seed):
    exc = EnsembleError(f"no space left on the device of {out} (member {out.name}, seed {seed}); allowed: free "
                        "space there, then the same command resumes every member from its last checkpoint")
    exc.final = True
    return exc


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
    from particles.motion.reseed import PAPER_RMS, write_reseeded_run

    from .particle_config import config_from_scene

    rms = PAPER_RMS if rms is None else float(rms)
    if original is None:
        original = out / "original"
        if not (original / "profiles.h5").is_file() or _final_strain(original) < end - 1e-9:
            progress(f"original run to strain {end:g} in {original}")
            run_member(str(scene.path), str(original), seed0, threads, None, end)
    original = Path(original)
    cfg = config_from_scene(scene)
    start = end - length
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
    from particles.trajectory.h5md import read_trajectory

    try:
        s = read_trajectory(Path(run) / "trajectory.h5")["strain"]
    except (OSError, KeyError):
        return -1.0
    return float(s[-1]) if s.size else -1.0


def check_reseed(reseed_at, length, original=None):
    """Refuse, before anything is written, a reseeding the members cannot start: the snapshot strain
    ``reseed_at - length`` below 0, or (given the original run) outside its frames."""
    if length > reseed_at:
        raise EnsembleError(f"--reseed-length {length:g} is longer than --reseed-at {reseed_at:g} (the members "
                            f"would start from the snapshot at strain {reseed_at - length:g} < 0); allowed: a length "
                            f"of at most {reseed_at:g}")
    if original is not None:
        from particles.motion.reseed import snapshot

        try:
            snapshot(Path(original) / "trajectory.h5", reseed_at - length)
        except (OSError, KeyError, ValueError) as exc:
            raise EnsembleError(f"--reseed-from {original}: its trajectory.h5 is not readable ({exc}); allowed: "
                                "the folder of a run to reseed") from None


class _Quiet:
    """Dask's logs and warnings off the terminal (unless ``verbose``): this command's one-line errors
    and progress lines stay its own."""

    LOGGERS = ("distributed", "tornado", "bokeh", "asyncio")

    def __init__(self, verbose):
        self.verbose = verbose

    def __enter__(self):
        import logging
        import warnings

        if self.verbose:
            return self
        self._warn = warnings.catch_warnings()
        self._warn.__enter__()
        warnings.simplefilter("ignore")
        self._levels = {name: logging.getLogger(name).level for name in self.LOGGERS}
        for name in self.LOGGERS:
            logging.getLogger(name).setLevel(logging.CRITICAL + 10)
        return self

    def __exit__(self, *exc):
        import logging

        if not self.verbose:
            for name, level in self._levels.items():
                logging.getLogger(name).setLevel(level)
            self._warn.__exit__(*exc)
        return False


def _probe(address, timeout):
    """None when a Dask scheduler answers at ``address`` within ``timeout`` s, else why not (Dask's
    own connect waits for ever on a server that accepts and never answers)."""
    import asyncio

    async def ask():
        from distributed.comm import connect

        comm = await asyncio.wait_for(connect(address, timeout=timeout), timeout)
        try:
            await asyncio.wait_for(comm.write({"op": "identity"}), timeout)
            return await asyncio.wait_for(comm.read(), timeout)
        finally:
            comm.abort()

    try:
        reply = asyncio.run(ask())
    except (asyncio.TimeoutError, TimeoutError):
        return f"no answer within {timeout:g} s"
    except MemoryError:
        return "its reply is not Dask's protocol"
    except Exception as exc:  # noqa: BLE001 - any failure to talk to it is the same one-line error
        first = str(exc).splitlines()[0] if str(exc) else ""
        return f"{type(exc).__name__}: {first}" if first else type(exc).__name__
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        return "it answered, but not as a Dask scheduler"
    return None


def _unreachable(address, why):
    return EnsembleError(f"cannot reach the Dask scheduler {address!r} ({why}); allowed: the address of a running "
                         "scheduler (e.g. tcp://host:8786) with workers, a longer --connect-timeout, or none for a "
                         "LocalCluster")


def connect(scheduler=None, workers=None, members=1, timeout=CONNECT_TIMEOUT, dashboard=False, verbose=False):
    """(client, cluster or None, where, dashboard address or None): a Client of ``scheduler`` that has
    at least one worker within ``timeout`` s, or of a new LocalCluster (dashboard on a free port when
    asked, else none; port 8787 is never claimed)."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        why = _probe(scheduler, timeout)
        if why:
            raise _unreachable(scheduler, why)
        try:
            client = Client(scheduler, timeout=f"{timeout}s")
        except Exception as exc:  # noqa: BLE001
            raise _unreachable(scheduler, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
        try:
            client.wait_for_workers(1, timeout=timeout)
        except (TimeoutError, OSError):
            client.close()
            raise EnsembleError(f"the Dask scheduler {scheduler!r} has no workers (waited {timeout:g} s, "
                                "--connect-timeout); allowed: a scheduler with workers started "
                                "(`dask worker ADDRESS`), or none for a LocalCluster") from None
        try:
            n = len(client.scheduler_info(n_workers=-1)["workers"])
        except TypeError:
            n = len(client.scheduler_info()["workers"])
        link = client.dashboard_link if dashboard else None
        return client, None, f"scheduler {scheduler}", n, link
    import logging

    import dask

    n = workers or max(1, min(members, os.cpu_count() or 1))
    # the nannies keep the settings they start with (also for a worker they restart)
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", scheduler_kwargs={"dashboard": bool(dashboard)},
                               silence_logs=logging.WARNING if verbose else logging.CRITICAL + 10)
        client = Client(cluster)
    return client, cluster, "LocalCluster", n, (cluster.dashboard_link if dashboard else None)


class Monitor:
    """Progress lines of a running ensemble: members done / running, the strain their checkpoints
    reached (mean over members, against the target), and an ETA from the rate of this run."""

    def __init__(self, dirs, strain_target, steps_target=None, progress=print, every=10.0):
        self.dirs, self.target, self.steps = dirs, float(strain_target), steps_target
        self.progress, self.every = progress, every
        self.t0 = time.time()
        self.start = [self._reached(d) for d in dirs]
        self.last, self.shown = 0.0, None
        self.done = [False] * len(dirs)

    @staticmethod
    def _reached(d):
        import h5py

        try:
            with h5py.File(d / "checkpoint.h5", "r") as f:
                return float(f.attrs["strain"]), int(f.attrs["step"])
        except (OSError, KeyError, ValueError):
            return 0.0, 0

    def _fraction(self, reached):
        strain, step = reached
        f = strain / self.target if self.target > 0 else 0.0
        if self.steps:
            f = max(f, step / self.steps)
        return min(f, 1.0)

    def running(self):
        """Members whose process started in this run (their log was rewritten) and are not done."""
        out = 0
        for d, done in zip(self.dirs, self.done):
            try:
                out += (not done) and (d / "member.log").stat().st_mtime >= self.t0 - 1.0
            except OSError:
                pass
        return out

    def _counts(self):
        return f"members: {sum(self.done)} done, {self.running()} running, {len(self.dirs)} in all"

    def tick(self, force=False):
        now, counts = time.time(), self._counts()
        if not (force or counts != self.shown or now - self.last >= self.every):
            return
        reached = [self._reached(d) for d in self.dirs]
        frac = [1.0 if done else self._fraction(r) for r, done in zip(reached, self.done)]
        gained = sum(frac) - sum(self._fraction(r) for r in self.start)
        left = len(frac) - sum(frac)
        eta = "ETA --"
        if gained > 1e-9 and left > 0:
            eta = f"ETA {_duration((now - self.t0) * left / gained)}"
        elif left <= 1e-12:
            eta = "ETA 0 s"
        strain = sum(r[0] for r in reached) / len(reached)
        where = (f"step {sum(r[1] for r in reached) / len(reached):.0f} of {self.steps}, strain {strain:.4g}"
                 if self.steps else f"strain {strain:.4g} of {self.target:.4g}")
        self.progress(f"{counts}; {where} (mean of the members' checkpoints); {eta}")
        self.shown, self.last = counts, now


def _duration(s):
    s = int(round(s))
    if s < 120:
        return f"{s} s"
    if s < 7200:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _watch(futures, monitor, names, progress, poll=0.5):
    """Wait for the futures (Dask's or concurrent.futures'), raising the first member's failure,
    with the monitor's progress lines; returns their results."""
    while True:
        changed = False
        for k, fut in enumerate(futures):
            if monitor.done[k] or not fut.done():
                continue
            res = fut.result()
            if isinstance(res, EnsembleFailure):
                raise EnsembleError(str(res))
            monitor.done[k] = changed = True
            progress(f"member {names[k]} done")
        monitor.tick(force=changed)
        if all(monitor.done):
            return [f.result() for f in futures]
        time.sleep(poll)


def run_ensemble(scene, out, members, scheduler=None, workers=None, threads=1, steps=None, strain=None,
                 sequential=False, retries=3, progress=print, reseed_at=None, reseed_from=None, reseed_length=10.0,
                 jiggle_rms=None, connect_timeout=CONNECT_TIMEOUT, dashboard=False, verbose=False):
    """Run ``members`` members of ``scene`` (validated, with [particles]) into ``out``; returns the
    averaged profiles' path. ``scheduler``: a Dask scheduler address (default: a LocalCluster of
    ``workers`` processes, by default one per core up to ``members``); ``sequential``: no Dask,
    the members one after another (the reference the cluster run equals bitwise). Everything that
    can be refused is refused before the folder is made; ``out`` is held (hold_folder) while it runs."""
    out = Path(out)
    seed0 = int(scene["particles"]["seed"])
    dirs = [out / MEMBER.format(k=k) for k in range(members)]
    if out.exists() and not out.is_dir():
        raise EnsembleError(f"-o {out}: exists and is not a folder; allowed: a new or existing ensemble folder")
    check_folder(out)
    if reseed_at is not None:
        check_reseed(float(reseed_at), float(reseed_length), reseed_from)
    made = not out.exists()
    with _Quiet(verbose):
        lock = hold_folder(out)
        client = cluster = None
        try:
            if sequential:
                where, n, link = "sequential", 1, None
            else:
                client, cluster, where, n, link = connect(scheduler, workers, members, connect_timeout, dashboard,
                                                          verbose)
            return _run(scene, out, dirs, members, seed0, client, where, n, link, threads, steps, strain,
                        retries, progress, reseed_at, reseed_from, reseed_length, jiggle_rms)
        except BaseException:
            for proc in list(_LIVE):
                proc.kill()
            if made and out.is_dir() and not any(out.iterdir()):
                out.rmdir()
            raise
        finally:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
            lock.release()


def _run(scene, out, dirs, members, seed0, client, where, n, link, threads, steps, strain, retries, progress,
         reseed_at, reseed_from, reseed_length, jiggle_rms):
    progress(f"ensemble of {members} members in {out}: " + (where if client is None else f"{where}, {n} workers")
             + (f"; dashboard {link}" if link else "; no dashboard" + ("" if client is None else " (--dashboard)")))
    reseed = None
    if reseed_at is not None:
        reseed = _prepare_reseeded(scene, out, dirs, seed0, threads, float(reseed_at), reseed_from,
                                   float(reseed_length), jiggle_rms, progress)
        seeds = [seed0] * members                     # the original's scene; the jiggle differs per member
        strain, steps = float(reseed_at), None
    else:
        seeds = [seed0 + k for k in range(members)]
    args = [(str(scene.path), str(d), s, threads, steps, strain) for d, s in zip(dirs, seeds)]
    target = float(scene["particles"]["strain"]) if strain is None else float(strain)
    monitor = Monitor(dirs, target, steps, progress)
    names = [d.name for d in dirs]
    if client is None:
        import concurrent.futures
        import threading

        futures = [concurrent.futures.Future() for _ in args]

        def one_after_another():
            for a, fut in zip(args, futures):
                try:
                    fut.set_result(_member_task(*a))
                except BaseException as exc:  # noqa: BLE001 - handed to the watching thread
                    fut.set_exception(exc)
                    for rest in futures:
                        if not rest.done():
                            rest.cancel()
                    return
                if isinstance(fut.result(), EnsembleFailure):
                    return

        # a daemon thread: the member dies with this process (its death signal), never waited for
        threading.Thread(target=one_after_another, daemon=True).start()
        paths = _watch(futures, monitor, names, progress)
    else:
        import uuid

        tag = uuid.uuid4().hex[:8]                 # two ensembles' folders of one name on one scheduler
        futures = [client.submit(_member_task, *a, key=f"{out.name}-{Path(a[1]).name}-{tag}", retries=retries,
                                 pure=False) for a in args]
        paths = _watch(futures, monitor, names, progress)
    every = float(scene["particles"]["output_every"])
    info = dict(kind="independent seeds", seeds=seeds, threads=int(threads),
                ran_on=where if client is None else f"{where}({n} workers)",
                member_dirs=[d.name for d in dirs], output_every=every)
    if reseed is not None:
        from particles.motion.reseed import separation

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
