"""[calibrate] stage: fit the balance model's closure parameters to the data (inverse.calibration).

Used by ``suspflow run`` and ``suspflow calibrate``. Writes a scene (TOML) whose [sbm]
section holds the fitted parameters (each with its standard error), with the fit's report
(values, standard errors and how they were scaled, correlations, warnings for parameters the
data cannot tell apart and for a model that misfits the data) in its comments.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from pathlib import Path

from continuum.files import atomic_write_text
from continuum.sbm import SBMNumerics

from .. import phi_route
from ..schema import Key, fmt, with_defaults
from .sbm import CLOSURE_FIELDS

SCHEMA = {
    "fit": Key(list, default=["alpha", "K_n", "xi", "phi_m"], item=str, doc="parameters to fit"),
    "model": Key(str, default="auto", choices=("auto", "morris-boulay", "boyer", "howard"),
                 doc="auto: the scene's [sbm] closure or the data's kind (howard for bidisperse)"),
    "base": Key(str, default="", doc="scene whose [sbm] gives the start values and the fixed parameters"),
    "input": Key(str, default="", doc="profiles file; empty: the profiles of the scene's previous stage"),
    "fields": Key(list, default=["phi"], item=str, choices=("phi", "flux", "sigma22"), doc="data fitted"),
    "window": Key(list, default=None, item=float, length=4, doc="[y0, y1, gamma0, gamma1] of the data used"),
    "tol": Key(float, default=SBMNumerics.tol, lo=1e-10, hi=1e-2, doc="time tolerance of the model runs"),
    "n_y": Key(int, default=SBMNumerics.n_y, lo=8, hi=4096, doc="elements per half gap of the model runs"),
    "max_runs": Key(int, default=60, lo=2, hi=10000, doc="most model evaluations of the least-squares solver"),
    "degenerate": Key(float, default=0.99, lo=0, hi=1, lo_open=True, hi_open=True,
                      doc="|correlation| above which a pair is reported as not told apart"),
    "noise": Key(float, default=None, lo=0, lo_open=True, doc="noise rms of phi (default: estimated)"),
    "noise_correlation": Key(float, default=None, lo=0, doc="noise correlation along gamma (default: estimated)"),
}

#: Keys that are also ``suspflow calibrate`` flags (generated from these keys); --fit is the fit key.
FLAG_KEYS = ("model", "fields", "window", "tol", "n_y", "max_runs", "degenerate", "noise", "noise_correlation")


def validate(scene):
    c = scene["calibrate"]
    for key in ("base", "input"):
        if c[key] and not phi_route.resolve_path(scene.path, c[key]).is_file():
            raise scene.error("calibrate", key, c[key], "an existing " + ("scene" if key == "base" else "profiles")
                              + " file")
    if c["input"]:
        from ._inputs import load_input

        load_input(scene, "calibrate", "input", c["input"], phi_route.resolve_path(scene.path, c["input"]))
    if not c["input"] and not any(s in scene.stages for s in ("data", "sbm", "particles")):
        raise scene.error("calibrate", "input", c["input"], "a profiles file, or a [data], [sbm] or [particles] stage")
    params = base_params(scene, None)
    from inverse.calibration import CalibrationError, fittable, model_of

    try:
        p = params if c["model"] == "auto" else model_of(c["model"], params)
    except CalibrationError as exc:
        raise scene.error("calibrate", "model", c["model"], str(exc)) from None
    allowed = fittable(p)
    for n in c["fit"]:
        if n not in allowed:
            raise scene.error("calibrate", "fit", c["fit"], f"names from {', '.join(allowed)} ({n!r}: the "
                              f"{p.kind} {p.closure} model has no such parameter)")
    if not c["fit"] or len(set(c["fit"])) != len(c["fit"]):
        raise scene.error("calibrate", "fit", c["fit"], "a non-empty list of distinct parameter names")


def base_params(scene, prof=None):
    """Start values and fixed parameters: the base scene's [sbm], else this scene's system with closure defaults."""
    c = scene["calibrate"]
    if c["base"]:
        return phi_route.params_from_scene(phi_route.resolve_path(scene.path, c["base"]))
    from continuum.sbm import SBMParams

    ch, su = scene.channel, scene.suspension
    kw = dict(kind=su["kind"], H_y=ch["H_y"], f_D=ch["f_D"], phi_B=su["phi_B"])
    if su["kind"] == "bidisperse":
        kw.update(lam=su["lambda"], beta=su["beta"])
    return SBMParams(**kw)


def calibrate_profiles(prof, fit, params, opts, progress=False):
    """Run the calibration; returns the CalibrationResult."""
    from continuum.smoothing import NoiseModel
    from inverse.calibration import calibrate, model_of

    opts = with_defaults(SCHEMA, opts)
    if opts["model"] != "auto":
        params = model_of(opts["model"], params)
    twice = sorted({n for n in fit if list(fit).count(n) > 1})
    if twice:
        from inverse.calibration import CalibrationError, fittable

        raise CalibrationError(f"--fit {','.join(fit)}: {', '.join(twice)} named more than once; allowed: each "
                               f"parameter once, from {', '.join(fittable(params))}")
    noise = None
    if opts["noise"] is not None:
        noise = NoiseModel(float(opts["noise"]), float(opts["noise_correlation"] or 0.0), "given")
    numerics = SBMNumerics(n_y=opts["n_y"], tol=opts["tol"])
    report = None
    if progress:
        import sys

        seen = set()

        def report(info):
            line = f"  chi^2 {info['chi2']:.6g}  " + "  ".join(f"{k} {v:.5g}" for k, v in info["theta"].items())
            if line not in seen:
                seen.add(line)
                print(line, file=sys.stderr)
    return calibrate(prof, fit, params, numerics, window=opts["window"], fields=tuple(opts["fields"]),
                     noise=noise, max_nfev=opts["max_runs"], degenerate=opts["degenerate"],
                     progress=report)


#: The [sbm] closure keys of a fitted scene: the [sbm] stage's (the SBMParams fields).
SBM_KEYS = CLOSURE_FIELDS


def fitted_scene_text(result, data_name, command, strain):
    """A scene with the fitted [sbm] parameters and the fit report as comments."""
    p = result.params
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    lines = [f"# Calibrated balance model ({stamp}): {command}", f"# data: {data_name}"]
    from inverse.calibration import MISFIT

    if result.misfit:
        lines.append(f"# MISFIT: reduced chi^2 {result.chi2_reduced:.3g} > {MISFIT:g}: this model does not describe "
                     "the data to their noise (see the warning below)")
    lines += [f"# {ln}" for ln in result.lines()]
    lines += ["", "[channel]", f"H_y = {fmt(float(p.H_y))}", f"f_D = {fmt(float(p.f_D))}", "",
              "[suspension]", f"kind = {fmt(p.kind)}", f"phi_B = {fmt(float(p.phi_B))}"]
    if p.bidisperse:
        lines += [f"lambda = {fmt(float(p.lam))}", f"beta = {fmt(float(p.beta))}"]
    lines += ["", "[sbm]"]
    errors = dict(zip(result.names, result.std_errors))
    scaled = " (includes the misfit)" if result.misfit else ""
    for key in SBM_KEYS + tuple(k for k, _ in p.extra):  # extra: the parameters of registered closures
        if not p.bidisperse and key in ("phi_mono_c", "packing_c", "eps_ab", "eps_ba"):
            continue
        if p.closure != "boyer" and key in ("mu_1", "mu_2", "I_0"):
            continue
        v = p.value_of(key)
        if isinstance(v, float):
            v = float(v)
            if not math.isfinite(v):
                continue
        note = f"  # fitted, +- {errors[key]:.3g}{scaled}" if key in errors else ""
        lines.append(f"{key} = {fmt(v)}{note}")
    lines.append(f"strain = {fmt(float(strain))}")
    return "\n".join(lines) + "\n"


def run(scene, out, progress=True, input_path=None):
    from continuum.profiles import Profiles

    c = dict(scene["calibrate"])
    src = phi_route.resolve_path(scene.path, c["input"]) if c["input"] else input_path
    prof = Profiles.load(src)
    params = base_params(scene, prof)
    res = calibrate_profiles(prof, c["fit"], params, c, progress)
    out = Path(out)
    atomic_write_text(out, fitted_scene_text(res, str(src), f"[calibrate] of {scene.path}", float(prof.gamma[-1])))
    return res.lines() + [f"wrote {out} (a scene with the fitted [sbm] parameters)"]
