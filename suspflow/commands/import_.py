"""`suspflow import`: read a plain table (y, gamma, fields) into profiles."""

from __future__ import annotations

import numpy as np

from ..cli_text import alias, spelled
from ._common import UsageError, check_flags, out_path

NAME = "import"
RANK = 110
HELP = "read a plain table (y, gamma, fields) into profiles"
DESCRIPTION = (
    'Read a plain table (CSV or whitespace; a header line naming y, gamma, the fields and optionally '
    'species) into profiles (.h5), the format every other command reads.')


def add_arguments(s):
    s.add_argument("table", help="CSV or whitespace table with a header line")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5)")
    s.add_argument("--species", default="all", choices=("all", "large", "small"), help="species of a table without a species column")
    s.add_argument("--h-y", dest="H_y", type=float, metavar="H_Y", help="channel gap H_y, recorded with the data")
    s.add_argument("--f-d", dest="f_D", type=float, metavar="F_D",
                   help="driving force f_D, recorded (sigma_w = f_D H_y / 2)")
    alias(s, "--h-y", "--H-y")
    alias(s, "--f-d", "--f-D")
    s.add_argument("--radius-small", type=float, help="small radius / large radius (bidisperse tables)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress or notes (this command shows none; its "
                   "summary stays): accepted like every command's -q")


def run(args):
    from continuum.profiles import Profiles

    from ..scenes import COMMON

    out = out_path(args.output, (".h5", ".hdf5"), inputs=(args.table,))
    check_flags({"H_y": args.H_y, "f_D": args.f_D}, COMMON["channel"], {"H_y": "--h-y", "f_D": "--f-d"})
    check_flags({"lambda": args.radius_small}, COMMON["suspension"], {"lambda": "--radius-small"})
    attrs = {}
    if args.H_y is not None:
        attrs["H_y"] = args.H_y
    if args.f_D is not None:
        attrs["f_D"] = args.f_D
        if args.H_y is not None:
            attrs["sigma_w"] = args.f_D * args.H_y / 2
    if args.radius_small is not None:
        attrs["radius_small"] = args.radius_small
    prof = Profiles.from_table(args.table, species=args.species, attrs=attrs)
    _check_imported(prof, args)
    prof.save(out)
    print(f"imported {args.table}: {prof.shape[0]} y x {prof.shape[1]} gamma, species "
          f"{', '.join(prof.species)}, fields {', '.join(sorted({n for f in prof.fields.values() for n in f}))}")
    print(f"wrote {out}")
    return 0


def _check_imported(prof, args):
    """An imported table's channel: H_y (from --h-y or the table's attributes line) within the
    [channel] key's bounds, and every y inside [0, H_y] (up to rounding)."""
    from ..scenes import COMMON
    from ..schema import BadValue, fmt

    H = prof.attrs.get("H_y")
    if H is None:
        return
    given = spelled("H_y", "--h-y") if args.H_y is not None else "the table's H_y attribute"
    try:
        H = COMMON["channel"]["H_y"].check(H)
    except BadValue as exc:
        flag = spelled("H_y", "--h-y") if args.H_y is not None else f"{args.table}: attribute H_y ="
        raise UsageError(f"{flag} {fmt(H)}: allowed: {exc}") from None
    for key in ("f_D", "sigma_w"):
        v = prof.attrs.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)):
            raise UsageError(f"{args.table}: attribute {key} = {v!r}: allowed: a finite number")
    tol = 1e-6 * max(1.0, H)
    lo, hi = float(np.min(prof.y)), float(np.max(prof.y))
    if lo < -tol or hi > H + tol:
        raise UsageError(f"{args.table}: y from {lo:g} to {hi:g} leaves the channel of H_y = {H:g} ({given}); "
                         "allowed: y in [0, H_y]")
