"""`suspflow forward`: suspension balance model of a scene's [sbm] stage."""

from __future__ import annotations

from pathlib import Path
from ._common import UsageError, out_path

NAME = "forward"
RANK = 30
HELP = "suspension balance model of a scene's [sbm] stage"
DESCRIPTION = (
    "Solve the suspension balance model of a scene's [sbm] stage: profiles (.h5) of phi, flux, u_z and "
    "the stresses at the scene's strains, and a figure beside them (.png).")


def add_arguments(s):
    s.add_argument("scene", help="scene file (TOML)")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def run(args):
    from ..pipeline import run_stage
    from ..scenes import load_scene

    out = out_path(args.output, (".h5", ".hdf5"), inputs=(args.scene,),
                    companions=(Path(args.output).with_suffix(".png"),))
    scene = load_scene(args.scene)
    if "sbm" not in scene.stages:
        raise UsageError(f"{scene.path}: has no [sbm] section; `suspflow forward` runs the suspension balance model")
    for line in run_stage(scene, "sbm", out, progress=not args.quiet):
        print(line)
    return 0
