"""[flux] stage: the wall-normal particle flux from measured volume fraction (Eq. 22) or stress (Eq. 11).

Used by ``suspflow run`` and ``suspflow flux``. From phi the flux is anchored where it is
known (a wall the data reach, or the centreplane of a symmetric channel; never the
window edge), the strain derivative taken by a data-regularised smoother
(continuum.conservation, or the paper's phi^GNN), and U_z(gamma) is a number, a table,
the data's series or the closure's. Writes profiles with ``flux`` and ``phi_smoothed``
per species; the provenance attribute ``flux_source`` says how they were made.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from continuum import closures
from continuum.conservation import ANCHORS, SMOOTHERS, STRAIN_SCALE, STRAIN_VARIABLES, FluxError, flux_from_phi
from continuum.momentum import FILLS
from continuum.profiles import Profiles
from continuum.smoothing import CRITERIA, NoiseModel

from .. import named_model, phi_route
from ..schema import Key, key_of, with_defaults

SCHEMA = {
    "source": Key(str, default="phi", choices=("phi", "sigma22"), doc="Eq. 22 (volume fraction) or Eq. 11 (stress)"),
    "input": Key(str, default="", doc="profiles file; empty: the profiles of the scene's previous stage"),
    "species": Key(list, default=None, item=str, choices=("all", "large", "small"),
                   doc="default: all (monodisperse) or large, small"),
    "smoother": Key(str, default="fe", choices=SMOOTHERS + ("gnn",),
                    doc="fe: y-integral first, penalised spline in ln(1 + gamma), noise-aware GCV; rows: plain "
                        "per-row smoothing spline (baseline); none: exact data; gnn: the paper's phi^GNN"),
    "anchor": Key(str, default="auto", choices=ANCHORS, doc="point of known zero flux (never the window edge)"),
    "symmetric": Key(bool, default=True, doc="the flow is symmetric about the centreplane"),
    "symmetrize": Key(bool, default=None, doc="average phi with its mirror image first (default: when anchored "
                                              "at the centreplane and the window allows it)"),
    "selection": Key(str, default="gcv", choices=CRITERIA, doc="how the smoother's lam is chosen"),
    "lam": Key(float, default=None, lo=0, lo_open=True, doc="fixed smoothing parameter instead of the selection"),
    "strain_variable": Key(str, default="log", choices=STRAIN_VARIABLES, doc="smooth in s = ln(1 + gamma/scale) or gamma"),
    "strain_scale": Key(float, default=STRAIN_SCALE, lo=0, lo_open=True, doc="gamma scale of the log strain variable"),
    "noise": Key(float, default=None, lo=0, lo_open=True, doc="noise rms of phi (default: estimated from the data)"),
    "noise_correlation": Key(float, default=None, lo=0, doc="noise correlation length along gamma, strain units "
                                                           "(default: estimated; 0 white)"),
    "bulk_velocity": Key(float, default="auto", lo=0, lo_open=True, words=("auto",) + phi_route.SERIES_WORDS,
                         path=True, doc="U_z(gamma): auto = the data's series if present, else closure"),
    "flow_rate": Key(float, default=None, lo=0, lo_open=True, words=("data",), path=True,
                     doc="measured flow rate int u_z dy for the closure U_z (default: pressure-driven, f_D)"),
    "fill": Key(str, default="conserve", choices=FILLS, doc="phi in strips the data miss, for the closure U_z"),
    "model": Key(str, default="", doc="balance model scene for 'closure' inputs and Eq. 11's hindrance (its "
                                      "hindrance, alpha, phi_m unless the keys are given); 'calibrated': the "
                                      "[calibrate] stage's; empty: the data's system with closure defaults"),
    "prior": Key(str, default="none", doc="model-regularised route: 'calibrated' or a model scene as prior "
                                          "for phi and its strain derivative; 'none' (data-driven)"),
    "max_bases": Key(int, default=6, lo=1, hi=10, doc="gnn: most bases of phi^GNN (stops at the noise level)"),
    "width0": Key(int, default=20, lo=1, hi=2000, doc="gnn: width of the first basis"),
    "epochs": Key(int, default=300, lo=1, hi=100000, doc="gnn: epochs per basis"),
    "seed": Key(int, default=0, lo=0, doc="gnn: seed"),
    "method": Key(str, default="fe", choices=("fe", "polyfit"), doc="Eq. 11: derivative of sigma22"),
    "degree": Key(int, default=20, lo=1, hi=60, doc="Eq. 11 polyfit degree (paper: 20)"),
    "hindrance": Key(str, default=closures.default_hindrance(closures.MONO),
                     choices=closures.hindrance_names(closures.MONO), doc="Eq. 11 hindrance (monodisperse)"),
    "alpha": key_of(closures.ALPHA_PARAMETER.metadata(doc="Eq. 11 hindrance exponent")),
}

#: Eq. 11 closure keys a named model supplies unless given (None: not given).
CLOSURE_KEYS = ("hindrance", "alpha")
#: Keys that are also ``suspflow flux`` flags (generated from these keys: one default, one bound).
FLAG_KEYS = ("smoother", "anchor", "symmetrize", "selection", "lam", "strain_variable", "strain_scale", "noise",
             "noise_correlation", "fill", "max_bases", "width0", "epochs", "seed", "method", "degree", "hindrance",
             "alpha")


def validate(scene):
    f = scene["flux"]
    base = scene.path
    for key in ("bulk_velocity", "flow_rate"):
        v = f[key]
        if isinstance(v, str) and v not in ("auto", "data", "closure") and not phi_route.resolve_path(base, v).is_file():
            raise scene.error("flux", key, v, "a number, 'data', 'closure' or an existing (gamma, value) table")
    for key in ("model", "prior"):
        v = f[key]
        if v and v not in ("calibrated", "none") and not phi_route.resolve_path(base, v).is_file():
            raise scene.error("flux", key, v, "'calibrated', " + ("'none', " if key == "prior" else "")
                              + "or an existing model scene file")
        if v == "calibrated" and "calibrate" not in scene.stages:
            raise scene.error("flux", key, v, "'calibrated' only with a [calibrate] stage in the scene")
    if f["model"] == "none":
        raise scene.error("flux", "model", "none", "'calibrated', a model scene or empty")
    if f["input"] and not phi_route.resolve_path(base, f["input"]).is_file():
        raise scene.error("flux", "input", f["input"], "an existing profiles file")
    if f["input"]:
        from ._inputs import load_input

        load_input(scene, "flux", "input", f["input"], phi_route.resolve_path(base, f["input"]))
    if not f["input"] and not any(s in scene.stages for s in ("data", "sbm", "particles")):
        raise scene.error("flux", "input", f["input"], "a profiles file, or a [data], [sbm] or [particles] stage before it")
    if f["source"] == "sigma22" and f["smoother"] != "fe":
        raise scene.error("flux", "smoother", f["smoother"], "the default (Eq. 11 uses 'method')")


def _model_path(opts, calibrated=None, base_path=".", key="model"):
    v = opts.get(key) or ""
    if v in ("", "none"):
        return None
    return calibrated if v == "calibrated" else str(phi_route.resolve_path(base_path, v))


def _model(opts, prof, calibrated=None, key="model", base_path="."):
    path = _model_path(opts, calibrated, base_path, key)
    if path is None:
        return None
    if opts.get(key) == "calibrated":
        return phi_route.params_from_scene(path)
    return phi_route.model_params(prof, path)


def closure_parameters(prof, opts, calibrated=None, base_path=".", word="flag"):
    """(values, sources) of Eq. 11's hindrance: the named model's (hindrance, alpha, phi_m, the Eq. 18
    packing) unless the hindrance or alpha key is given (not None), else the defaults."""
    from continuum.sbm import SBMParams

    model = _model(opts, prof, calibrated, base_path=base_path)
    if model is not None:
        values, sources = named_model.model_values(model, _model_path(opts, calibrated, base_path),
                                                   named_model.RECOVERY_KEYS)
    else:
        d = SBMParams(kind="bidisperse" if prof.bidisperse() else "monodisperse")
        values = {k: getattr(d, k) for k in named_model.RECOVERY_KEYS}
        values["alpha"] = SCHEMA["alpha"].default
        if not prof.bidisperse():
            values["hindrance"] = SCHEMA["hindrance"].default
        sources = {k: "default" for k in values}
    return named_model.resolve(values, sources, {k: opts.get(k) for k in CLOSURE_KEYS}, word)


def model_prediction(params, prof, species):
    """phi and flux of the balance model ``params`` on the data's grid, per species."""
    from continuum.sbm import ChannelSBM, SBMNumerics, to_profiles

    solver = ChannelSBM(params, SBMNumerics())
    states, times, _ = solver.integrate(prof.gamma)
    pred = to_profiles(solver, states, times, prof.y, prof.gamma)
    return {s: (pred.field("phi", s), pred.field("flux", s)) for s in species}, pred


def flux_profiles(prof, opts, progress=False, calibrated=None, base_path=".", word="flag", gap_from=None):
    """Flux for every species of ``prof`` by the [flux] options; returns (Profiles, summary lines).

    A named model (opts["model"]) supplies the closure inputs and Eq. 11's hindrance, alpha and
    phi_m; a hindrance or alpha that is not None overrides it (named ``word``: "flag" or "key").
    gap_from: where the data's H_y came from, as a message names it (e.g. the flag as typed;
    default: the data's attribute)."""
    opts = with_defaults(SCHEMA, opts, CLOSURE_KEYS)
    species = list(opts.get("species") or (["large", "small"] if prof.bidisperse() else ["all"]))
    for sp in species:
        if sp not in prof.species:
            raise FluxError(f"species {sp}: allowed: {', '.join(prof.species)}")
    H = prof.attrs.get("H_y")
    if H is None:
        raise FluxError("the data do not record H_y; give --h-y (or import with --h-y)")
    _check_gap(prof, float(H), gap_from or "the data's attribute")
    for key, name in (("bulk_velocity", "bulk velocity"), ("flow_rate", "flow rate")):
        _check_positive_table(opts.get(key), name, base_path)
    t0 = time.perf_counter()
    lines = []
    if opts["source"] == "sigma22":
        return _from_stress(prof, opts, species, closure_parameters(prof, opts, calibrated, base_path, word))
    model = _model(opts, prof, calibrated, base_path=base_path)
    model_path = _model_path(opts, calibrated, base_path)
    phis = None
    spec = opts["bulk_velocity"]
    if spec == "auto":
        spec = "data" if "bulk_velocity" in prof.attrs else "closure"
    if isinstance(spec, str) and spec not in ("data", "closure"):
        spec = str(phi_route.resolve_path(base_path, spec))
    flow = opts.get("flow_rate")
    if isinstance(flow, str) and flow != "data":
        flow = str(phi_route.resolve_path(base_path, flow))
    prior_fields = None
    prior_params = _model(opts, prof, calibrated, key="prior", base_path=base_path)
    if prior_params is not None:
        prior_fields, _ = model_prediction(prior_params, prof, species)
    noise = None
    if opts["noise"] is not None:
        noise = NoiseModel(float(opts["noise"]), float(opts["noise_correlation"] or 0.0), "given")
    selection = opts["lam"] if opts["lam"] is not None else opts["selection"]
    common = dict(H_y=float(H), anchor=opts["anchor"], symmetric=opts["symmetric"], symmetrize=opts["symmetrize"],
                  strain_variable=opts["strain_variable"], strain_scale=opts["strain_scale"])
    # Eq. 22 is linear in U_z: solve with U_z = 1, then scale by the resolved U_z(gamma)
    unit = {sp: _one(prof, sp, 1.0, opts, common, noise, selection, prior_fields, progress) for sp in species}
    msp = (model or phi_route.params_from_profiles(prof)).species if spec == "closure" else species
    if spec == "closure":
        if not all(s in unit for s in msp):
            raise FluxError(f"bulk velocity 'closure' needs phi of species {', '.join(msp)} (flux species "
                            f"{', '.join(species)})")
        phis = np.stack([unit[s].phi for s in msp])
    U, note = phi_route.bulk_velocity(prof, spec, model, flow_rate=flow, fill=opts["fill"],
                                      symmetric=opts["symmetric"], phis=phis)
    U = np.asarray(U, dtype=float)
    if not np.all(np.isfinite(U) & (U > 0)):
        i = int(np.argmin(np.where(np.isfinite(U), U, -np.inf)))
        raise FluxError(f"bulk velocity U_z ({note}) = {U[i]:g} at gamma = {prof.gamma[i]:g}; allowed: U_z > 0 at "
                        "every strain of the data (the mean streamwise velocity)")
    lines.append(f"bulk velocity U_z: {note}; {U[0]:.4g} at gamma = {prof.gamma[0]:g} ... "
                 f"{U[-1]:.4g} at {prof.gamma[-1]:g}")
    used = None
    if spec == "closure":
        p = model or phi_route.params_from_profiles(prof)
        sv, ss = named_model.model_values(p, model_path, named_model.STRESS_KEYS)
        if model is None:
            ss = {k: "default" for k in ss}
        used = named_model.provenance(sv, ss, p.bidisperse, named_model.STRESS_KEYS)
        lines.append(named_model.summary(sv, ss, p.bidisperse, named_model.STRESS_KEYS, "U_z closure")
                     + (f" [model {model_path}]" if model_path else ""))
    elif model_path:
        lines.append(f"model {model_path}: not used (U_z from {note}; no closure input)")
    results = {}
    for sp, r in unit.items():
        base_flux = 0.0 if prior_fields is None else prior_fields[sp][1]
        r.flux = U[None, :] * (r.flux - base_flux) + base_flux
        results[sp] = r
    out = prof
    for sp, r in results.items():
        out = out.with_fields(sp, {"flux": r.flux, "phi_smoothed": r.phi})
    info = {sp: r.info for sp, r in results.items()}
    src = {"equation": "Eq. 22 (phi only)", "species": info, "model": model_path}
    if used is not None:
        src["closure_parameters"] = used
    out.attrs["flux_source"] = json.dumps(src, default=float)
    out.attrs["bulk_velocity"] = [float(u) for u in U]
    for sp, r in results.items():
        i = r.info
        desc = [f"{sp}: {i['route']}, smoother {i['smoother']}", i["anchor_note"] if "anchor_note" in i
                else f"anchor {i['anchor']}", "symmetrized" if i["symmetrized"] else "not symmetrized"]
        if "noise" in i:
            desc.append(i["noise"])
        if "lam" in i:
            desc.append(f"lam {i['lam']:.3g} ({i.get('selection', '')}, {i.get('dof', 0):.1f} dof)")
        if "n_bases" in i:
            desc.append(f"phi^GNN {i['n_bases']} bases ({i['stopped']})")
        lines.append("; ".join(desc))
    lines.append(f"flux from phi in {time.perf_counter() - t0:.1f} s")
    return out, lines


def _check_gap(prof, H, source):
    """The channel H_y (from ``source``: a flag or the data's attribute) holds every y of the data."""
    tol = 1e-6 * max(1.0, H)
    lo, hi = float(np.min(prof.y)), float(np.max(prof.y))
    if lo < -tol or hi > H + tol:
        raise FluxError(f"H_y = {H:g} ({source}) is smaller than the data's extent, y from {lo:g} "
                        f"to {hi:g}; allowed: H_y >= {hi:g} (a channel that holds every y of the data)")


def _check_positive_table(spec, name, base_path):
    """A (gamma, value) table of U_z or the flow rate: every value a finite number > 0."""
    if not isinstance(spec, str) or spec in ("auto", "data", "closure"):
        return
    from continuum.series import SeriesError, read_series

    path = phi_route.resolve_path(base_path, spec)
    try:
        g, v = (np.asarray(a, dtype=float) for a in read_series(str(path), name))
    except SeriesError as exc:
        raise FluxError(str(exc)) from None
    bad = ~(np.isfinite(v) & (v > 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise FluxError(f"{name} table {spec}: {v[i]:g} at gamma = {g[i]:g}; allowed: values > 0 at every strain "
                        f"(a {name} of the pressure-driven flow)")


def _one(prof, sp, U, opts, common, noise, selection, prior_fields, progress):
    prior = None if prior_fields is None else prior_fields[sp]
    phi = prof.field("phi", sp)
    if opts["smoother"] == "gnn":
        from inverse.phi_fit import flux_from_phi_gnn
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return flux_from_phi_gnn(prof.y, prof.gamma, phi, bulk_velocity=U, noise=noise, prior=prior,
                                     max_bases=opts["max_bases"], width0=opts["width0"], epochs=opts["epochs"],
                                     seed=opts["seed"], **common)
        finally:
            torch.set_num_threads(threads)
    return flux_from_phi(prof.y, prof.gamma, phi, bulk_velocity=U, smoother=opts["smoother"],
                         selection=selection, noise=noise, prior=prior, **common)


def _from_stress(prof, opts, species, closure):
    """Eq. 11 per species with the hindrance of ``closure`` = (values, sources), and for bidisperse
    data its Eq. 21 coupling of the other species' stress gradient."""
    from continuum.derivatives import flux_from_stress

    values, sources = closure
    new = {}
    bi = prof.bidisperse() and all(sp in ("large", "small") for sp in species)
    for sp in species:
        phi = prof.field("phi", sp)
        pair = prof.bidisperse() and sp in ("large", "small")
        if not pair and closures.MONO not in closures.hindrance_law(values["hindrance"]).applies:
            values = dict(values, hindrance=closures.default_hindrance(closures.MONO))
            sources = dict(sources, hindrance="default")
        mix = {}
        if pair:
            mix = dict(phi_L=prof.field("phi", "large"), phi_S=prof.field("phi", "small"),
                       lam=prof.radius("small") / prof.radius("large"))
        f = closures.hindrance(values["hindrance"], phi, **mix, **{k: v for k, v in values.items() if k != "hindrance"})
        k = closures.mobility_prefactor(prof.radius(sp)) * f
        kw = dict(method=opts["method"], degree=opts["degree"])
        new[sp] = flux_from_stress(prof.y, prof.field("sigma22", sp), k, **kw)
        other = {"large": "small", "small": "large"}.get(sp) if prof.bidisperse() else None
        key = "eps_ab" if sp == "large" else "eps_ba"
        eps = values[key] if other else 0.0
        if eps:  # Eq. 21: j_a = k_a f_a (d sigma_a/dy + eps_ab d sigma_b/dy)
            if not prof.has("sigma22", other):
                raise FluxError(f"the Eq. 21 coupling {key} = {eps:g} ({sources[key]}) needs {other}/sigma22")
            new[sp] = new[sp] + eps * flux_from_stress(prof.y, prof.field("sigma22", other), k, **kw)
    out = prof
    for sp, j in new.items():
        out = out.with_fields(sp, {"flux": j})
    used = named_model.provenance(values, sources, bi)
    out.attrs["flux_source"] = json.dumps({"equation": f"sigma22 ({opts['method']}, Eq. 11)",
                                           "model": opts.get("model") or None, "closure_parameters": used},
                                          default=float)
    return out, [f"flux from sigma22 (Eq. 11, {opts['method']}) for species {', '.join(species)}",
                 named_model.summary(values, sources, bi, label="hindrance")]


def flux_figure(res, species, path):
    """The flux's figure at ``path``: phi (solid) with its smoothed phi (dashed) and the flux from
    it (Eq. 22), or sigma22 and the flux from it (Eq. 11), at five strains. Returns ``path``."""
    from ..plots import plot_profiles

    species = list(species or (["large", "small"] if res.bidisperse() else ["all"]))
    if all(res.has("phi_smoothed", sp) for sp in species):
        plot_profiles(res, ["phi", "flux"], path, species=species, overlays={"phi": "phi_smoothed"},
                      title="flux from volume fraction (Eq. 22): phi data solid, smoothed dashed")
    else:
        plot_profiles(res, ["sigma22", "flux"], path, species=species, title="flux from sigma22 (Eq. 11)")
    return path


def run(scene, out, progress=True, input_path=None, calibrated=None):
    f = dict(scene["flux"])
    f.update(named_model.unset_defaults(scene, "flux", CLOSURE_KEYS))
    src = phi_route.resolve_path(scene.path, f["input"]) if f["input"] else input_path
    prof = Profiles.load(src)
    res, lines = flux_profiles(prof, f, progress, calibrated=calibrated, base_path=scene.path, word="key")
    res.attrs["scene"] = scene.text
    out = Path(out)
    res.save(out)
    png = flux_figure(res, f["species"], out.with_suffix(".png"))
    return lines + [f"wrote {out} and {png}"]
