"""Texts and conventions of the ``suspflow`` command line: what each command's help says, the
version line, flag spellings (old ones kept as hidden aliases, errors naming a flag as typed) and
the up-front cost estimate of a [particles] stage, printed just before its progress.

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
    """The [particles] stage's up-front cost estimate (particles.planning.estimate_cost), if it has one."""
    if "particles" not in scene.stages:
        return []
    from particles.planning import estimate_cost

    from .stages.particles import config_from_scene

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


#: What `suspflow COMMAND --help` says a command does: what it reads, writes, and where to go next.
DESCRIPTIONS = {
    "run": "Run every stage a scene names, in order, into one folder (default out/<scene name>): each stage "
           "prints its summary, then the files written are listed. A [particles] stage first prints its cost "
           "estimate.",
    "check": "Validate a scene without running it: every key, input file and window, with one-line errors. A "
             "[particles] stage also gets an up-front cost estimate (particles, steps, wall time).",
    "forward": "Solve the suspension balance model of a scene's [sbm] stage: profiles (.h5) of phi, flux, u_z and "
               "the stresses at the scene's strains, and a figure beside them (.png).",
    "simulate": "Run (or resume from its checkpoint) the FCM particle simulation of a scene's [particles] stage into "
                "a folder: trajectory.h5 (H5MD), checkpoint.h5 and profiles.h5, the averaged profiles that "
                "recover, flux, export and plot read.",
    "ensemble": "Run members of a scene's [particles] stage (seeds seed .. seed + members - 1) on Dask and average "
                "their profiles: DIR/member_k/ and DIR/profiles.h5 (mean and standard error).",
    "recover": "Recover the particle normal stress sigma22 from phi and the wall-normal flux by least squares "
               "(finite elements or a Galerkin neural network). Phi-only data: make the flux first with "
               "`suspflow flux IN.h5 --from phi`; without sigma22 data use --boundary-stress closure.",
    "flux": "Add the wall-normal particle flux to profiles: from phi alone (mass conservation, Eq. 22) or from "
            "sigma22 (Eq. 11). The output feeds `suspflow recover`.",
    "calibrate": "Fit the balance model's closure parameters (e.g. alpha, K_n, xi, phi_m) to measured profiles; "
                 "writes a scene (.toml) with the fitted [sbm] section, for `suspflow forward` or "
                 "`recover --model-scene`.",
    "learn": "Learn the particle stress operator u_z -> sigma22 (MOR-Physics) from profiles with u_z and sigma22 "
             "(e.g. from `suspflow forward` or a particle run); writes the model (.pt) and a figure (.png).",
    "predict": "Apply a learned operator (.pt from `suspflow learn`) to profiles with u_z; writes them with "
               "sigma22_predicted added.",
    "import": "Read a plain table (CSV or whitespace; a header line naming y, gamma, the fields and optionally "
              "species) into profiles (.h5), the format every other command reads.",
    "export": "Write profiles (.h5) as a CSV table or as XDMF for ParaView. Particle runs: export their "
              "profiles.h5, not the trajectory.",
    "plot": "Plot profile fields at several strains, optionally against a reference file.",
}
