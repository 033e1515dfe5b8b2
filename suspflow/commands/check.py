"""`suspflow check`: validate a scene without running it."""

from __future__ import annotations

from ..cli_text import cost_lines

NAME = "check"
RANK = 20
HELP = "validate a scene without running it"
DESCRIPTION = (
    'Validate a scene without running it: every key, input file and window, with one-line errors. A '
    '[particles] stage also gets an up-front cost estimate (particles, steps, wall time).')


def add_arguments(s):
    s.add_argument("scene", help="scene file (TOML)")
    s.add_argument("-q", "--quiet", action="store_true", help="the verdict only (no cost estimate)")


def run(args):
    from ..scenes import load_scene

    scene = load_scene(args.scene)
    print(f"{scene.path}: valid; stages: {', '.join(scene.stages)}")
    for line in [] if args.quiet else cost_lines(scene):
        print(line)
    return 0
