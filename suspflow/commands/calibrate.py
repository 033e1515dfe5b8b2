"""`suspflow calibrate`: fit the balance model's closure parameters to profiles."""

from __future__ import annotations

from pathlib import Path
import sys

from ..cli_text import alias, spelled
from ..params import add_key_flags
from ._common import UsageError, check_flags, load, out_path

NAME = "calibrate"
RANK = 80
HELP = "fit the balance model's closure parameters to profiles"
DESCRIPTION = (
    "Fit the balance model's closure parameters (e.g. alpha, K_n, xi, phi_m) to measured profiles; writes"
    ' a scene (.toml) with the fitted [sbm] section, for `suspflow forward` or `recover --model-scene`.')


def add_arguments(s):
    s.add_argument("input", help="profiles (.h5) with phi (and flux or sigma22 where present)")
    s.add_argument("-o", "--output", required=True, help="fitted scene (.toml)")
    s.add_argument("--fit", required=True, help="parameters, comma-separated, e.g. alpha,K_n,xi,phi_m")
    from ..stages import calibrate as calibrate_stage

    s.add_argument("--scene", help="scene whose [sbm] gives start values and fixed parameters")
    s.add_argument("--phi-b", dest="phi_B", type=float, metavar="PHI_B",
                   help="bulk volume fraction phi_B (default: the data's attribute)")
    alias(s, "--phi-b", "--phi-B")
    add_key_flags(s, calibrate_stage.SCHEMA, calibrate_stage.FLAG_KEYS, {"model": "--closure"})
    alias(s, "--closure", "--model")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def run(args):

    from .. import phi_route
    from continuum.files import atomic_write_text

    from ..stages.calibrate import calibrate_profiles, fitted_scene_text

    out = out_path(args.output, (".toml",), inputs=(args.input, args.scene))
    prof = load(args.input)
    if args.scene:
        if not Path(args.scene).is_file():
            raise UsageError(f"--scene {args.scene}: no such scene file")
        if args.phi_B is not None:
            raise UsageError(f"{spelled('phi_B', '--phi-b')} {args.phi_B:g} with --scene {args.scene}: the scene's "
                             "[suspension] phi_B is the "
                             "system's; allowed: one of the two")
        params = phi_route.params_from_scene(args.scene)
    else:
        over = {}
        if args.phi_B is not None:
            from ..scenes import COMMON

            check_flags({"phi_B": args.phi_B}, COMMON["suspension"], {"phi_B": "--phi-b"})
            over["phi_B"] = args.phi_B
        params = phi_route.params_from_profiles(prof, **over)
    fit = [f.strip() for f in args.fit.split(",") if f.strip()]
    from ..stages.calibrate import FLAG_KEYS, SCHEMA

    opts = {k: getattr(args, k) for k in FLAG_KEYS}
    check_flags(opts, SCHEMA)
    res = calibrate_profiles(prof, fit, params, opts, progress=not args.quiet)
    atomic_write_text(out, fitted_scene_text(res, args.input, " ".join(["suspflow calibrate"] + sys.argv[2:]),
                                      float(prof.gamma[-1])))
    for line in res.lines():
        print(line)
    print(f"wrote {out} (a scene with the fitted [sbm] parameters: suspflow forward {out} -o MODEL.h5)")
    return 0
