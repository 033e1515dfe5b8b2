"""The ``suspflow`` command: run scenes and the individual solvers.

Every error that bad input can cause is printed as one line,
``suspflow: error: ...``, with exit status 2 and nothing written.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

COMMANDS = ("run", "check", "forward", "simulate", "recover", "flux", "import", "export", "plot")


class UsageError(Exception):
    """Bad command-line use; one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(f"{self.prog}: {message}")


def _floats(text, n=None, name="value"):
    try:
        vals = [float(v) for v in text.replace("x", ",").split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{name} {text!r}: allowed: comma-separated numbers") from None
    if n is not None and len(vals) != n:
        raise UsageError(f"{name} {text!r}: allowed: {n} comma-separated numbers")
    return vals


def _shape(text, name):
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"{name} {text!r}: allowed: NYxNG with positive integers, e.g. 64x32") from None
    if a < 1 or b < 1:
        raise UsageError(f"{name} {text!r}: allowed: positive integers")
    return [a, b]


def _out_path(path, suffixes, name="-o"):
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UsageError(f"{name} {path}: allowed file types: {', '.join(suffixes)}")
    return p


# ---------------------------------------------------------------------- commands
def cmd_check(args):
    from .scenes import load_scene

    scene = load_scene(args.scene)
    print(f"{scene.path}: valid; stages: {', '.join(scene.stages)}")
    return 0


def cmd_run(args):
    from .pipeline import run_scene
    from .scenes import load_scene

    scene = load_scene(args.scene)
    out = Path(args.output) if args.output else Path("out") / scene.name
    t0 = time.perf_counter()
    written = run_scene(scene, out, progress=not args.quiet)
    print(f"done in {time.perf_counter() - t0:.1f} s; results in {out}/")
    for p in written:
        print(f"  {p}")
    return 0


def cmd_forward(args):
    from .pipeline import run_stage
    from .scenes import load_scene

    out = _out_path(args.output, (".h5", ".hdf5"))
    scene = load_scene(args.scene)
    if "sbm" not in scene.stages:
        raise UsageError(f"{scene.path}: has no [sbm] section; `suspflow forward` runs the suspension balance model")
    for line in run_stage(scene, "sbm", out, progress=not args.quiet):
        print(line)
    return 0


def cmd_simulate(args):
    from .pipeline import run_stage
    from .scenes import load_scene

    scene = load_scene(args.scene)
    if "particles" not in scene.stages:
        raise UsageError(f"{scene.path}: has no [particles] section; `suspflow simulate` runs the FCM simulator")
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps {args.steps}: allowed: a positive integer")
    if args.strain is not None and not args.strain > 0:
        raise UsageError(f"--strain {args.strain}: allowed: a positive number")
    for line in run_stage(scene, "particles", Path(args.output), progress=not args.quiet,
                          steps=args.steps, strain=args.strain):
        print(line)
    return 0


def cmd_recover(args):
    from continuum.profiles import Profiles

    from .stages.recover import recover_profiles, report_lines

    out = _out_path(args.output, (".h5", ".hdf5"))
    prof = Profiles.load(args.input)
    opts = {"method": args.method, "order": args.order, "mesh": _shape(args.mesh, "--mesh"), "C": args.C,
            "hindrance": args.hindrance, "alpha": args.alpha, "phi_m": args.phi_m,
            "eps_ab": args.eps_ab, "eps_ba": args.eps_ba, "boundary_stress": args.boundary_stress,
            "n_bases": args.bases, "width0": args.width, "quadrature": _shape(args.quadrature, "--quadrature"),
            "epochs": args.epochs, "seed": args.seed, "device": args.device, "threads": args.threads}
    if args.threads < 1:
        raise UsageError(f"--threads {args.threads}: allowed: a positive integer")
    if not args.C > 0:
        raise UsageError(f"-C {args.C}: allowed: a positive number")
    if args.window:
        opts["window"] = _floats(args.window, 4, "--window")
    if args.species:
        opts["species"] = [s.strip() for s in args.species.split(",")]
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is available here; allowed: cpu")
    res, report, sol = recover_profiles(prof, opts, progress=not args.quiet)
    res.save(out)
    if args.method == "gnn" and hasattr(sol, "save"):
        bases = out.with_suffix(".gnn.pt")
        sol.save(bases)
        print(f"trained bases: {bases}")
    for line in report_lines(report):
        print(line)
    print(f"wrote {out}")
    return 0


def cmd_flux(args):
    from continuum import closures
    from continuum.derivatives import flux_from_phi, flux_from_stress
    from continuum.profiles import Profiles

    out = _out_path(args.output, (".h5", ".hdf5"))
    prof = Profiles.load(args.input)
    species = [s.strip() for s in args.species.split(",")] if args.species else (
        ["large", "small"] if prof.bidisperse() else ["all"])
    new = {}
    for sp in species:
        if args.source == "phi":
            U = args.bulk_velocity if args.bulk_velocity is not None else prof.attrs.get("bulk_velocity")
            if U is None:
                raise UsageError("flux from phi needs the bulk velocity U_z: give --bulk-velocity "
                                 "(the data has no attribute bulk_velocity)")
            H = args.H_y if args.H_y is not None else prof.attrs.get("H_y")
            if H is None:
                raise UsageError("flux from phi needs the channel height: give --H-y")
            new[sp] = {"flux": flux_from_phi(prof.y, prof.gamma, prof.field("phi", sp), U, float(H) / 2)}
        else:
            phi = prof.field("phi", sp)
            if prof.bidisperse() and sp in ("large", "small"):
                lam = prof.radius("small") / prof.radius("large")
                f = closures.hindrance("shauly", phi, phi_L=prof.field("phi", "large"),
                                       phi_S=prof.field("phi", "small"), lam=lam)
            else:
                f = closures.hindrance(args.hindrance, phi, alpha=args.alpha)
            k = closures.mobility_prefactor(prof.radius(sp)) * f
            new[sp] = {"flux": flux_from_stress(prof.y, prof.field("sigma22", sp), k, method=args.method,
                                                degree=args.degree)}
    for sp, fs in new.items():
        if prof.has("flux", sp) and not args.replace:
            raise UsageError(f"{args.input}: already has {sp}/flux; pass --replace to overwrite it")
        prof = prof.with_fields(sp, fs)
    prof.attrs["flux_source"] = f"{args.source} ({args.method if args.source == 'sigma22' else 'Eq. 22'})"
    prof.save(out)
    print(f"flux from {args.source} for species {', '.join(species)}; wrote {out}")
    return 0


def cmd_import(args):
    from continuum.profiles import Profiles

    out = _out_path(args.output, (".h5", ".hdf5"))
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
    prof.save(out)
    print(f"imported {args.table}: {prof.shape[0]} y x {prof.shape[1]} gamma, species "
          f"{', '.join(prof.species)}, fields {', '.join(sorted({n for f in prof.fields.values() for n in f}))}")
    print(f"wrote {out}")
    return 0


def cmd_export(args):
    from continuum.profiles import Profiles

    out = _out_path(args.output, (".csv", ".xdmf"))
    prof = Profiles.load(args.input)
    if out.suffix.lower() == ".csv":
        prof.to_csv(out)
    else:
        prof.to_xdmf(out)
    print(f"wrote {out}")
    return 0


def cmd_plot(args):
    from continuum.profiles import Profiles

    from .plots import plot_profiles

    out = _out_path(args.output, (".png",))
    prof = Profiles.load(args.input)
    fields = [f.strip() for f in args.fields.split(",")]
    species = [s.strip() for s in args.species.split(",")] if args.species else None
    for sp in species or prof.species:
        if sp not in prof.species:
            raise UsageError(f"--species {sp}: allowed: {', '.join(prof.species)}")
    if not any(prof.has(f, sp) for f in fields for sp in (species or prof.species)):
        raise UsageError(f"--fields {args.fields}: none present in {args.input}")
    plot_profiles(prof, fields, out, species=species, strains=args.strains)
    print(f"wrote {out}")
    return 0


# ---------------------------------------------------------------------- parser
def build_parser():
    p = _Parser(prog="suspflow", description="Particle stress development in suspension Poiseuille flows.")
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    s = sub.add_parser("run", help="run every stage a scene names")
    s.add_argument("scene")
    s.add_argument("-o", "--output", help="output folder (default out/<scene name>)")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("check", help="validate a scene without running it")
    s.add_argument("scene")
    s.set_defaults(func=cmd_check)

    s = sub.add_parser("forward", help="suspension balance model of a scene's [sbm] stage")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5)")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(func=cmd_forward)

    s = sub.add_parser("simulate", help="FCM particle simulation of a scene's [particles] stage")
    s.add_argument("scene")
    s.add_argument("-o", "--output", required=True, help="output folder (trajectory, checkpoints)")
    s.add_argument("--steps", type=int, help="stop after this many steps")
    s.add_argument("--strain", type=float, help="stop at this accumulated strain")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("recover", help="recover sigma22 from flux and volume fraction (least squares)")
    s.add_argument("input", help="profiles (.h5) with phi and flux")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5)")
    s.add_argument("--method", choices=("fe", "gnn"), default="fe")
    s.add_argument("--window", help="y0,y1,gamma0,gamma1 (default: data range, y clipped to [5, H_y - 5])")
    s.add_argument("--order", type=int, choices=(1, 2), default=2, help="FE element order (Q1 or Q2)")
    s.add_argument("--mesh", default="64x32", help="FE cells NYxNG (default 64x32)")
    s.add_argument("-C", type=float, default=0.1, help="boundary weight C (default 0.1)")
    s.add_argument("--hindrance", default="auto",
                   choices=("auto", "richardson-zaki", "miller-morris", "shauly", "shauly-total"))
    s.add_argument("--alpha", type=float, default=5.0, help="Richardson-Zaki exponent (default 5)")
    s.add_argument("--phi-m", type=float, default=0.68)
    s.add_argument("--eps-ab", type=float, default=0.0)
    s.add_argument("--eps-ba", type=float, default=0.0)
    s.add_argument("--species", help="species to recover, comma-separated (default: all or large,small)")
    s.add_argument("--boundary-stress", type=float, help="sigma22 at y0 when the data has none")
    s.add_argument("--bases", type=int, default=7, help="GNN: number of basis functions")
    s.add_argument("--width", type=int, default=20, help="GNN: width of the first basis network")
    s.add_argument("--quadrature", default="256x128", help="GNN: Gauss-Legendre points NYxNG")
    s.add_argument("--epochs", type=int, help="GNN: training epochs per basis")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    s.add_argument("--threads", type=int, default=1, help="GNN: torch CPU threads (default 1)")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(func=cmd_recover)

    s = sub.add_parser("flux", help="flux from sigma22 (Eq. 11) or from phi alone (Eq. 22)")
    s.add_argument("input")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--from", dest="source", choices=("phi", "sigma22"), required=True)
    s.add_argument("--method", choices=("fe", "polyfit"), default="fe", help="derivative of sigma22 (Eq. 11)")
    s.add_argument("--degree", type=int, default=20, help="polyfit degree (paper: 20)")
    s.add_argument("--hindrance", choices=("richardson-zaki", "miller-morris"), default="richardson-zaki")
    s.add_argument("--alpha", type=float, default=5.0)
    s.add_argument("--bulk-velocity", type=float, help="U_z for Eq. 22 (default: the data's attribute)")
    s.add_argument("--H-y", dest="H_y", type=float, help="channel gap (default: the data's attribute)")
    s.add_argument("--species")
    s.add_argument("--replace", action="store_true", help="overwrite an existing flux field")
    s.set_defaults(func=cmd_flux)

    s = sub.add_parser("import", help="read a plain table (y, gamma, fields) into profiles")
    s.add_argument("table")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--species", default="all", choices=("all", "large", "small"))
    s.add_argument("--H-y", dest="H_y", type=float, help="channel gap, recorded with the data")
    s.add_argument("--f-D", dest="f_D", type=float, help="driving force, recorded (sigma_w = f_D H_y / 2)")
    s.add_argument("--radius-small", type=float, help="small radius / large radius (bidisperse tables)")
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("export", help="write profiles as CSV or XDMF")
    s.add_argument("input")
    s.add_argument("-o", "--output", required=True, help="OUT.csv or OUT.xdmf")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("plot", help="plot profile fields at several strains")
    s.add_argument("input")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--fields", default="phi,sigma22")
    s.add_argument("--species")
    s.add_argument("--strains", type=int, default=5)
    s.set_defaults(func=cmd_plot)
    return p


def _known_errors():
    from continuum.derivatives import DerivativeError
    from continuum.profiles import ProfilesError
    from continuum.recovery import RecoveryError

    from .schema import SceneError

    errs = [UsageError, SceneError, ProfilesError, RecoveryError, DerivativeError]
    try:
        from continuum.sbm import SBMError  # noqa: F401

        errs.append(SBMError)
    except ImportError:
        pass
    return tuple(errs)


def main(argv=None):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            raise UsageError("suspflow: a command is needed; allowed: " + ", ".join(COMMANDS))
        return args.func(args)
    except _known_errors() as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"suspflow: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("suspflow: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
