"""`suspflow flux`: flux from phi alone (Eq. 22) or from sigma22 (Eq. 11)."""

from __future__ import annotations

from pathlib import Path

from continuum.files import atomic_path

from ..cli_text import alias, spelled
from ..params import add_key_flags
from ._common import UsageError, check_flags, load, out_path, series

NAME = "flux"
RANK = 70
HELP = "flux from phi alone (Eq. 22) or from sigma22 (Eq. 11)"
DESCRIPTION = (
    'Add the wall-normal particle flux to profiles: from phi alone (mass conservation, Eq. 22) or from '
    'sigma22 (Eq. 11). The output feeds `suspflow recover`.')


def add_arguments(s):
    s.add_argument("input", help="profiles (.h5)")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5); its figure is written beside it (.png)")
    s.add_argument("--from", dest="source", choices=("phi", "sigma22"), required=True, help="Eq. 22 from phi, or Eq. 11 from sigma22")
    from ..stages import flux as flux_stage

    add_key_flags(s, flux_stage.SCHEMA, flux_stage.FLAG_KEYS, {"width0": "--first-basis-width"})
    alias(s, "--first-basis-width", "--width0")
    s.add_argument("--asymmetric", action="store_true", help="the flow is not symmetric: no centreplane anchor")
    s.add_argument("--bulk-velocity", default="auto",
                   help="U_z(gamma): a number, a (gamma, U_z) table, 'data' (the data's series), 'closure', or "
                        "'auto' (data if present, else closure)")
    s.add_argument("--flow-rate", help="measured flow rate int u_z dy (number, table or 'data') for the closure U_z")
    s.add_argument("--model-scene", dest="model", metavar="SCENE",
                   help="balance model scene for 'closure' inputs and, --from sigma22, the hindrance "
                        "(its hindrance, alpha, phi_m unless --hindrance/--alpha are given; default: closure defaults)")
    alias(s, "--model-scene", "--model")
    s.set_defaults(**dict.fromkeys(flux_stage.CLOSURE_KEYS))  # not given: the --model's value, else the default
    s.add_argument("--prior", help="model scene used as prior for phi and d phi/d gamma (model-regularised route)")
    s.add_argument("--h-y", dest="H_y", type=float, metavar="H_Y",
                   help="channel gap H_y (default: the data's attribute)")
    alias(s, "--h-y", "--H-y")
    s.add_argument("--species", help="species, comma-separated (default: all or large,small)")
    s.add_argument("--replace", action="store_true", help="overwrite an existing flux field")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def run(args):

    from ..stages.flux import flux_figure, flux_profiles

    tables = [v for v in (args.bulk_velocity, args.flow_rate) if v and Path(v).is_file()]
    out = out_path(args.output, (".h5", ".hdf5"),
                    inputs=(args.input, getattr(args, "model", None), getattr(args, "prior", None), *tables),
                    companions=(Path(args.output).with_suffix(".png"),))
    prof = load(args.input)
    if args.H_y is not None:
        from ..scenes import COMMON

        check_flags({"H_y": args.H_y}, COMMON["channel"], {"H_y": "--h-y"})
        prof.attrs["H_y"] = args.H_y
    for flag, val in ((spelled("model", "--model-scene"), args.model), ("--prior", args.prior)):
        if val and val not in ("none",) and not Path(val).is_file():
            raise UsageError(f"{flag} {val}: no such scene file")
    from ..stages.flux import FLAG_KEYS, SCHEMA

    opts = {k: getattr(args, k) for k in FLAG_KEYS}
    opts.update(source=args.source, symmetric=not args.asymmetric,
                bulk_velocity=series(args.bulk_velocity, "--bulk-velocity", ("auto", "data", "closure")),
                flow_rate=series(args.flow_rate, "--flow-rate", ("data",)),
                model=args.model or "", prior=args.prior or "none")
    check_flags({k: opts[k] for k in FLAG_KEYS + ("bulk_velocity", "flow_rate")}, SCHEMA)
    if args.species:
        opts["species"] = [s.strip() for s in args.species.split(",")]
    species = opts.get("species") or (["large", "small"] if prof.bidisperse() else ["all"])
    for sp in species:
        if prof.has("flux", sp) and not args.replace:
            raise UsageError(f"{args.input}: already has {sp}/flux; pass --replace to overwrite it")
    res, lines = flux_profiles(prof, opts, progress=not args.quiet,
                               gap_from=spelled("H_y", "--h-y") if args.H_y is not None else None)
    png = out.with_suffix(".png")
    with atomic_path(out, png) as (tmp, tmp_png):                     # both or neither
        res.save(tmp)
        flux_figure(res, species, tmp_png)
    for line in lines:
        print(line)
    print(f"wrote {out} and {png}")
    return 0
