"""`suspflow recover`: recover sigma22 from flux and volume fraction (least squares)."""

from __future__ import annotations

from pathlib import Path

from continuum.files import atomic_path
from continuum.settings import spec

from ..cli_text import alias, spelled
from ..params import add_flags
from ..resources import device_problem
from ._common import UsageError, check_flags, load, out_path, series

NAME = "recover"
RANK = 60
HELP = "recover sigma22 from flux and volume fraction (least squares)"
DESCRIPTION = (
    'Recover the particle normal stress sigma22 from phi and the wall-normal flux by least squares '
    '(finite elements or a Galerkin neural network). Phi-only data: make the flux first with `suspflow '
    'flux IN.h5 --from phi`; without sigma22 data use --boundary-stress closure.')


def add_arguments(s):
    s.add_argument("input", help="profiles (.h5) with phi and flux")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5); its figure is written beside it (.png)")
    s.add_argument("--method", choices=("fe", "gnn"), default="fe", help="least-squares solver: finite elements or Galerkin neural network")
    from continuum.recovery import RecoverySettings
    from inverse.gnn_settings import GNNSettings

    from ..stages.recover import FLAGS, HINDRANCE_AUTO

    add_flags(s, RecoverySettings, spec(RecoverySettings), FLAGS, sep={"mesh": "x"},
              overrides={"hindrance": HINDRANCE_AUTO})
    s.add_argument("--species", help="species to recover, comma-separated (default: all or large,small)")
    s.add_argument("--boundary-stress", help="g(gamma) at y0: a number, a (gamma, g) table, 'data' (the data's "
                   "sigma22, default) or 'closure' (the model's stress on the data's phi)")
    s.add_argument("--model-scene", dest="model", metavar="SCENE",
                   help="balance model scene (e.g. from `suspflow calibrate`): its hindrance, alpha, phi_m and "
                        "coupling for the recovery (a flag overrides one) and its stress for --boundary-stress "
                        "closure (default: closure defaults)")
    alias(s, "--model-scene", "--model")
    s.add_argument("--reference", help="profiles (.h5) to judge the recovered stress against (e.g. a truth file)")
    add_flags(s, GNNSettings, spec(GNNSettings), FLAGS, sep={"quadrature": "x"})
    alias(s, FLAGS["width0"], "--width")
    from ..stages.recover import CLOSURE_FLAGS

    s.set_defaults(**dict.fromkeys(CLOSURE_FLAGS))  # not given: the --model's value, else the default
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def run(args):

    from ..stages.recover import recover_profiles, recovery_figure, report_lines

    bs_table = args.boundary_stress if args.boundary_stress and Path(args.boundary_stress).is_file() else None
    out = out_path(args.output, (".h5", ".hdf5"), inputs=(args.input, args.reference, args.model, bs_table),
                    companions=(Path(args.output).with_suffix(".png"),)
                    + ((Path(args.output).with_suffix(".gnn.pt"),) if args.method == "gnn" else ()))
    prof = load(args.input)
    from ..stages.recover import FE_FIELDS, FLAGS, GNN_FIELDS, SCHEMA

    opts = {k: getattr(args, k) for k in FE_FIELDS + GNN_FIELDS}
    opts.update(method=args.method, boundary_stress=None)
    check_flags(opts, SCHEMA, FLAGS)
    from ..stages.recover import check_recovery_memory

    def too_big(msg):
        raise UsageError(f"recover: {msg}")
    check_recovery_memory(opts, 2 if prof.bidisperse() else 1, too_big)
    if args.species:
        opts["species"] = [s.strip() for s in args.species.split(",")]
    if device_problem(args.device):
        raise UsageError(f"--device {args.device}: {device_problem(args.device)}; allowed: cpu")
    if args.boundary_stress is not None:
        opts["boundary_stress"] = series(args.boundary_stress, "--boundary-stress")
    _check_recover_fields(prof, args, opts)
    opts["model"] = args.model or ""
    if args.model and not Path(args.model).is_file():
        raise UsageError(f"{spelled('model', '--model-scene')} {args.model}: no such scene file")
    reference = None
    if args.reference:
        reference = load(args.reference)
    res, report, sol = recover_profiles(prof, opts, progress=not args.quiet, reference=reference)
    png, bases = out.with_suffix(".png"), out.with_suffix(".gnn.pt")
    with atomic_path(out, png, bases) as (tmp, tmp_png, tmp_bases):   # all of them or none
        res.save(tmp)
        if args.method == "gnn" and hasattr(sol, "save"):
            sol.save(tmp_bases)
        recovery_figure(res, report, tmp_png)
    if bases.exists() and args.method == "gnn" and hasattr(sol, "save"):
        print(f"trained bases: {bases}")
    for line in report_lines(report):
        print(line)
    print(f"wrote {out} and {png}")
    return 0


def _check_recover_fields(prof, args, opts):
    """Data `recover` cannot use, with the command that makes what they lack (stages.recover.input_problem)."""
    from ..stages.recover import input_problem

    problem = input_problem(prof, args.input, opts.get("species"), opts.get("boundary_stress"))
    if problem:
        raise UsageError(problem)
