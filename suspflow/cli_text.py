"""Texts and conventions of the ``suspflow`` command line: the version line, flag spellings (old
ones kept as hidden aliases, errors naming a flag as typed) and the up-front cost
estimate of a [particles] stage, printed just before its progress.

Flag spellings are lowercase (--h-y, --f-d, --phi-b) and each name means one thing
(--first-basis-width: the GNN's first basis; --hidden-width: the MOR networks; --model-scene: a
balance-model scene; --closure: calibrate's closure name). The earlier spellings --H-y, --f-D,
--phi-B, --width, --width0 and --model still work, hidden from the help.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

#: {dest: the option string typed} of the command being run (set by main): errors name a flag as
#: the user spelled it, also an old spelling kept as a hidden alias (--H-y for --h-y).
_SPELLED = {}


def spelled(dest, flag):
    return _SPELLED.get(dest, flag)


def alias(parser, flag, *old):
    """Accept the old spellings ``old`` of ``flag`` (same destination and type), not shown in the help."""
    act = parser._option_string_actions[flag]
    for o in old:
        parser.add_argument(o, dest=act.dest, type=act.type, choices=act.choices, default=argparse.SUPPRESS,
                            help=argparse.SUPPRESS)


def record_spellings(parser, argv):
    """Fill _SPELLED from the command line's option strings."""
    _SPELLED.clear()
    sub = parser._subparsers._group_actions[0].choices if parser._subparsers else {}
    command = next((a for a in argv if a in sub), None)
    if command is None:
        return
    table = sub[command]._option_string_actions
    for tok in argv:
        act = table.get(tok.split("=", 1)[0]) if tok.startswith("-") else None
        if act is not None:
            _SPELLED[act.dest] = tok.split("=", 1)[0]


def cost_lines(scene, steps=None, strain=None, members=None):
    """The [particles] stage's up-front cost estimate (particles.fcm.planning.estimate_cost), if it has one."""
    if "particles" not in scene.stages:
        return []
    from particles.fcm.planning import estimate_cost

    from .particle_config import config_from_scene

    lines = estimate_cost(config_from_scene(scene), steps=steps, strain=strain).lines()
    members = int(scene["particles"]["members"]) if members is None else members
    if members > 1:
        lines[0] += f", per member ({members} members)"
    return ["particles: " + lines[0]] + lines[1:]


class Preface:
    """stderr with lines to go first: written just before anything else reaches it (the run's
    progress, once every check has passed), dropped when the command ends in its error first."""

    def __init__(self, stream, lines):
        self._stream, self._lines = stream, list(lines)

    def write(self, text):
        if self._lines and text:
            pending, self._lines = self._lines, []
            self._stream.write("".join(line + "\n" for line in pending))
        return self._stream.write(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


@contextlib.contextmanager
def prefaced(lines):
    """sys.stderr a Preface of ``lines`` while the block runs."""
    old = sys.stderr
    sys.stderr = Preface(old, lines)
    try:
        yield
    finally:
        sys.stderr = old


def version_text():
    """'suspflow 0.1.0 (/path/to/suspflow)': the installed version and the code that runs."""
    from importlib import metadata

    try:
        v = metadata.version("suspflow")
    except metadata.PackageNotFoundError:
        v = "(not installed)"
    return f"suspflow {v} ({Path(__file__).resolve().parent})"

