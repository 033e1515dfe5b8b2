"""The ``suspflow`` command: run scenes and the individual solvers.

Every error that bad input can cause is printed as one line,
``suspflow: error: ...``, with exit status 2 and nothing written.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from continuum.settings import spec

from .cli_text import DESCRIPTIONS, alias as _alias, cost_lines as _cost_lines, prefaced as _prefaced
from .cli_text import record_spellings as _record_spellings, spelled as _spelled, version_text as _version
from continuum.files import atomic_path

from .params import add_flags, add_key_flags

COMMANDS = ("run", "check", "forward", "simulate", "ensemble", "recover", "flux", "calibrate", "learn", "predict", "import",
            "export", "plot")


class UsageError(Exception):
    """Bad command-line use; one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # main prints "suspflow: error: ", so a subcommand's message starts with the subcommand alone
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        raise UsageError(f"{command}: {message}" if command else message)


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


def _series(text, name, words=("data", "closure")):
    """A number, one of ``words``, or the path of an existing (gamma, value) table."""
    if text is None:
        return None
    try:
        v = float(text)
    except ValueError:
        if text in words:
            return text
        if Path(text).is_file():
            return text
        raise UsageError(f"{name} {text!r}: allowed: a number, {', '.join(words)} or an existing (gamma, value) "
                         "table file") from None
    import math

    if not math.isfinite(v):
        raise UsageError(f"{name} {text!r}: allowed: a finite number")
    return v


def _out_path(path, suffixes, name="-o", inputs=(), companions=()):
    """The output path, checked before any work: an allowed file type, and neither it nor a file
    written beside it (``companions``: e.g. the heavy data of an XDMF file, a figure, trained
    bases) is a folder, unwritable, or one of the command's inputs."""
    from .outputs import check_written

    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UsageError(f"{name} {path}: allowed file types: {', '.join(suffixes)}")
    written = [(p, "the output")] + [(Path(c), "the file written beside it") for c in companions]
    check_written(written, [(src, "") for src in inputs if src], f"{name} {path}")
    return p


def _strains_flag(text, gamma):
    """--strains: a count (1 to 50, spread evenly) or comma-separated strain values inside the data's range."""
    text = str(text).strip()
    if "," not in text:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is not None:
            if not 1 <= n <= 50:
                raise UsageError(f"--strains {text}: allowed: a count from 1 to 50 or strain values g1,g2,...")
            return n
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    lo, hi = float(np.min(gamma)), float(np.max(gamma))
    if not values or len(values) > 50 or not all(np.isfinite(v) and lo <= v <= hi for v in values):
        raise UsageError(f"--strains {text}: allowed: a count from 1 to 50 or strain values in [{lo:g}, {hi:g}]")
    return values


def _check_flags(opts, schema, flags=None):
    """Check command-line values against the stage's scene schema (one set of bounds for both):
    a value out of range is ``--flag value: allowed ...``. ``None`` values mean the default."""
    from .schema import BadValue, fmt

    for key, value in opts.items():
        if value is None or key not in schema:
            continue
        try:
            schema[key].check(value)
        except BadValue as exc:
            flag = _spelled(key, (flags or {}).get(key, "--" + key.replace("_", "-")))
            shown = "x".join(str(v) for v in value) if isinstance(value, list) else fmt(value)
            allowed = str(exc)
            if isinstance(value, float) and not np.isfinite(value) and allowed.startswith("a number"):
                allowed = "a finite number" + allowed[len("a number"):]
            raise UsageError(f"{flag} {shown}: allowed: {allowed}") from None


def _finite_positive(v):
    import math

    return math.isfinite(v) and v > 0


def _check_imported(prof, args):
    """An imported table's channel: H_y (from --h-y or the table's attributes line) within the
    [channel] key's bounds, and every y inside [0, H_y] (up to rounding)."""
    from .scenes import COMMON
    from .schema import BadValue, fmt

    H = prof.attrs.get("H_y")
    if H is None:
        return
    given = _spelled("H_y", "--h-y") if args.H_y is not None else "the table's H_y attribute"
    try:
        H = COMMON["channel"]["H_y"].check(H)
    except BadValue as exc:
        flag = _spelled("H_y", "--h-y") if args.H_y is not None else f"{args.table}: attribute H_y ="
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


def _load(path):
    """Profiles of an input file; the error says what to do with a table or a trajectory."""
    from .stages._inputs import load_profiles

    return load_profiles(path)


# ---------------------------------------------------------------------- commands
def cmd_check(args):
    from .scenes import load_scene

    scene = load_scene(args.scene)
    print(f"{scene.path}: valid; stages: {', '.join(scene.stages)}")
    for line in [] if args.quiet else _cost_lines(scene):
        print(line)
    return 0


def cmd_run(args):
    from .pipeline import check_run_outputs, run_scene
    from .scenes import load_scene

    scene = load_scene(args.scene)
    out = Path(args.output) if args.output else Path("out") / scene.name
    check_run_outputs(scene, out, f"-o {out}" if args.output else f"the output folder {out}")
    t0 = time.perf_counter()
    with _prefaced([] if args.quiet else _cost_lines(scene)):
        written = run_scene(scene, out, progress=not args.quiet)
    print(f"done in {time.perf_counter() - t0:.1f} s; results in {out}/")
    for p in written:
        print(f"  {p}")
    return 0


def cmd_forward(args):
    from .pipeline import run_stage
    from .scenes import load_scene

    out = _out_path(args.output, (".h5", ".hdf5"), inputs=(args.scene,),
                    companions=(Path(args.output).with_suffix(".png"),))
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
    from .stages.particles import SCHEMA

    _check_flags({"strain": args.strain, "seed": args.seed}, SCHEMA)
    if args.seed is not None:
        scene["particles"]["seed"] = args.seed
    # a resumed run's progress bar starts at its checkpoint: the estimate is of a run from the start
    fresh = not (Path(args.output) / "checkpoint.h5").exists()
    # one run, whatever the scene's members: an ensemble's members are simulate processes
    with _prefaced(_cost_lines(scene, steps=args.steps, strain=args.strain, members=1)
                   if fresh and not args.quiet else []):
        lines = run_stage(scene, "particles", Path(args.output), progress=not args.quiet,
                          steps=args.steps, strain=args.strain, single=True)
    for line in lines:
        print(line)
    return 0


def cmd_ensemble(args):
    from .ensemble import run_ensemble
    from .scenes import load_scene

    scene = load_scene(args.scene)
    if "particles" not in scene.stages:
        raise UsageError(f"{scene.path}: has no [particles] section; `suspflow ensemble` runs FCM members")
    from .stages.particles import MAX_MEMBERS

    for flag, val, ok, allowed in (("--members", args.members, lambda v: 2 <= v <= MAX_MEMBERS,
                                    f"an integer from 2 to {MAX_MEMBERS}"),
                                   ("--threads", args.threads, lambda v: 1 <= v <= 256, "an integer from 1 to 256"),
                                   ("--workers", args.workers, lambda v: 1 <= v <= 4096, "an integer from 1 to 4096"),
                                   ("--steps", args.steps, lambda v: v >= 1, "a positive integer"),
                                   ("--strain", args.strain, _finite_positive, "a finite number > 0"),
                                   ("--reseed-at", args.reseed_at, _finite_positive, "a finite strain > 0"),
                                   ("--reseed-length", args.reseed_length, _finite_positive, "a finite strain > 0"),
                                   ("--jiggle", args.jiggle, lambda v: 0 < v < 1, "a displacement in (0, 1) a")):
        if val is not None and not ok(val):
            raise UsageError(f"{flag} {val}: allowed: {allowed}")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise UsageError(f"-o {out}: exists and is not a folder; allowed: a new or existing ensemble folder")
    if args.reseed_from and not (Path(args.reseed_from) / "trajectory.h5").is_file():
        raise UsageError(f"--reseed-from {args.reseed_from}: no trajectory.h5 there; allowed: a run folder")
    if args.reseed_from:
        src, dst = Path(args.reseed_from).resolve(), out.resolve()
        if src == dst or dst in src.parents:
            raise UsageError(f"-o {out}: the ensemble would write into the original run {args.reseed_from} (its "
                             "profiles, member folders); allowed: an output folder that is not the original's nor "
                             "one above it")
    if (args.reseed_from or args.jiggle) and args.reseed_at is None:
        raise UsageError("--reseed-from and --jiggle need --reseed-at")
    if args.connect_timeout is not None and not (_finite_positive(args.connect_timeout) and args.connect_timeout <= 3600):
        raise UsageError(f"--connect-timeout {args.connect_timeout}: allowed: seconds in (0, 3600]")
    path = run_ensemble(scene, out, args.members, scheduler=args.scheduler, workers=args.workers,
                        threads=args.threads, steps=args.steps, strain=args.strain, sequential=args.sequential,
                        reseed_at=args.reseed_at, reseed_from=args.reseed_from, reseed_length=args.reseed_length,
                        jiggle_rms=args.jiggle, connect_timeout=args.connect_timeout, dashboard=args.dashboard,
                        verbose=args.verbose, progress=(lambda m: None) if args.quiet else
                        (lambda m: print(m, flush=True)))
    print(f"wrote {path} (mean and standard error over {args.members} members)")
    return 0


def _check_recover_fields(prof, args, opts):
    """Data `recover` cannot use, with the command that makes what they lack (stages.recover.input_problem)."""
    from .stages.recover import input_problem

    problem = input_problem(prof, args.input, opts.get("species"), opts.get("boundary_stress"))
    if problem:
        raise UsageError(problem)


def cmd_recover(args):

    from .stages.recover import recover_profiles, recovery_figure, report_lines

    bs_table = args.boundary_stress if args.boundary_stress and Path(args.boundary_stress).is_file() else None
    out = _out_path(args.output, (".h5", ".hdf5"), inputs=(args.input, args.reference, args.model, bs_table),
                    companions=(Path(args.output).with_suffix(".png"),)
                    + ((Path(args.output).with_suffix(".gnn.pt"),) if args.method == "gnn" else ()))
    prof = _load(args.input)
    from .stages.recover import FE_FIELDS, FLAGS, GNN_FIELDS, SCHEMA

    opts = {k: getattr(args, k) for k in FE_FIELDS + GNN_FIELDS}
    opts.update(method=args.method, boundary_stress=None)
    _check_flags(opts, SCHEMA, FLAGS)
    from .stages.recover import check_recovery_memory

    def too_big(msg):
        raise UsageError(f"recover: {msg}")
    check_recovery_memory(opts, 2 if prof.bidisperse() else 1, too_big)
    if args.species:
        opts["species"] = [s.strip() for s in args.species.split(",")]
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is available here; allowed: cpu")
    if args.boundary_stress is not None:
        opts["boundary_stress"] = _series(args.boundary_stress, "--boundary-stress")
    _check_recover_fields(prof, args, opts)
    opts["model"] = args.model or ""
    if args.model and not Path(args.model).is_file():
        raise UsageError(f"{_spelled('model', '--model-scene')} {args.model}: no such scene file")
    reference = None
    if args.reference:
        reference = _load(args.reference)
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


def cmd_flux(args):

    from .stages.flux import flux_figure, flux_profiles

    tables = [v for v in (args.bulk_velocity, args.flow_rate) if v and Path(v).is_file()]
    out = _out_path(args.output, (".h5", ".hdf5"),
                    inputs=(args.input, getattr(args, "model", None), getattr(args, "prior", None), *tables),
                    companions=(Path(args.output).with_suffix(".png"),))
    prof = _load(args.input)
    if args.H_y is not None:
        from .scenes import COMMON

        _check_flags({"H_y": args.H_y}, COMMON["channel"], {"H_y": "--h-y"})
        prof.attrs["H_y"] = args.H_y
    for flag, val in ((_spelled("model", "--model-scene"), args.model), ("--prior", args.prior)):
        if val and val not in ("none",) and not Path(val).is_file():
            raise UsageError(f"{flag} {val}: no such scene file")
    from .stages.flux import FLAG_KEYS, SCHEMA

    opts = {k: getattr(args, k) for k in FLAG_KEYS}
    opts.update(source=args.source, symmetric=not args.asymmetric,
                bulk_velocity=_series(args.bulk_velocity, "--bulk-velocity", ("auto", "data", "closure")),
                flow_rate=_series(args.flow_rate, "--flow-rate", ("data",)),
                model=args.model or "", prior=args.prior or "none")
    _check_flags({k: opts[k] for k in FLAG_KEYS + ("bulk_velocity", "flow_rate")}, SCHEMA)
    if args.species:
        opts["species"] = [s.strip() for s in args.species.split(",")]
    species = opts.get("species") or (["large", "small"] if prof.bidisperse() else ["all"])
    for sp in species:
        if prof.has("flux", sp) and not args.replace:
            raise UsageError(f"{args.input}: already has {sp}/flux; pass --replace to overwrite it")
    res, lines = flux_profiles(prof, opts, progress=not args.quiet)
    png = out.with_suffix(".png")
    with atomic_path(out, png) as (tmp, tmp_png):                     # both or neither
        res.save(tmp)
        flux_figure(res, species, tmp_png)
    for line in lines:
        print(line)
    print(f"wrote {out} and {png}")
    return 0


def cmd_calibrate(args):

    from . import phi_route
    from continuum.files import atomic_write_text

    from .stages.calibrate import calibrate_profiles, fitted_scene_text

    out = _out_path(args.output, (".toml",), inputs=(args.input, args.scene))
    prof = _load(args.input)
    if args.scene:
        if not Path(args.scene).is_file():
            raise UsageError(f"--scene {args.scene}: no such scene file")
        if args.phi_B is not None:
            raise UsageError(f"{_spelled('phi_B', '--phi-b')} {args.phi_B:g} with --scene {args.scene}: the scene's "
                             "[suspension] phi_B is the "
                             "system's; allowed: one of the two")
        params = phi_route.params_from_scene(args.scene)
    else:
        over = {}
        if args.phi_B is not None:
            from .scenes import COMMON

            _check_flags({"phi_B": args.phi_B}, COMMON["suspension"], {"phi_B": "--phi-b"})
            over["phi_B"] = args.phi_B
        params = phi_route.params_from_profiles(prof, **over)
    fit = [f.strip() for f in args.fit.split(",") if f.strip()]
    from .stages.calibrate import FLAG_KEYS, SCHEMA

    opts = {k: getattr(args, k) for k in FLAG_KEYS}
    _check_flags(opts, SCHEMA)
    res = calibrate_profiles(prof, fit, params, opts, progress=not args.quiet)
    atomic_write_text(out, fitted_scene_text(res, args.input, " ".join(["suspflow calibrate"] + sys.argv[2:]),
                                      float(prof.gamma[-1])))
    for line in res.lines():
        print(line)
    print(f"wrote {out} (a scene with the fitted [sbm] parameters: suspflow forward {out} -o MODEL.h5)")
    return 0


def cmd_learn(args):
    from .stages.learn import learn

    out = _out_path(args.output, (".pt",), inputs=list(args.data) + list(args.test or []),
                    companions=(Path(args.output).with_suffix(".png"),))
    for p in list(args.data) + list(args.test or []):
        if not Path(p).is_file():
            raise UsageError(f"{p}: no such file")
    opts = {k: getattr(args, k) for k in ("width", "depth", "steps", "lr", "batch", "validate_every", "seed", "n_y",
                                          "dtype", "device", "threads")}
    opts["residual"] = not args.plain
    opts.update(inputs=args.inputs, split=args.split, window=args.window)
    from .stages.learn import SCHEMA, check_learn_memory

    _check_flags({k: opts[k] for k in ("device", "threads")}, SCHEMA)
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is available here; allowed: cpu")

    def too_big(msg):
        raise UsageError(f"learn: {msg}")
    check_learn_memory(opts, too_big)
    _, lines = learn(args.data, opts, args.test or (), progress=not args.quiet, out=out)
    for line in lines:
        print(line)
    return 0


def cmd_predict(args):
    from continuum.profiles import Profiles
    from inverse.mor import MORModel

    out = _out_path(args.output, (".h5", ".hdf5"), inputs=(args.input, args.model))
    if not Path(args.model).is_file():
        raise UsageError(f"{args.model}: no such model file")
    model = MORModel.load(args.model)
    prof = _load(args.input)
    y, gamma, iy, pred = model.predict_profiles(prof, name=args.input)
    ig = np.isin(prof.gamma, gamma)
    fields = {sp: {n: a[np.ix_(iy, ig)] for n, a in fs.items()} for sp, fs in prof.fields.items()}
    lines = []
    for sp, arr in pred.items():
        fields.setdefault(sp, {})["sigma22_predicted"] = arr
        if "sigma22" in fields[sp]:
            e = float(np.sqrt(np.mean((arr - fields[sp]["sigma22"]) ** 2)) / model.sigma_w)
            lines.append(f"{sp}: RMSE against the data's sigma22 {e:.4f} sigma_w")
    from .phi_route import slice_strain_attrs

    attrs = slice_strain_attrs(prof.attrs, prof.gamma.size, ig)
    attrs["prediction"] = {"model": str(args.model), "method": "mor", "species": list(model.species)}
    Profiles(y, gamma, fields, attrs).save(out)
    for line in lines:
        print(line)
    print(f"sigma22_predicted for {', '.join(model.species)} on {y.size} y x {gamma.size} strains; wrote {out}")
    return 0


def cmd_import(args):
    from continuum.profiles import Profiles

    from .scenes import COMMON

    out = _out_path(args.output, (".h5", ".hdf5"), inputs=(args.table,))
    _check_flags({"H_y": args.H_y, "f_D": args.f_D}, COMMON["channel"], {"H_y": "--h-y", "f_D": "--f-d"})
    _check_flags({"lambda": args.radius_small}, COMMON["suspension"], {"lambda": "--radius-small"})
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


def cmd_export(args):

    from continuum.profiles import xdmf_heavy_path

    out = _out_path(args.output, (".csv", ".xdmf"), inputs=(args.input,),
                    companions=(xdmf_heavy_path(args.output),) if args.output.lower().endswith(".xdmf") else ())
    prof = _load(args.input)
    if out.suffix.lower() == ".csv":
        prof.to_csv(out)
    else:
        prof.to_xdmf(out)
    print(f"wrote {out}")
    return 0


def _plot_fields(text):
    """--fields of ``plot``: [(field, reference field or None)] from FIELD or FIELD=REFERENCE_FIELD items."""
    pairs = []
    for item in text.split(","):
        name, eq, ref = (v.strip() for v in item.partition("="))
        if not name or (eq and not ref) or "=" in ref:
            raise UsageError(f"--fields {text}: {item.strip()!r}: allowed: FIELD or FIELD=REFERENCE_FIELD, "
                             "comma-separated")
        pairs.append((name, ref if eq else None))
    return pairs


def cmd_plot(args):

    from .plots import plot_comparison, plot_profiles, same_quantity, split_name

    out = _out_path(args.output, (".png",), inputs=(args.input, args.reference))
    prof = _load(args.input)
    strains = _strains_flag(args.strains, prof.gamma)
    pairs = _plot_fields(args.fields)
    fields = [f for f, _ in pairs]
    species = [s.strip() for s in args.species.split(",")] if args.species else None
    for sp in species or prof.species:
        if sp not in prof.species:
            raise UsageError(f"--species {sp}: allowed: {', '.join(prof.species)}")
    chosen = species or prof.species
    present = sorted({n for sp in chosen for n in prof.fields.get(sp, {})})
    for f in fields:
        if f not in present:
            raise UsageError(f"--fields {args.fields}: {f!r} is not in {args.input}; allowed: fields from "
                             f"{', '.join(present)}")
    if not args.reference and not any(r for _, r in pairs):
        plot_profiles(prof, fields, out, species=species, strains=strains)
        print(f"wrote {out}")
        return 0
    # compared: FIELD with the reference's FIELD, FIELD=OTHER with OTHER (of the input itself without --reference)
    reference = _load(args.reference) if args.reference else prof
    where = f"the reference {args.reference}" if args.reference else args.input
    compared = []
    for f, r in pairs:
        r = r or (f if args.reference else None)
        if r is not None and not same_quantity(f, r):
            raise UsageError(f"--fields {args.fields}: {f}={r} pairs {split_name(f)[0]} with {split_name(r)[0]}; "
                             f"allowed: a reference field of the same quantity (e.g. {split_name(f)[0]})")
        for sp in chosen:
            if r is not None and prof.has(f, sp) and sp not in reference.species:
                raise UsageError(f"--fields {args.fields}: {where} has no species {sp}; allowed: --species from "
                                 f"{', '.join(s for s in reference.species if s in prof.species) or 'none'}")
            if r is not None and prof.has(f, sp) and not reference.has(r, sp):
                have = sorted(reference.fields.get(sp, {}))
                raise UsageError(f"--fields {args.fields}: {r!r} is not in {where}"
                                 + (f" for species {sp}" if len(chosen) > 1 else "")
                                 + f"; allowed: fields from {', '.join(have) or 'none'}")
        compared.append((f, r))
    plot_comparison(prof, reference, compared, out, species=species, strains=strains,
                    labels=(Path(args.input).name, Path(args.reference).name) if args.reference else None)
    print(f"wrote {out}")
    return 0


# ---------------------------------------------------------------------- parser
def _torch_flags(s, what=""):
    """--device, --threads and -q of the commands that train torch networks."""
    s.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help=f"{what}torch device")
    s.add_argument("--threads", type=int, default=1, help=f"{what}torch CPU threads (default 1)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def build_parser():
    from continuum.sbm import SBMNumerics

    p = _Parser(prog="suspflow", description="Particle stress development in suspension Poiseuille flows.",
                epilog="`suspflow COMMAND --help` describes a command; `suspflow check SCENE` validates a scene "
                       "(cases/ holds examples, cases/quickstart.toml runs in seconds).")
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    s = sub.add_parser("run", help="run every stage a scene names")
    s.add_argument("scene", help="scene file (TOML)")
    s.add_argument("-o", "--output", help="output folder (default out/<scene name>)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("check", help="validate a scene without running it")
    s.add_argument("scene", help="scene file (TOML)")
    s.add_argument("-q", "--quiet", action="store_true", help="the verdict only (no cost estimate)")
    s.set_defaults(func=cmd_check)

    s = sub.add_parser("forward", help="suspension balance model of a scene's [sbm] stage")
    s.add_argument("scene", help="scene file (TOML)")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_forward)

    s = sub.add_parser("simulate", help="FCM particle simulation of a scene's [particles] stage")
    s.add_argument("scene", help="scene file (TOML)")
    s.add_argument("-o", "--output", required=True, help="output folder (trajectory, checkpoints)")
    s.add_argument("--steps", type=int, help="stop after this many steps")
    s.add_argument("--strain", type=float, help="stop at this accumulated strain")
    s.add_argument("--seed", type=int, help="seed of the random start (default: the scene's [particles] seed)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("ensemble", help="members of a scene's [particles] stage on Dask, and their averaged profiles")
    s.add_argument("scene", help="scene file (TOML) with [particles]")
    s.add_argument("-o", "--output", required=True, help="output folder (member_k/ and the averaged profiles.h5)")
    s.add_argument("--members", type=int, default=4, help="members, seeds seed .. seed + members - 1 (default 4)")
    s.add_argument("--scheduler", help="Dask scheduler address (default: a LocalCluster on this machine)")
    s.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core, at most members)")
    s.add_argument("--threads", type=int, default=1, help="threads per member (numba, FFTW; default 1)")
    s.add_argument("--sequential", action="store_true", help="no Dask: the members one after another (same result)")
    s.add_argument("--steps", type=int, help="stop every member after this many steps")
    s.add_argument("--strain", type=float, help="stop every member at this accumulated strain")
    s.add_argument("--reseed-at", type=float, help="reseeded members (paper Sec. 2.1): averages at this strain "
                   "G0, each member restarted from the original's snapshot at G0 - --reseed-length after a jiggle")
    s.add_argument("--reseed-from", help="run folder of the original (default: run here into DIR/original)")
    s.add_argument("--reseed-length", type=float, default=10.0, help="strain units each reseeded member runs (default 10)")
    s.add_argument("--jiggle", type=float, help="rms x-y displacement of the jiggle, in a (default 0.0077, the paper's S(0))")
    s.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for --scheduler's answer and "
                   "for its first worker (default 30)")
    s.add_argument("--dashboard", action="store_true", help="the LocalCluster's Dask dashboard, on a free port "
                   "(default: none)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    s.add_argument("-v", "--verbose", action="store_true", help="Dask's own logs and warnings on stderr")
    s.set_defaults(func=cmd_ensemble)

    s = sub.add_parser("recover", help="recover sigma22 from flux and volume fraction (least squares)")
    s.add_argument("input", help="profiles (.h5) with phi and flux")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5); its figure is written beside it (.png)")
    s.add_argument("--method", choices=("fe", "gnn"), default="fe", help="least-squares solver: finite elements or Galerkin neural network")
    from continuum.recovery import RecoverySettings
    from inverse.gnn_settings import GNNSettings

    from .stages.recover import FLAGS, HINDRANCE_AUTO

    add_flags(s, RecoverySettings, spec(RecoverySettings), FLAGS, sep={"mesh": "x"},
              overrides={"hindrance": HINDRANCE_AUTO})
    s.add_argument("--species", help="species to recover, comma-separated (default: all or large,small)")
    s.add_argument("--boundary-stress", help="g(gamma) at y0: a number, a (gamma, g) table, 'data' (the data's "
                   "sigma22, default) or 'closure' (the model's stress on the data's phi)")
    s.add_argument("--model-scene", dest="model", metavar="SCENE",
                   help="balance model scene (e.g. from `suspflow calibrate`): its hindrance, alpha, phi_m and "
                        "coupling for the recovery (a flag overrides one) and its stress for --boundary-stress "
                        "closure (default: closure defaults)")
    _alias(s, "--model-scene", "--model")
    s.add_argument("--reference", help="profiles (.h5) to judge the recovered stress against (e.g. a truth file)")
    add_flags(s, GNNSettings, spec(GNNSettings), FLAGS, sep={"quadrature": "x"})
    _alias(s, FLAGS["width0"], "--width")
    from .stages.recover import CLOSURE_FLAGS

    s.set_defaults(**dict.fromkeys(CLOSURE_FLAGS))  # not given: the --model's value, else the default
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_recover)

    s = sub.add_parser("flux", help="flux from phi alone (Eq. 22) or from sigma22 (Eq. 11)")
    s.add_argument("input", help="profiles (.h5)")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5); its figure is written beside it (.png)")
    s.add_argument("--from", dest="source", choices=("phi", "sigma22"), required=True, help="Eq. 22 from phi, or Eq. 11 from sigma22")
    from .stages import flux as flux_stage

    add_key_flags(s, flux_stage.SCHEMA, flux_stage.FLAG_KEYS, {"width0": "--first-basis-width"})
    _alias(s, "--first-basis-width", "--width0")
    s.add_argument("--asymmetric", action="store_true", help="the flow is not symmetric: no centreplane anchor")
    s.add_argument("--bulk-velocity", default="auto",
                   help="U_z(gamma): a number, a (gamma, U_z) table, 'data' (the data's series), 'closure', or "
                        "'auto' (data if present, else closure)")
    s.add_argument("--flow-rate", help="measured flow rate int u_z dy (number, table or 'data') for the closure U_z")
    s.add_argument("--model-scene", dest="model", metavar="SCENE",
                   help="balance model scene for 'closure' inputs and, --from sigma22, the hindrance "
                        "(its hindrance, alpha, phi_m unless --hindrance/--alpha are given; default: closure defaults)")
    _alias(s, "--model-scene", "--model")
    s.set_defaults(**dict.fromkeys(flux_stage.CLOSURE_KEYS))  # not given: the --model's value, else the default
    s.add_argument("--prior", help="model scene used as prior for phi and d phi/d gamma (model-regularised route)")
    s.add_argument("--h-y", dest="H_y", type=float, metavar="H_Y",
                   help="channel gap H_y (default: the data's attribute)")
    _alias(s, "--h-y", "--H-y")
    s.add_argument("--species", help="species, comma-separated (default: all or large,small)")
    s.add_argument("--replace", action="store_true", help="overwrite an existing flux field")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_flux)

    s = sub.add_parser("calibrate", help="fit the balance model's closure parameters to profiles")
    s.add_argument("input", help="profiles (.h5) with phi (and flux or sigma22 where present)")
    s.add_argument("-o", "--output", required=True, help="fitted scene (.toml)")
    s.add_argument("--fit", required=True, help="parameters, comma-separated, e.g. alpha,K_n,xi,phi_m")
    from .stages import calibrate as calibrate_stage

    s.add_argument("--scene", help="scene whose [sbm] gives start values and fixed parameters")
    s.add_argument("--phi-b", dest="phi_B", type=float, metavar="PHI_B",
                   help="bulk volume fraction phi_B (default: the data's attribute)")
    _alias(s, "--phi-b", "--phi-B")
    add_key_flags(s, calibrate_stage.SCHEMA, calibrate_stage.FLAG_KEYS, {"model": "--closure"})
    _alias(s, "--closure", "--model")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("learn", help="learn the particle stress operator u_z -> sigma22 (MOR-Physics)")
    s.add_argument("method", choices=("mor",), help="operator learning method")
    s.add_argument("data", nargs="+", help="training profiles (.h5) with u_z and sigma22")
    s.add_argument("-o", "--output", required=True, help="model file (.pt)")
    s.add_argument("--test", nargs="+", help="profiles held out entirely (generalisation)")
    from inverse.mor_settings import MORSettings

    add_flags(s, MORSettings, [n for n in spec(MORSettings) if n != "residual"], {"width": "--hidden-width"})
    _alias(s, "--hidden-width", "--width")
    s.add_argument("--plain", action="store_true", help="a plain ELU stack instead of the residual form")
    _torch_flags(s)
    s.set_defaults(func=cmd_learn)

    s = sub.add_parser("predict", help="apply a learned operator to profiles (writes sigma22_predicted)")
    s.add_argument("model", help="model file (.pt) from `suspflow learn`")
    s.add_argument("input", help="profiles (.h5) with u_z")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress or notes (this command shows none; its "
                   "summary stays): accepted like every command's -q")
    s.set_defaults(func=cmd_predict)

    s = sub.add_parser("import", help="read a plain table (y, gamma, fields) into profiles")
    s.add_argument("table", help="CSV or whitespace table with a header line")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5)")
    s.add_argument("--species", default="all", choices=("all", "large", "small"), help="species of a table without a species column")
    s.add_argument("--h-y", dest="H_y", type=float, metavar="H_Y", help="channel gap H_y, recorded with the data")
    s.add_argument("--f-d", dest="f_D", type=float, metavar="F_D",
                   help="driving force f_D, recorded (sigma_w = f_D H_y / 2)")
    _alias(s, "--h-y", "--H-y")
    _alias(s, "--f-d", "--f-D")
    s.add_argument("--radius-small", type=float, help="small radius / large radius (bidisperse tables)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress or notes (this command shows none; its "
                   "summary stays): accepted like every command's -q")
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("export", help="write profiles as CSV or XDMF")
    s.add_argument("input", help="profiles (.h5)")
    s.add_argument("-o", "--output", required=True,
                   help="OUT.csv (one header line, a row per species, y, gamma: the fields, then the channel "
                        "attributes H_y, f_D, sigma_w, radii and bulk_velocity as columns; pandas.read_csv and "
                        "spreadsheets open it, `suspflow import` reads it back) or OUT.xdmf (ParaView)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress or notes (this command shows none; its "
                   "summary stays): accepted like every command's -q")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("plot", help="plot profile fields at several strains")
    s.add_argument("input", help="profiles (.h5)")
    s.add_argument("-o", "--output", required=True, help="figure (.png)")
    s.add_argument("--fields", default="phi,sigma22",
                   help="fields, comma-separated (default phi,sigma22); FIELD=REF compares FIELD (solid) with the "
                        "reference's field REF (dashed) and draws FIELD - REF under it, e.g. "
                        "sigma22_recovered=sigma22 with --reference truth.h5, or "
                        "sigma22_recovered=sigma22_reference within a file that `recover --reference` wrote (no --reference here)")
    s.add_argument("--species", help="species, comma-separated (default: all present)")
    s.add_argument("--strains", default="5", help="strains shown: a count, 1 to 50 (default 5), or values g1,g2,... "
                   "(the nearest strains of the data, labelled with their values)")
    s.add_argument("--reference", help="second profiles file drawn dashed (each FIELD against its FIELD, or REF of "
                   "FIELD=REF), with an error panel per field")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress or notes (this command shows none; its "
                   "summary stays): accepted like every command's -q")
    s.set_defaults(func=cmd_plot)
    for name, parser in sub.choices.items():
        parser.description = DESCRIPTIONS.get(name, parser.description)
    return p


def _known_errors():
    from continuum.derivatives import DerivativeError
    from continuum.profiles import ProfilesError
    from continuum.recovery import RecoveryError

    from .schema import SceneError

    from continuum.conservation import FluxError
    from continuum.momentum import ClosureError
    from continuum.series import SeriesError
    from continuum.smoothing import SmoothingError

    from .phi_route import RouteError

    try:
        from inverse.mor_settings import MORError

        errs_mor = [MORError]
    except ImportError:
        errs_mor = []
    from .ensemble import EnsembleError
    from .outputs import OutputPathError

    errs = errs_mor + [EnsembleError, OutputPathError, UsageError, SceneError, ProfilesError, RecoveryError, DerivativeError, FluxError, ClosureError,
            SeriesError, SmoothingError, RouteError]
    try:
        from inverse.calibration import CalibrationError

        errs.append(CalibrationError)
    except ImportError:
        pass
    try:
        from continuum.sbm import SBMError, SBMSolveError

        errs += [SBMError, SBMSolveError]
    except ImportError:
        pass
    try:
        from particles.dynamics import GuardError
        from particles.errors import RunError

        errs += [GuardError, RunError]
    except ImportError:
        pass
    return tuple(errs)


class _HeldWarnings:
    """Numerical warnings (RuntimeWarning: numpy's overflow, invalid value, ...) held back while a
    command runs: printed when it succeeds, dropped when it ends in its one-line error (which
    then says what was wrong). Other warnings (e.g. solver convergence) are printed at once."""

    def __enter__(self):
        import warnings

        self.held = []
        self._orig = warnings.showwarning

        def hold(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, RuntimeWarning):
                self.held.append((message, category, filename, lineno, file, line))
            else:
                self._orig(message, category, filename, lineno, file, line)
        warnings.showwarning = hold
        return self

    def __exit__(self, *exc):
        import warnings

        warnings.showwarning = self._orig
        return False

    def release(self):
        for w in self.held:
            self._orig(*w)
        self.held = []


def main(argv=None):
    import contextlib
    import signal

    with contextlib.suppress(AttributeError, ValueError):  # past a file-size limit a write fails with EFBIG
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)          # instead of killing the process (main thread only)
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        # nothing asked: the help is the answer (exit 0, like --help); no input was bad
        parser.print_help()
        return 0
    held = _HeldWarnings()
    try:
        with held:
            _record_spellings(parser, argv)
            args = parser.parse_args(argv)
            if not getattr(args, "func", None):
                raise UsageError("a command is needed; allowed: " + ", ".join(COMMANDS))
            code = args.func(args)
        held.release()
        return code
    except _known_errors() as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"suspflow: error: {msg}", file=sys.stderr)
        return 2
    except MemoryError:  # a size the estimates let through (e.g. other processes hold the memory)
        from .resources import machine_memory

        print(f"suspflow: error: ran out of memory (this machine has {machine_memory() / 2**30:.3g} GiB); allowed: "
              "smaller sizes (mesh, quadrature, grid, network)", file=sys.stderr)
        return 2
    except OSError as exc:  # a path the system refuses (missing folder, a file in the way, permissions, disk full)
        import errno

        from continuum.files import room_message

        if exc.errno in (errno.ENOSPC, errno.EFBIG):
            print(f"suspflow: error: {room_message(exc.errno, exc.filename)}", file=sys.stderr)
            return 2
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"suspflow: error: {where}{exc.strerror or exc}; allowed: a writable path whose folders exist or "
              "can be made", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("suspflow: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
