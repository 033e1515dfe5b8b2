"""[data] stage: the profiles a scene starts from: manufactured, read from a file, or a synthetic measurement.

- ``manufactured`` (continuum.manufactured): closed-form profiles in the paper's channel,
  H_y = 40a, recovery window y in [5, 35], gamma in [20, 200]; a twin experiment whose
  exact sigma22 is known.
- ``file``: profiles (.h5) or a plain table.
- ``sbm``: a synthetic measurement of the forward balance model (the model of the scene
  ``truth``, or the closure defaults for this scene's system) sampled on a uniform or
  Gauss-Legendre grid of ``window``, with sampling noise of rms ``phi_noise`` on phi
  (white in y, correlated along gamma over ``noise_correlation`` strain units), keeping
  only ``fields``. The noise-free model output on the same grid is written beside it
  (``<out>_truth.h5``), so later stages can be judged against it.
"""

from __future__ import annotations

from pathlib import Path

from continuum.manufactured import H_Y, KINDS, manufactured_profiles
from continuum.profiles import FIELDS, Profiles
from continuum.synthetic import GRIDS, noisy_measurement, sbm_measurement

from ..schema import Key
from ._inputs import load_input, scene_file

SCHEMA = {
    "source": Key(str, default="manufactured", choices=("manufactured", "file", "sbm")),
    "kind": Key(str, default="mono", choices=KINDS, doc="manufactured problem"),
    "ny": Key(int, default=201, lo=4, hi=20001),
    "ngamma": Key(int, default=91, lo=4, hi=20001),
    "noise": Key(float, default=0.0, lo=0, doc="manufactured: relative Gaussian noise on the flux"),
    "seed": Key(int, default=0, lo=0),
    "path": Key(str, default="", doc="profiles (.h5) or table (.csv/.txt/.dat) when source = \"file\""),
    "truth": Key(str, default="", doc="sbm: scene whose [sbm] section is the true model (default: closure "
                                      "defaults for this scene's [channel] and [suspension])"),
    "grid": Key(str, default="gauss-legendre", choices=GRIDS, doc="sbm: measurement points"),
    "window": Key(list, default=None, item=float, length=4,
                  doc="sbm: [y0, y1, gamma0, gamma1] of the measurement (default [5, H_y - 5, 1, 200])"),
    "phi_noise": Key(float, default=0.0, lo=0, hi=0.2, doc="sbm: noise rms on phi (absolute)"),
    "noise_correlation": Key(float, default=0.0, lo=0, doc="sbm: correlation length of the noise along gamma"),
    "fields": Key(list, default=["phi"], item=str, choices=tuple(FIELDS),
                  doc="sbm: fields the measurement keeps (the truth file has all)"),
    "truth_tol": Key(float, default=1e-7, lo=1e-12, hi=1e-2, doc="sbm: time tolerance of the true model"),
    "truth_n_y": Key(int, default=256, lo=8, hi=4096, doc="sbm: elements per half gap of the true model"),
}


#: Most points (ny x ngamma) of generated data (manufactured or sbm): about 150 bytes per point
#: at the peak of generating the manufactured fields (0.65 GB at 4e6 points).
MAX_POINTS = 4_000_000


def validate(scene):
    d = scene["data"]
    if d["source"] in ("manufactured", "sbm") and d["ny"] * d["ngamma"] > MAX_POINTS:
        raise scene.error("data", "ny", d["ny"], f"ny x ngamma <= {MAX_POINTS:.3g} (here ngamma = {d['ngamma']}: "
                          f"{d['ny'] * d['ngamma']:.3g} points)")
    if d["source"] == "manufactured":
        if scene.channel["H_y"] != H_Y:
            raise scene.error("channel", "H_y", scene.channel["H_y"], f"{H_Y:g} for manufactured data")
        want = "monodisperse" if d["kind"] == "mono" else "bidisperse"
        if scene.suspension["kind"] != want:
            raise scene.error("data", "kind", d["kind"], f"a {scene.suspension['kind']} kind "
                              + ("(\"mono\")" if scene.suspension["kind"] == "monodisperse" else "(\"bi\" or \"coupled\")"))
    elif d["source"] == "file":
        if not d["path"]:
            raise scene.error("data", "path", d["path"], "a profiles or table file when source = \"file\"")
        if not scene_file(scene, d["path"]).is_file():
            raise scene.error("data", "path", d["path"], "an existing file")
        load_input(scene, "data", "path", d["path"], scene_file(scene, d["path"]))
    else:
        if not scene.channel["walls"]:
            raise scene.error("channel", "walls", False, "true for [data] source = \"sbm\"")
        H = scene.channel["H_y"]
        y0, y1, g0, g1 = _window(scene)
        if not (0 <= y0 < y1 <= H and 0 <= g0 < g1):
            raise scene.error("data", "window", d["window"], f"[y0, y1, gamma0, gamma1] with 0 <= y0 < y1 <= {H:g} "
                              "and 0 <= gamma0 < gamma1")
        if d["truth"] and not scene_file(scene, d["truth"]).is_file():
            raise scene.error("data", "truth", d["truth"], "an existing scene file with an [sbm] section")
        if "phi" not in d["fields"]:
            raise scene.error("data", "fields", d["fields"], "a list that includes \"phi\"")
        _truth_params(scene)


def _window(scene):
    d = scene["data"]
    H = scene.channel["H_y"]
    return tuple(d["window"]) if d["window"] is not None else (5.0, H - 5.0, 1.0, 200.0)


def _truth_params(scene):
    from continuum.sbm import SBMError, SBMParams

    from ..phi_route import RouteError, params_from_scene
    from ..schema import SceneError

    d, ch, su = scene["data"], scene.channel, scene.suspension
    if d["truth"]:
        try:
            p = params_from_scene(scene_file(scene, d["truth"]))
        except (RouteError, SceneError) as exc:
            raise scene.error("data", "truth", d["truth"], f"a usable model scene ({exc})") from None
        if p.kind != su["kind"] or abs(p.H_y - ch["H_y"]) > 1e-12:
            raise scene.error("data", "truth", d["truth"], f"a model of this scene's system ({su['kind']}, "
                              f"H_y = {ch['H_y']:g})")
        return p
    kw = dict(kind=su["kind"], H_y=ch["H_y"], f_D=ch["f_D"], phi_B=su["phi_B"])
    if su["kind"] == "bidisperse":
        kw.update(lam=su["lambda"], beta=su["beta"])
    try:
        return SBMParams(**kw).validate()
    except SBMError as exc:
        raise scene.error("suspension", exc.key or "phi_B", exc.value, exc.allowed or str(exc)) from None


def truth_path(out):
    out = Path(out)
    return out.with_name(out.stem + "_truth" + out.suffix)


def synthetic(scene, progress=False):
    """(measurement, truth) Profiles of a [data] source = "sbm" scene."""
    d = scene["data"]
    truth = sbm_measurement(_truth_params(scene), (d["ny"], d["ngamma"]), _window(scene), d["grid"],
                            d["truth_tol"], d["truth_n_y"], progress)
    meas = noisy_measurement(truth, d["fields"], d["phi_noise"], d["noise_correlation"], d["seed"])
    return meas, truth


def load(scene):
    d = scene["data"]
    if d["source"] == "manufactured":
        return manufactured_profiles(d["kind"], ny=d["ny"], ng=d["ngamma"], noise=d["noise"], seed=d["seed"])
    if d["source"] == "sbm":
        return synthetic(scene)[0]
    path = scene_file(scene, d["path"])
    if path.suffix in (".h5", ".hdf5"):
        return Profiles.load(path)
    return Profiles.from_table(path)


def run(scene, out, progress=True):
    d = scene["data"]
    out = Path(out)
    lines = []
    if d["source"] == "sbm":
        prof, truth = synthetic(scene, progress)
        truth.attrs["scene"] = scene.text
        truth.save(truth_path(out))
        lines.append(f"truth: the forward model, noise free, on the same grid: {truth_path(out)}")
        lines.insert(0, f"data: synthetic measurement of {', '.join(d['fields'])} on a {d['grid']} grid, "
                        f"phi noise rms {d['phi_noise']:g}"
                     + (f" correlated over {d['noise_correlation']:g} strain units" if d["noise_correlation"] else "")
                     + f" (seed {d['seed']})")
    else:
        prof = load(scene)
    prof.attrs["scene"] = scene.text
    prof.save(out)
    return [f"data: {prof.attrs.get('source', d['source'])} on a {prof.shape[0]} x {prof.shape[1]} "
            f"(y, gamma) grid, species {', '.join(prof.species)}"] + lines + [f"wrote {out}"]
