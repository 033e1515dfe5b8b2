"""`suspflow run`: run every stage a scene names."""

from __future__ import annotations

from pathlib import Path
import time

from ..cli_text import cost_lines, prefaced

NAME = "run"
RANK = 10
HELP = "run every stage a scene names"
DESCRIPTION = (
    'Run every stage a scene names, in order, into one folder (default out/<scene name>): each stage '
    'prints its summary, then the files written are listed. A [particles] stage first prints its cost '
    'estimate.')


def add_arguments(s):
    s.add_argument("scene", help="scene file (TOML)")
    s.add_argument("-o", "--output", help="output folder (default out/<scene name>)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def run(args):
    from ..pipeline import check_run_outputs, run_scene
    from ..scenes import load_scene

    scene = load_scene(args.scene)
    out = Path(args.output) if args.output else Path("out") / scene.name
    check_run_outputs(scene, out, f"-o {out}" if args.output else f"the output folder {out}")
    t0 = time.perf_counter()
    with prefaced([] if args.quiet else cost_lines(scene)):
        written = run_scene(scene, out, progress=not args.quiet)
    print(f"done in {time.perf_counter() - t0:.1f} s; results in {out}/")
    for p in written:
        print(f"  {p}")
    return 0
