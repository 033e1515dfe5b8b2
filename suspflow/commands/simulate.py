"""`suspflow simulate`: FCM particle simulation of a scene's [particles] stage."""

from __future__ import annotations

from pathlib import Path

from ..cli_text import cost_lines, prefaced
from ._common import UsageError, check_flags

NAME = "simulate"
RANK = 40
HELP = "FCM particle simulation of a scene's [particles] stage"
DESCRIPTION = (
    "Run (or resume from its checkpoint) the FCM particle simulation of a scene's [particles] stage into "
    'a folder: trajectory.h5 (H5MD), checkpoint.h5 and profiles.h5, the averaged profiles that recover, '
    'flux, export and plot read.')


def add_arguments(s):
    s.add_argument("scene", help="scene file (TOML)")
    s.add_argument("-o", "--output", required=True, help="output folder (trajectory, checkpoints)")
    s.add_argument("--steps", type=int, help="stop after this many steps")
    s.add_argument("--strain", type=float, help="stop at this accumulated strain")
    s.add_argument("--seed", type=int, help="seed of the random start (default: the scene's [particles] seed)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def run(args):
    from ..pipeline import run_stage
    from ..scenes import load_scene

    scene = load_scene(args.scene)
    if "particles" not in scene.stages:
        raise UsageError(f"{scene.path}: has no [particles] section; `suspflow simulate` runs the FCM simulator")
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps {args.steps}: allowed: a positive integer")
    from ..stages.particles import SCHEMA

    check_flags({"strain": args.strain, "seed": args.seed}, SCHEMA)
    if args.seed is not None:
        scene["particles"]["seed"] = args.seed
    # a resumed run's progress bar starts at its checkpoint: the estimate is of a run from the start
    fresh = not (Path(args.output) / "checkpoint.h5").exists()
    # one run, whatever the scene's members: an ensemble's members are simulate processes
    with prefaced(cost_lines(scene, steps=args.steps, strain=args.strain, members=1)
                   if fresh and not args.quiet else []):
        lines = run_stage(scene, "particles", Path(args.output), progress=not args.quiet,
                          steps=args.steps, strain=args.strain, single=True)
    for line in lines:
        print(line)
    return 0
