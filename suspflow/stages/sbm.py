"""[sbm] stage: the forward suspension balance model (continuum.sbm).

Used by ``suspflow forward SCENE -o OUT.h5`` and ``suspflow run SCENE``. The
physical system comes from [channel] (H_y, f_D) and [suspension] (kind, phi_B,
lambda, beta); every closure parameter can be overridden here. Empty defaults
(phi_m, K_n, hindrance = "auto") take the closure's own values (docs/physics.md section 4).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from continuum import closures
from continuum.memory import sbm_bytes
from continuum.settings import SYSTEM, spec
from continuum.sbm import SBMError, SBMNumerics, SBMParams, ChannelSBM, to_profiles

from ..resources import check_memory
from ..params import key_of, keys
from ..schema import Key

#: The closure keys: every SBMParams field but the system's (from [channel] and [suspension]) and
#: ``extra`` (the parameters of registered closures, ``extra_keys``), in the dataclass's order.
CLOSURE_FIELDS = tuple(n for n in spec(SBMParams) if n not in SYSTEM and n != "extra")
NUMERICS_FIELDS = ("n_y", "order", "domain", "tol", "method")


_KEYS = {
    **keys(SBMParams, CLOSURE_FIELDS, hindrance=dict(default="auto", choices=("auto",) + closures.HINDRANCES,
                                                      doc="hindrance function of the flux; auto: richardson-zaki "
                                                          "(mono), shauly (bi)")),
    "strain": Key(float, default=400.0, lo=0, lo_open=True, doc="final accumulated strain"),
    "strains": Key(list, default=None, item=float, doc="output strains (default: n_strains evenly to strain)"),
    "n_strains": Key(int, default=81, lo=2, hi=100001, doc="output strains from 0 to strain"),
    "ny_out": Key(int, default=201, lo=2, hi=100001, doc="output points across the whole gap"),
    "plot_strains": Key(list, default=None, item=float, doc="strains drawn in the PNG (nearest output strains)"),
    **keys(SBMNumerics, NUMERICS_FIELDS),
}


def extra_keys():
    """{key: Key} of the parameters of registered closures that are no SBMParams field (a hindrance
    registered later: its own coefficients); default None: the closure's own default."""
    return {n: key_of(p.metadata(default=None, none=f"{p.default:g}"))
            for n, p in closures.parameters().items() if n not in SBMParams.__dataclass_fields__}


class _Schema(Mapping):
    """The [sbm] keys, read when used: the fixed ones with ``extra_keys()`` after the closure keys."""

    def _all(self):
        extra = extra_keys()
        if not extra:
            return _KEYS
        out = {}
        for k, v in _KEYS.items():
            out[k] = v
            if k == CLOSURE_FIELDS[-1]:
                out.update(extra)
        return out

    def __getitem__(self, key):
        return self._all()[key]

    def __iter__(self):
        return iter(self._all())

    def __len__(self):
        return len(self._all())


SCHEMA = _Schema()

_SECTION = {"phi_B": "suspension", "lambda": "suspension", "lam": "suspension", "beta": "suspension",
            "kind": "suspension", "H_y": "channel", "f_D": "channel"}


def build(scene):
    """(SBMParams, SBMNumerics, y, gamma) of a validated scene."""
    s, ch, su = scene["sbm"], scene.channel, scene.suspension
    kw = dict(kind=su["kind"], H_y=ch["H_y"], f_D=ch["f_D"], phi_B=su["phi_B"])
    if su["kind"] == "bidisperse":
        kw.update(lam=su["lambda"], beta=su["beta"])
    for key in CLOSURE_FIELDS:
        if key != "hindrance" and s[key] is not None:
            kw[key] = s[key]
    if s["hindrance"] != "auto":
        kw["hindrance"] = s["hindrance"]
    extra = {k: s[k] for k in extra_keys() if s.get(k) is not None}
    params = SBMParams(**kw, extra=tuple(sorted(extra.items())))
    numerics = SBMNumerics(n_y=s["n_y"], order=s["order"], domain=s["domain"], tol=s["tol"], method=s["method"])
    if s["strains"] is not None:
        gamma = np.array(sorted(set(float(g) for g in s["strains"])))
    else:
        gamma = np.linspace(0.0, s["strain"], s["n_strains"])
    y = np.linspace(0.0, ch["H_y"], s["ny_out"])
    return params, numerics, y, gamma


def validate(scene):
    s = scene["sbm"]
    if not scene.channel["walls"]:
        raise scene.error("channel", "walls", False, "true for the [sbm] stage (a wall-bounded channel)")
    if s["strains"] is not None:
        g = s["strains"]
        if len(g) < 2 or min(g) < 0 or len(set(g)) != len(g):
            raise scene.error("sbm", "strains", g, "at least 2 distinct strains >= 0")
    if not scene.bidisperse and (s["eps_ab"] or s["eps_ba"]):
        key = "eps_ab" if s["eps_ab"] else "eps_ba"
        raise scene.error("sbm", key, s[key], "0 for a monodisperse suspension")
    mono = closures.hindrance_names(closures.MONO)
    if not scene.bidisperse and s["hindrance"] not in ("auto",) + mono:
        raise scene.error("sbm", "hindrance", s["hindrance"], f"{' or '.join(mono)} for a monodisperse suspension")
    lo, hi = (min(s["strains"]), max(s["strains"])) if s["strains"] is not None else (0.0, s["strain"])
    if s["plot_strains"] is not None and not all(lo <= g <= hi for g in s["plot_strains"]):
        raise scene.error("sbm", "plot_strains", s["plot_strains"], f"strains in [{lo:g}, {hi:g}] (the output strains)")
    n_out = (len(s["strains"]) if s["strains"] is not None else s["n_strains"])
    n_sp = 2 if scene.bidisperse else 1
    need = sbm_bytes(n_out, s["ny_out"], s["n_y"], s["order"], n_sp)
    check_memory(scene, "sbm", need, f"{n_out} strains x {s['ny_out']} points out, {s['n_y']} elements",
                 "fewer n_strains, ny_out or n_y")
    try:
        params, numerics, _, _ = build(scene)
        params.validate()
        numerics.validate()
    except SBMError as exc:
        if exc.key is None:
            raise scene.error("sbm", "?", None, str(exc)) from None
        key = "lambda" if exc.key == "lam" else exc.key
        raise scene.error(_SECTION.get(exc.key, "sbm"), key, exc.value, exc.allowed) from None


def run(scene, out, progress=True):
    """Run the forward model; write Profiles to ``out`` and a PNG beside it; return summary lines."""
    params, numerics, y, gamma = build(scene)
    t0 = time.perf_counter()
    solver = ChannelSBM(params, numerics)
    states, times, _ = solver.integrate(gamma, progress=progress)
    wall = time.perf_counter() - t0
    prof = to_profiles(solver, states, times, y, gamma)
    prof.attrs["scene"] = scene.text
    out = Path(out)
    prof.save(out)
    png = out.with_suffix(".png")
    from ..plots import plot_profiles

    wanted = scene["sbm"]["plot_strains"]
    if wanted is None:
        wanted = [g for g in (0, 20, 60, 120, 260, 400, 635) if g <= gamma[-1]] + [gamma[-1]]
    species = list(prof.species)
    if params.bidisperse:
        species = ["all", "large", "small"]
    plot_profiles(prof, ["phi", "sigma22", "flux"], png, species=species, strains=wanted,
                  title=f"SBM ({params.closure}, {params.kind}, phi_B = {params.phi_B:g}"
                        + (f", lambda = {params.lam:g}, beta = {params.beta:g}" if params.bidisperse else "") + ")")
    v0 = solver.volumes(solver.initial_state())
    drift = max(float(np.max(np.abs(solver.volumes(x) / v0 - 1.0))) for x in states)
    st = solver.stats
    phi_all = prof.field("phi", "all")
    lines = [
        f"sbm: {params.kind}, {params.closure}, hindrance {params.hindrance}, xi = {params.xi:g}"
        + (f", eps = ({params.eps_ab:g}, {params.eps_ba:g})" if params.bidisperse else ""),
        f"P{numerics.order}, {numerics.n_y} elements per half gap ({numerics.domain}), {numerics.method} tol "
        f"{numerics.tol:g}: {st.steps} steps ({st.rejected} rejected), {st.newton} Newton iterations, {wall:.2f} s",
        f"to strain {gamma[-1]:g} (time {times[-1]:.4g}): bulk velocity U_z = {prof.attrs['bulk_velocity'][-1]:.4f}, "
        f"centreline phi = {phi_all[np.argmin(np.abs(y - params.h)), -1]:.4f}, wall phi = {phi_all[0, -1]:.4f}",
        f"species volume drift (max relative) {drift:.2e}",
        f"wrote {out} and {png}",
    ]
    return lines
