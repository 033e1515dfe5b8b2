"""[recover] stage: least-squares stress recovery from flux and volume fraction.

Used by ``suspflow run`` (a scene's [recover] section) and ``suspflow recover``.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

from continuum import closures
from continuum.profiles import Profiles, ProfilesError
from continuum.recovery import RecoverySettings, RecoveryProblem, default_window, recover_fe, rmse, window_problem
from continuum.settings import spec
from inverse.gnn_settings import GNNSettings
from inverse.quadrature import VALIDATION_SHAPE

from .. import named_model, phi_route
from ..params import keys
from ..resources import check_device
from ..schema import Key, with_defaults

#: Keys that are fields of continuum.recovery.RecoverySettings and inverse.gnn_settings.GNNSettings.
FE_FIELDS = tuple(spec(RecoverySettings))
GNN_FIELDS = tuple(spec(GNNSettings))
#: Scene spellings of settings fields that differ in the command line (flags) only.
FLAGS = {"n_bases": "--bases", "width0": "--first-basis-width", "C": "-C"}
#: Closure keys a named model supplies unless given (None: not given).
CLOSURE_FLAGS = ("hindrance", "alpha", "phi_m", "eps_ab", "eps_ba")
HINDRANCE_AUTO = dict(default="auto", choices=("auto",) + closures.HINDRANCES,
                      doc="hindrance function f(phi) of the flux; auto: richardson-zaki (mono), shauly (bi)")

SCHEMA = {
    "method": Key(str, default="fe", choices=("fe", "gnn"), doc="least-squares solver: finite elements or GNN"),
    "input": Key(str, default="", doc="profiles file; empty: the profiles of the scene's previous stage"),
    **keys(RecoverySettings, hindrance=HINDRANCE_AUTO),
    "boundary_stress": Key(float, default=None, words=("data", "closure"), path=True,
                           doc="g(gamma) at y0: default the data's sigma22 ('data'); 'closure': the model's "
                               "Sigma_22 at y0 on the data's phi; a number; or a (gamma, g) table"),
    "model": Key(str, default="", doc="balance model scene whose closure parameters (hindrance, alpha, phi_m, "
                                      "eps; a key given here overrides one) the recovery uses and whose stress "
                                      "gives boundary_stress = 'closure'; 'calibrated': the [calibrate] stage's; "
                                      "empty: closure defaults"),
    "reference": Key(str, default="", doc="profiles to judge the recovery against ('truth': the [data] stage's "
                                          "noise-free truth; empty: the data's own sigma22 when present)"),
    **keys(GNNSettings),
    "compare": Key(bool, default=False, doc="also solve with the other method (fe <-> gnn) and report the difference"),
}


_D = RecoverySettings()
_G = GNNSettings()

def memory_estimate(opts, ns=1):
    """(bytes, what) a recovery with these [recover] options would need at least (continuum.memory,
    inverse.memory)."""
    from continuum.memory import fe_recovery_bytes
    from inverse.memory import gnn_bytes

    opts = with_defaults(SCHEMA, opts, CLOSURE_FLAGS)
    if opts["method"] == "gnn":
        qy, qg = opts["quadrature"]
        pts = qy * qg + VALIDATION_SHAPE[0] * VALIDATION_SHAPE[1]
        need, w = gnn_bytes(pts, int(opts["width0"]), int(opts["n_bases"]), ns)
        return need, f"{qy} x {qg} quadrature points, widest basis {w}"
    my, mg = opts["mesh"]
    k = int(opts["order"])
    need, dofs = fe_recovery_bytes((my, mg), k, ns)
    return need, f"{dofs:.3g} unknowns (Q{k} on {my} x {mg})"


def check_recovery_memory(opts, ns, fail):
    """Call ``fail(message)`` when the recovery would not fit in this machine's memory."""
    from ..resources import memory_problem

    problem = memory_problem(*memory_estimate(opts, ns), "a coarser mesh or quadrature, fewer bases or a narrower first basis")
    if problem:
        fail(problem)


def validate(scene):
    r = scene["recover"]
    check_device(scene, "recover", r["device"])
    if r["eps_ab"] * r["eps_ba"] == 1.0:
        raise scene.error("recover", "eps_ba", r["eps_ba"], "eps_ab * eps_ba != 1 (the coupled problem is singular)")
    if (r["eps_ab"] or r["eps_ba"]) and not scene.bidisperse:
        raise scene.error("recover", "eps_ab", r["eps_ab"], "0 for a monodisperse suspension")
    if r["window"] is not None:
        y0, y1, g0, g1 = r["window"]
        if not (y1 > y0 and g1 > g0):
            raise scene.error("recover", "window", r["window"], "[y0, y1, gamma0, gamma1] with y1 > y0, gamma1 > gamma0")
    if r["input"] and not phi_route.resolve_path(scene.path, r["input"]).is_file():
        raise scene.error("recover", "input", r["input"], "an existing profiles file")
    bs = r["boundary_stress"]
    if isinstance(bs, str) and bs not in ("data", "closure") and not phi_route.resolve_path(scene.path, bs).is_file():
        raise scene.error("recover", "boundary_stress", bs, "a number, 'data', 'closure' or an existing (gamma, g) table")
    if r["model"] and r["model"] != "calibrated" and not phi_route.resolve_path(scene.path, r["model"]).is_file():
        raise scene.error("recover", "model", r["model"], "'calibrated' or an existing model scene file")
    if r["model"] == "calibrated" and "calibrate" not in scene.stages:
        raise scene.error("recover", "model", r["model"], "'calibrated' only with a [calibrate] stage in the scene")
    ref = r["reference"]
    if ref == "truth" and not ("data" in scene.stages and scene["data"]["source"] == "sbm"):
        raise scene.error("recover", "reference", ref, "'truth' only after a [data] stage with source = \"sbm\"")
    if ref and ref != "truth" and not phi_route.resolve_path(scene.path, ref).is_file():
        raise scene.error("recover", "reference", ref, "'truth' or an existing profiles file")
    if not r["input"] and not any(s in scene.stages for s in ("data", "sbm", "particles")):
        raise scene.error("recover", "input", r["input"], "a profiles file, or a [data], [sbm] or [particles] stage before it")
    from ._inputs import input_grid, load_input

    if ref and ref != "truth":
        load_input(scene, "recover", "reference", ref, phi_route.resolve_path(scene.path, ref))
    grid = input_grid(scene, "recover")  # reads the input file: a file that is not profiles fails here
    if r["window"] is not None:
        H = scene.channel["H_y"]
        y0, y1, g0, g1 = r["window"]
        if y0 < 0 or y1 > H or g0 < 0:
            raise scene.error("recover", "window", r["window"], f"[y0, y1, gamma0, gamma1] with 0 <= y0 < y1 <= "
                              f"H_y = {H:g} and 0 <= gamma0 < gamma1")
        why = window_problem(r["window"], *grid) if grid is not None else None
        if why:
            from ..schema import SceneError, fmt

            raise SceneError(f"{scene.path}: [recover] window = {fmt(r['window'])}: {why}")
    from ..schema import SceneError

    def fail(msg):
        raise SceneError(f"{scene.path}: [recover] {msg}")
    check_recovery_memory(r, 2 if scene.bidisperse else 1, fail)


def closure_parameters(profiles, opts, species, calibrated=None, base_path=".", word="flag"):
    """(values, sources, model SBMParams or None, model path or None) of the recovery's closure
    parameters (named_model.RECOVERY_KEYS): the named model's (opts["model"]: a scene file, or
    "calibrated" for the ``calibrated`` scene), overridden by the CLOSURE_FLAGS in ``opts`` that are
    not None (source ``word``), else the defaults."""
    m = opts.get("model") or ""
    model = path = None
    if m:
        path = calibrated if m == "calibrated" else str(phi_route.resolve_path(base_path, m))
        model = (phi_route.params_from_scene(path) if m == "calibrated" else phi_route.model_params(profiles, path))
        values, sources = named_model.model_values(model, path, named_model.RECOVERY_KEYS)
    else:
        values = {"hindrance": None, "alpha": _D.alpha, "phi_m": _D.phi_m, "eps_ab": _D.eps_ab,
                  "eps_ba": _D.eps_ba, "phi_mono_c": closures.PHI_MONO_C, "packing_c": closures.PACKING_C}
        sources = {k: "default" for k in values}
    values, sources = named_model.resolve(values, sources, {k: opts.get(k) for k in CLOSURE_FLAGS}, word)
    if values["hindrance"] is None:
        values["hindrance"] = closures.default_hindrance(closures.BI if len(species) == 2 else closures.MONO)
    return values, sources, model, path


def _stress_model(profiles, opts, model, model_path, word):
    """SBMParams of boundary_stress = 'closure' (the named model, else the data's system with closure
    defaults, with the given closure keys applied) and (provenance, summary line) of its stress."""
    from dataclasses import replace

    given = {k: opts.get(k) for k in CLOSURE_FLAGS}
    base = model or phi_route.params_from_profiles(profiles)
    values, sources = named_model.model_values(base, model_path, named_model.STRESS_KEYS)
    if model is None:
        sources = dict.fromkeys(sources, "default")
    values, sources = named_model.resolve(values, sources, given, word)
    bi = base.bidisperse
    return replace(base, **named_model.overrides(given)), (
        named_model.provenance(values, sources, bi, named_model.STRESS_KEYS),
        named_model.summary(values, sources, bi, named_model.STRESS_KEYS, "boundary stress closure"))


def recover_profiles(profiles, opts, progress=False, calibrated=None, reference=None, base_path=".", word="flag"):
    """Recover sigma22 on ``profiles``; returns (output Profiles, report dict, solution).

    opts: the [recover] keys (SCHEMA) plus optional "species"; a closure key (CLOSURE_FLAGS)
    that is None or absent comes from the named model (opts["model"]) or the default.
    calibrated: the path of a calibrated model scene (for model = "calibrated"); reference:
    Profiles to judge the recovered stress against (else the data's own sigma22). word: how
    the report names a given closure key ("flag" or "key").
    """
    opts = with_defaults(SCHEMA, opts, CLOSURE_FLAGS)
    species = opts.get("species")
    window = opts.get("window")
    sp_list = tuple(species or (("large", "small") if profiles.bidisperse() else ("all",)))
    values, sources, model, model_path = closure_parameters(profiles, opts, sp_list, calibrated, base_path, word)
    bs = opts.get("boundary_stress")
    bs_note = "the data's sigma22 at y0" if bs is None else None
    stress_params = stress_provenance = None
    if isinstance(bs, str):
        y0 = (window or default_window(profiles))[0]
        if bs == "closure":
            stress_params, stress_provenance = _stress_model(profiles, opts, model, model_path, word)
        spec = bs if bs in ("data", "closure") else str(phi_route.resolve_path(base_path, bs))
        bs, bs_note = phi_route.boundary_stress(profiles, spec, y0, sp_list, params=stress_params)
    elif bs is not None:
        bs_note = f"g = {bs:g}"
    problem = RecoveryProblem.from_profiles(
        profiles, species=species, window=window, hindrance=values["hindrance"],
        alpha=values["alpha"], phi_m=values["phi_m"], coupling=(values["eps_ab"], values["eps_ba"]),
        packing=(values["phi_mono_c"], values["packing_c"]), C=opts["C"],
        parameters=dict(model.extra) if model is not None else None,
        boundary_stress=bs, phi_field=opts["phi_field"])
    bi = len(problem.species) == 2
    report = {"method": opts["method"], "species": list(problem.species),
              "window": list(problem.window), "hindrance": problem.meta["hindrance"],
              "boundary_stress": bs_note, "phi_field": problem.meta["phi_field"],
              "model": str(model_path) if model_path else None,
              "closure_parameters": named_model.provenance(values, sources, bi),
              "closure_summary": named_model.summary(values, sources, bi)}
    if stress_provenance is not None:
        report["boundary_stress_parameters"], report["boundary_stress_summary"] = stress_provenance
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if opts["method"] == "gnn":
            sol = _recover_gnn(problem, opts, progress)
            report["estimates"] = [float(e) for e in sol.estimates]
            report["n_bases"] = len(sol.estimates)
            report["gnn_stopped"] = sol.report.get("stopped")
            report["rel_energy_errors"] = [float(b["rel_energy_error"]) for b in sol.report.get("bases", [])]
            report["tol"] = float(opts["tol"])
        else:
            sol = recover_fe(problem, shape=tuple(opts["mesh"]), order=opts["order"])
            report["timings"] = sol.timings
            report["dofs"] = int(sol.ndofs)
    report["warnings"] = [str(w.message) for w in caught]
    report["wall_time"] = time.perf_counter() - t0

    y0, y1, g0, g1 = problem.window
    eps = 1e-9 * max(1.0, abs(y1), abs(g1))
    ym = (profiles.y >= y0 - eps) & (profiles.y <= y1 + eps)
    gm = (profiles.gamma >= g0 - eps) & (profiles.gamma <= g1 + eps)
    if ym.sum() < 2 or gm.sum() < 2:
        from continuum.recovery import RecoveryError

        raise RecoveryError("the recovery window holds fewer than 2 data points in y or gamma")
    y, gamma = profiles.y[ym], profiles.gamma[gm]
    Y, G = np.meshgrid(y, gamma, indexing="ij")
    S = sol.evaluate(Y, G)
    J = sol.implied_flux(Y, G) if hasattr(sol, "implied_flux") else sol.flux(problem, Y, G)
    fields = {sp: {n: a[np.ix_(ym, gm)] for n, a in fs.items()} for sp, fs in profiles.fields.items()}
    sw = profiles.attrs.get("sigma_w") or (reference.attrs.get("sigma_w") if reference is not None else None)
    for i, sp in enumerate(problem.species):
        fields[sp]["sigma22_recovered"] = S[i]
        fields[sp]["flux_recovered"] = J[i]
        true_s, true_j, against = fields[sp].get("sigma22"), fields[sp]["flux"], "data"
        if reference is not None:
            true_s = _on(reference, "sigma22", sp, y, gamma)
            true_j = _on(reference, "flux", sp, y, gamma)
            fields[sp]["sigma22_reference"] = true_s
            fields[sp]["flux_reference"] = true_j
            against = "reference"
        if true_s is not None:
            e = rmse(S[i], true_s)
            report[f"rmse_sigma22_{sp}"] = e
            if sw:
                report[f"rmse_sigma22_scaled_{sp}"] = e / float(sw)
                wrong = (S[i] >= 0) & (true_s < -0.05 * float(sw))
                report[f"sign_errors_{sp}"] = int(wrong.sum())
            ref = np.sqrt(np.mean(true_s ** 2))
            report[f"rel_rms_sigma22_{sp}"] = e / ref if ref > 0 else float("nan")
        report[f"rmse_flux_{sp}"] = rmse(J[i], true_j)
        report["judged_against"] = against
    attrs = phi_route.slice_strain_attrs(profiles.attrs, profiles.gamma.size, gm)
    attrs["recovery"] = {k: v for k, v in report.items() if not isinstance(v, float) or np.isfinite(v)}
    out = Profiles(y, gamma, fields, attrs)
    return out, report, sol


def _on(prof, name, sp, y, gamma):
    """Field ``name`` of species ``sp`` of ``prof`` at the grid (y, gamma) (interpolated unless the grids agree)."""
    from continuum.recovery import GridInterpolant, RecoveryError

    if not prof.has(name, sp):
        raise RecoveryError(f"the reference has no {sp}/{name}")
    arr = prof.field(name, sp)
    iy = np.searchsorted(prof.y, y)
    ig = np.searchsorted(prof.gamma, gamma)
    if (np.all(iy < prof.y.size) and np.all(ig < prof.gamma.size)
            and np.allclose(prof.y[np.minimum(iy, prof.y.size - 1)], y, rtol=0, atol=1e-9)
            and np.allclose(prof.gamma[np.minimum(ig, prof.gamma.size - 1)], gamma, rtol=0, atol=1e-9)):
        return arr[np.ix_(iy, ig)]
    if y[0] < prof.y[0] - 1e-9 or y[-1] > prof.y[-1] + 1e-9 or gamma[0] < prof.gamma[0] - 1e-9 \
            or gamma[-1] > prof.gamma[-1] + 1e-9:
        raise RecoveryError("the reference does not cover the recovery window")
    Y, G = np.meshgrid(y, gamma, indexing="ij")
    return GridInterpolant(prof.y, prof.gamma, arr)(Y, G)


def projected_seconds(done, widths):
    """Seconds the bases after ``done`` [(width, seconds), ...] are projected to take: the time per
    basis grows as width^p, p from the last two finished bases (clamped to [1, 2]); the first basis
    carries warm-up, so a projection needs two. None when fewer than two are done or none remain."""
    import math

    if len(done) < 2 or len(done) >= len(widths):
        return None
    (w0, t0), (w1, t1) = done[-2], done[-1]
    p = math.log(t1 / t0) / math.log(w1 / w0) if len(done) >= 3 and t0 > 0 and t1 > 0 and w1 != w0 else 1.5
    p = min(max(p, 1.0), 2.0)
    return sum(t1 * (w / w1) ** p for w in widths[len(done):])


def _recover_gnn(problem, opts, progress):
    from inverse.gnn import recover_gnn

    opts = with_defaults(SCHEMA, opts, CLOSURE_FLAGS)
    kw = {k: opts[k] for k in ("n_bases", "width0", "epochs", "tol", "seed", "device")}
    kw["quadrature"] = tuple(opts["quadrature"])
    if kw["epochs"] is None:
        kw["epochs"] = _G.epochs
    widths = [kw["width0"] * 2 ** i for i in range(kw["n_bases"])]
    done = []
    if progress:
        print(f"GNN: up to {kw['n_bases']} bases (widths {', '.join(map(str, widths))}), {kw['epochs']} epochs each "
              f"on {kw['quadrature'][0]} x {kw['quadrature'][1]} points; stops when the relative energy error "
              f"meets tol = {kw['tol']:g}" + ("" if kw["tol"] > 0 else " (0: the full schedule)"), file=sys.stderr)

    bar = None
    if progress:
        from continuum.progress import progress_bar

        bar = progress_bar(kw["n_bases"], log_interval=0.0, desc="GNN bases", unit="basis",
                           leave=not sys.stderr.isatty())  # off a terminal: one line per basis

    def step(info):
        done.append((info["width"], info["seconds"]))
        if bar is not None:
            bar.set_postfix_str(f"width {info['width']}, relative energy error {info['rel_energy_error']:.3g}")
            bar.update(1)
        rest = projected_seconds(done, widths)
        if progress and rest is not None and len(done) == 2:
            when = f"{rest:.0f} s" if rest < 120 else f"{rest / 60:.1f} min"
            line = (f"GNN: bases 3-{len(widths)} projected at about {when} on this machine "
                    "(less if tol is met first)")
            (bar.write(line, file=sys.stderr) if bar is not None else print(line, file=sys.stderr))

    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(int(opts.get("threads") or 1))
    sol = None
    try:
        sol = recover_gnn(problem, progress=step, **kw)
        return sol
    finally:
        torch.set_num_threads(threads)
        if bar is not None:
            from continuum.progress import finish

            st = (sol.report.get("stopped") or {}) if sol is not None else {}
            finish(bar, f"met tol = {kw['tol']:g} after {st['bases']} of {st['of']} bases" if st.get("early") else "")


def report_lines(report):
    lines = [f"method: {report['method']}  species: {', '.join(report['species'])}  "
             f"window: y in [{report['window'][0]:g}, {report['window'][1]:g}], "
             f"gamma in [{report['window'][2]:g}, {report['window'][3]:g}]  hindrance: {report['hindrance']}"]
    if report.get("boundary_stress"):
        lines.append(f"boundary stress: {report['boundary_stress']}; k from {report.get('phi_field', 'phi')}")
    if report.get("closure_summary"):
        lines.append(report["closure_summary"] + (f" [model {report['model']}]" if report.get("model") else ""))
    if report.get("boundary_stress_summary"):
        lines.append(report["boundary_stress_summary"])
    if report.get("judged_against") == "reference":
        lines.append("errors against the reference (truth) file")
    for key, val in report.items():
        if key.startswith(("rmse_", "rel_rms_")):
            lines.append(f"{key}: {val:.4g}")
        if key.startswith("sign_errors_"):
            lines.append(f"{key}: {val} points recovered >= 0 where the truth is below -0.05 sigma_w")
    if "timings" in report:
        t = report["timings"]
        lines.append(f"dofs: {report['dofs']}  assemble: {t['assemble']:.3f} s  solve: {t['solve']:.3f} s")
    if "estimates" in report:
        if report.get("rel_energy_errors"):
            lines.append("per-basis relative energy errors (what tol is compared with): "
                         + ", ".join(f"{e:.3g}" for e in report["rel_energy_errors"]))
        lines.append("per-basis error estimates (absolute, of the next basis, Eq. 23): "
                     + ", ".join(f"{e:.3g}" for e in report["estimates"]))
        st = report.get("gnn_stopped")
        if st:
            lines.append(f"GNN: {_gnn_stop(report)}")
    for w in report.get("warnings", []):
        lines.append(f"warning: {w}")
    return lines


def compare_lines(res, report, sol, o_report, o_sol):
    """FE versus GNN on the same data: their difference is a measured error of the less accurate one."""
    Y, G = np.meshgrid(res.y, res.gamma, indexing="ij")
    a, b = sol.evaluate(Y, G), o_sol.evaluate(Y, G)
    rel = np.linalg.norm(a - b) / np.linalg.norm(b)
    ta, tb = report["wall_time"], o_report["wall_time"]
    names = (report["method"].upper(), o_report["method"].upper())
    lines = [f"{names[0]} vs {names[1]}: relative difference in sigma22 {rel:.3g} "
             f"(max {np.abs(a - b).max():.3g}); time {names[0]} {ta:.2f} s, {names[1]} {tb:.2f} s, "
             f"ratio {ta / tb:.3g}"]
    for rep in (report, o_report):
        for key, val in rep.items():
            if key.startswith("rel_rms_sigma22"):
                lines.append(f"  {rep['method']}: {key} = {val:.3g}")
        if rep.get("gnn_stopped"):
            lines.append(f"  gnn: {_gnn_stop(rep)}")
    return lines


def recovery_figure(res, report, path):
    """The recovery's figure at ``path``: recovered sigma22 and its implied flux (solid) against the
    reference file's (or else the data's own) sigma22 and flux (dashed), each with the panel
    recovered - reference under it (stresses in sigma_w). Returns ``path``."""
    from ..plots import plot_comparison

    species = list(report["species"])
    against = "reference" if report.get("judged_against") == "reference" else "data"
    suffix = "_reference" if against == "reference" else ""
    pairs = [(f"{q}_recovered", f"{q}{suffix}" if all(res.has(f"{q}{suffix}", sp) for sp in species) else None)
             for q in ("sigma22", "flux")]
    plot_comparison(res, res, pairs, path, species=species, labels=("recovered", against),
                    title=f"stress recovery ({report['method']}): recovered solid, {against} dashed")
    return path


def _gnn_stop(report):
    """'relative energy error 3.98e-05 after 1 of 3 bases (met tol = 0.001)': the quantity tol is compared with."""
    st = report["gnn_stopped"]
    tol = report.get("tol")
    if st["early"]:
        why = f"met tol = {tol:g}" if tol is not None else "met tol"
    else:
        why = "the full schedule" + (f"; tol = {tol:g}" + (" not met" if tol > 0 else ": every basis")
                                     if tol is not None else "")
    return f"relative energy error {st['rel_energy_error']:.3g} after {st['bases']} of {st['of']} bases ({why})"


def input_problem(prof, path, species=None, boundary_stress=None, word="flag"):
    """Why `recover` cannot use these data, with what makes what they lack, or None: flux from phi
    alone (`suspflow flux --from phi`), and the boundary stress from the closure where there is no
    sigma22. ``word``: "flag" names command-line flags, "key" the [recover] keys."""
    default = ["large", "small"] if prof.bidisperse() else ["all"]
    species = [sp for sp in (species or default) if sp in prof.species]
    have = ", ".join(sorted({n for sp in prof.species for n in prof.fields.get(sp, {})})) or "none"
    for sp in species:
        if not prof.has("flux", sp) and prof.has("phi", sp):
            out = Path(path).with_name(Path(path).stem + "_flux.h5")
            return (f"{path}: has phi but no flux ({sp}; fields: {have}); allowed: profiles with phi and flux: make "
                    f"the flux from phi first, `suspflow flux {path} --from phi -o {out}`"
                    + (", then recover that file" if word == "flag" else
                       " (or a [flux] stage with source = 'phi' before [recover])"))
    bs = boundary_stress
    if bs in (None, "data") and species and not all(prof.has("sigma22", sp) for sp in species):
        if word == "flag":
            what = "--boundary-stress data" if bs == "data" else "the default --boundary-stress data"
            alt = "--boundary-stress closure (the balance model's stress at y0 on the data's phi; --model-scene SCENE"
        else:
            what = "[recover] boundary_stress = 'data'" if bs == "data" else "the default [recover] boundary_stress"
            alt = "boundary_stress = 'closure' (the balance model's stress at y0 on the data's phi; model = SCENE"
        return (f"{path}: has no sigma22 for {what} (fields: {have}); allowed: {alt} for a calibrated model), a "
                "number or a (gamma, g) table")
    return None


def run(scene, out, progress=True, input_path=None, calibrated=None, truth=None):
    """Run the [recover] stage; ``out`` is the output .h5 path. Returns summary lines."""
    r = dict(scene["recover"])
    r.update(named_model.unset_defaults(scene, "recover", CLOSURE_FLAGS))
    src = r["input"] or input_path
    if r["input"] and not Path(src).is_file():
        src = scene.path.parent / r["input"]
    profiles = Profiles.load(src)
    problem = input_problem(profiles, src, r.get("species"), r.get("boundary_stress"), word="key")
    if problem:
        raise ProfilesError(problem)
    reference = None
    if r["reference"] == "truth":
        reference = Profiles.load(truth)
    elif r["reference"]:
        reference = Profiles.load(phi_route.resolve_path(scene.path, r["reference"]))
    kw = dict(calibrated=calibrated, reference=reference, base_path=scene.path, word="key")
    res, report, sol = recover_profiles(profiles, r, progress, **kw)
    out = Path(out)
    res.save(out)
    png = recovery_figure(res, report, out.with_suffix(".png"))
    lines = report_lines(report)
    if r["compare"]:
        other = "fe" if r["method"] == "gnn" else "gnn"
        _, o_report, o_sol = recover_profiles(profiles, {**r, "method": other}, progress, **kw)
        lines += compare_lines(res, report, sol, o_report, o_sol)
    lines.append(f"wrote {out} and {png}")
    return lines
