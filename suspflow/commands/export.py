"""`suspflow export`: write profiles as CSV or XDMF."""

from __future__ import annotations
from ._common import load, out_path

NAME = "export"
RANK = 120
HELP = "write profiles as CSV or XDMF"
DESCRIPTION = (
    'Write profiles (.h5) as a CSV table or as XDMF for ParaView. Particle runs: export their '
    'profiles.h5, not the trajectory.')


def add_arguments(s):
    s.add_argument("input", help="profiles (.h5)")
    s.add_argument("-o", "--output", required=True,
                   help="OUT.csv (one header line, a row per species, y, gamma: the fields, then the channel "
                        "attributes H_y, f_D, sigma_w, radii and bulk_velocity as columns; pandas.read_csv and "
                        "spreadsheets open it, `suspflow import` reads it back) or OUT.xdmf (ParaView)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress or notes (this command shows none; its "
                   "summary stays): accepted like every command's -q")


def run(args):

    from continuum.profiles import xdmf_heavy_path

    out = out_path(args.output, (".csv", ".xdmf"), inputs=(args.input,),
                    companions=(xdmf_heavy_path(args.output),) if args.output.lower().endswith(".xdmf") else ())
    prof = load(args.input)
    if out.suffix.lower() == ".csv":
        prof.to_csv(out)
    else:
        prof.to_xdmf(out)
    print(f"wrote {out}")
    return 0
