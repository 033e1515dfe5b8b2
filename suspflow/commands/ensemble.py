"""`suspflow ensemble`: members of a scene's [particles] stage on Dask, and their averaged profiles."""

from __future__ import annotations

from pathlib import Path
from ._common import UsageError

NAME = "ensemble"
RANK = 50
HELP = "members of a scene's [particles] stage on Dask, and their averaged profiles"
DESCRIPTION = (
    "Run members of a scene's [particles] stage (seeds seed .. seed + members - 1) on Dask and average "
    'their profiles: DIR/member_k/ and DIR/profiles.h5 (mean and standard error).')


def add_arguments(s):
    s.add_argument("scene", help="scene file (TOML) with [particles]")
    s.add_argument("-o", "--output", required=True, help="output folder (member_k/ and the averaged profiles.h5)")
    s.add_argument("--members", type=int, default=4, help="members, seeds seed .. seed + members - 1 (default 4)")
    s.add_argument("--scheduler", help="Dask scheduler address (default: a LocalCluster on this machine)")
    s.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core, at most members)")
    s.add_argument("--threads", type=int, default=1, help="threads per member (numba, FFTW; default 1)")
    s.add_argument("--sequential", action="store_true", help="no Dask: the members one after another (same result)")
    s.add_argument("--steps", type=int, help="stop every member after this many steps")
    s.add_argument("--strain", type=float, help="stop every member at this accumulated strain")
    s.add_argument("--reseed-at", type=float, help="reseeded members (paper Sec. 2.1): averages at this strain "
                   "G0, each member restarted from the original's snapshot at G0 - --reseed-length after a jiggle")
    s.add_argument("--reseed-from", help="run folder of the original (default: run here into DIR/original)")
    s.add_argument("--reseed-length", type=float, default=10.0, help="strain units each reseeded member runs (default 10)")
    s.add_argument("--jiggle", type=float, help="rms x-y displacement of the jiggle, in a (default 0.0077, the paper's S(0))")
    s.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for --scheduler's answer and "
                   "for its first worker (default 30)")
    s.add_argument("--dashboard", action="store_true", help="the LocalCluster's Dask dashboard, on a free port "
                   "(default: none)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    s.add_argument("-v", "--verbose", action="store_true", help="Dask's own logs and warnings on stderr")


def run(args):
    from ..ensemble import run_ensemble
    from ..scenes import load_scene

    scene = load_scene(args.scene)
    if "particles" not in scene.stages:
        raise UsageError(f"{scene.path}: has no [particles] section; `suspflow ensemble` runs FCM members")
    from ..stages.particles import MAX_MEMBERS

    for flag, val, ok, allowed in (("--members", args.members, lambda v: 2 <= v <= MAX_MEMBERS,
                                    f"an integer from 2 to {MAX_MEMBERS}"),
                                   ("--threads", args.threads, lambda v: 1 <= v <= 256, "an integer from 1 to 256"),
                                   ("--workers", args.workers, lambda v: 1 <= v <= 4096, "an integer from 1 to 4096"),
                                   ("--steps", args.steps, lambda v: v >= 1, "a positive integer"),
                                   ("--strain", args.strain, _finite_positive, "a finite number > 0"),
                                   ("--reseed-at", args.reseed_at, _finite_positive, "a finite strain > 0"),
                                   ("--reseed-length", args.reseed_length, _finite_positive, "a finite strain > 0"),
                                   ("--jiggle", args.jiggle, lambda v: 0 < v < 1, "a displacement in (0, 1) a")):
        if val is not None and not ok(val):
            raise UsageError(f"{flag} {val}: allowed: {allowed}")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o {out}: exists and is not a folder; allowed: a new or existing ensemble folder")
    if args.reseed_from and not (Path(args.reseed_from) / "trajectory.h5").is_file():
        raise UsageError(f"--reseed-from {args.reseed_from}: no trajectory.h5 there; allowed: a run folder")
    if args.reseed_from:
        src, dst = Path(args.reseed_from).resolve(), out.resolve()
        if src == dst or dst in src.parents:
            raise UsageError(f"-o {out}: the ensemble would write into the original run {args.reseed_from} (its "
                             "profiles, member folders); allowed: an output folder that is not the original's nor "
                             "one above it")
    if (args.reseed_from or args.jiggle) and args.reseed_at is None:
        raise UsageError("--reseed-from and --jiggle need --reseed-at")
    if args.connect_timeout is not None and not (_finite_positive(args.connect_timeout) and args.connect_timeout <= 3600):
        raise UsageError(f"--connect-timeout {args.connect_timeout}: allowed: seconds in (0, 3600]")
    path = run_ensemble(scene, out, args.members, scheduler=args.scheduler, workers=args.workers,
                        threads=args.threads, steps=args.steps, strain=args.strain, sequential=args.sequential,
                        reseed_at=args.reseed_at, reseed_from=args.reseed_from, reseed_length=args.reseed_length,
                        jiggle_rms=args.jiggle, connect_timeout=args.connect_timeout, dashboard=args.dashboard,
                        verbose=args.verbose, progress=(lambda m: None) if args.quiet else
                        (lambda m: print(m, flush=True)))
    print(f"wrote {path} (mean and standard error over {args.members} members)")
    return 0


def _finite_positive(v):
    import math

    return math.isfinite(v) and v > 0
