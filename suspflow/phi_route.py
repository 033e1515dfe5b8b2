"""The inputs of the phi-only route that scenes and commands share.

- the balance model behind ``closure`` inputs and priors: a scene file ([channel],
  [suspension], [sbm]), or the data's own system with the closure defaults;
- the bulk velocity U_z(gamma) for Eq. 22: a number, a (gamma, value) table, ``data``
  (the data's series attribute bulk_velocity) or ``closure`` (mixture momentum balance
  on the data's phi, optionally rescaled to a measured flow rate);
- the boundary stress g(gamma) at y0 for the recovery: a number, a table, ``data``
  (the data's sigma22 at y0) or ``closure`` (the model's Sigma_22 at y0 on the data's
  smoothed phi).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from continuum.momentum import ClosureError, closure_flow, closure_stress
from continuum.profiles import ProfilesError
from continuum.sbm import SBMError, SBMParams
from continuum.series import SeriesError, series_on

SERIES_WORDS = ("data", "closure")
STRAIN_SERIES_ATTRS = ("bulk_velocity", "centreline_velocity", "gdot_nl", "time", "volumes", "flow_rate")


class RouteError(ValueError):
    """An input of the phi-only route that cannot be made; one-line message."""


def params_from_profiles(prof, **overrides):
    """SBMParams of the data's system (H_y, f_D, phi_B, kind, lambda, beta from its attributes)."""
    a = prof.attrs
    kw = {}
    for key in ("H_y", "f_D", "phi_B"):
        if key in a:
            kw[key] = float(a[key])
    if prof.bidisperse():
        kw["kind"] = "bidisperse"
        if "radius_small" in a:
            kw["lam"] = float(a["radius_small"])
        if "beta" in a:
            kw["beta"] = float(a["beta"])
    # the model that made the data (if any) is not assumed: closure defaults unless a scene says otherwise
    kw.update({k: v for k, v in overrides.items() if v is not None})
    if "H_y" not in kw:
        raise RouteError("the data do not record the channel height H_y; give it (import --h-y, or a model scene)")
    try:
        return SBMParams(**kw).validate()
    except SBMError as exc:
        raise RouteError(str(exc)) from None


def params_from_scene(path):
    """SBMParams of a scene file's [channel], [suspension] and [sbm] sections."""
    from .scenes import load_scene
    from .stages import sbm as sbm_stage

    scene = load_scene(path)
    if "sbm" not in scene.stages:
        raise RouteError(f"{path}: model scene has no [sbm] section (the balance model's parameters)")
    params, _, _, _ = sbm_stage.build(scene)
    return params


def model_params(prof, model=None):
    """The model for closure inputs: a scene path, or None for the data's system with closure defaults."""
    if model:
        p = params_from_scene(model)
        if p.bidisperse != prof.bidisperse():
            raise RouteError(f"model {model}: a {p.kind} model for {'bidisperse' if prof.bidisperse() else 'monodisperse'} data")
        return p
    return params_from_profiles(prof)


def species_phis(prof, species, field="auto"):
    """(ns, ny, ng) volume fractions of the model's species ('all' or 'large', 'small')."""
    name = field
    if field == "auto":
        name = "phi_smoothed" if all(prof.has("phi_smoothed", s) for s in species) else "phi"
    return np.stack([prof.field(name, s) for s in species])


def bulk_velocity(prof, spec, params=None, flow_rate=None, fill="conserve", symmetric=True, phis=None):
    """U_z on the data's strains and a note saying where it came from."""
    g = prof.gamma
    try:
        if spec == "data":
            if "bulk_velocity" not in prof.attrs:
                raise RouteError("bulk velocity 'data': the data have no bulk_velocity series; allowed: a number, "
                                 "a (gamma, U_z) table or 'closure'")
            return series_on(prof.attrs["bulk_velocity"], g, "bulk velocity", data_gamma=g), "the data's series"
        if spec == "closure":
            params = params or params_from_profiles(prof)
            sp = params.species
            if phis is None:
                phis = species_phis(prof, sp)
            Q = None
            note_q = ""
            if flow_rate is not None:
                Q = flow_rate_series(prof, flow_rate)
                note_q = f", flow rate {flow_rate if not isinstance(flow_rate, (list, tuple, np.ndarray)) else 'series'}"
            r = closure_flow(params, prof.y, phis, fill=fill, symmetric=symmetric, flow_rate=Q)
            return r["U_z"], f"closure ({params.closure}, {r['note']}{note_q})"
        return series_on(spec, g, "bulk velocity"), (f"U_z = {spec:g}" if not isinstance(spec, str)
                                                    else f"table {spec}")
    except (SeriesError, ClosureError, ProfilesError) as exc:
        raise RouteError(str(exc)) from None


def flow_rate_series(prof, spec):
    if spec == "data":
        if "flow_rate" not in prof.attrs:
            raise RouteError("flow rate 'data': the data have no flow_rate series")
        return series_on(prof.attrs["flow_rate"], prof.gamma, "flow rate", data_gamma=prof.gamma)
    return series_on(spec, prof.gamma, "flow rate")


def boundary_stress(prof, spec, y0, species, params=None, symmetric=True, fill="conserve"):
    """g at y = y0 per species on the data's strains, (ns, ng), or None for the data's sigma22; and a note."""
    if spec is None or spec == "data":
        if not all(prof.has("sigma22", s) for s in species):
            raise RouteError("boundary stress 'data': the data have no sigma22; allowed: a number, a (gamma, g) "
                             "table or 'closure' (the model's stress at y0 on the data's phi)")
        return None, "the data's sigma22 at y0"
    try:
        if spec == "closure":
            params = params or params_from_profiles(prof)
            msp = params.species
            phis = species_phis(prof, msp)
            flow = closure_flow(params, prof.y, phis, fill=fill, symmetric=symmetric)
            from scipy.interpolate import CubicSpline

            at_y0 = CubicSpline(prof.y, phis, axis=1)(np.array([y0]))   # (ns, 1, ng)
            S = closure_stress(params, [y0], at_y0, flow["gdot_nl"])[:, 0, :]
            if params.bidisperse:
                idx = {"large": 0, "small": 1}
                rows = [S.sum(axis=0) if s == "all" else S[idx[s]] for s in species]
            else:
                rows = [S[0] for _ in species]
            return np.stack(rows), f"closure ({params.closure}, Sigma_22 at y0 = {y0:g}; {flow['note']})"
        vals = series_on(spec, prof.gamma, "boundary stress")
        return np.stack([vals] * len(species)), (f"g = {spec:g}" if not isinstance(spec, str) else f"table {spec}")
    except (SeriesError, ClosureError, ProfilesError) as exc:
        raise RouteError(str(exc)) from None


def slice_strain_attrs(attrs, n_gamma, mask):
    """Attributes that are series over the strains, cut to the strains kept by ``mask``."""
    out = dict(attrs)
    for key in STRAIN_SERIES_ATTRS:
        val = out.get(key)
        if isinstance(val, (list, tuple, np.ndarray)) and len(val) == n_gamma:
            out[key] = [v for v, m in zip(val, mask) if m]
    return out


def resolve_path(base, path):
    """A path as written in a scene: absolute, relative to the working folder, or to the scene's folder."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return Path(base).parent / p
