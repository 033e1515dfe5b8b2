"""[data] stage: the profiles a scene starts from, manufactured (closed form) or read from a file.

Manufactured data (continuum.manufactured) lives in the paper's channel,
H_y = 40a, with the recovery window y in [5, 35], gamma in [20, 200]: a twin
experiment whose exact sigma22 is known.
"""

from __future__ import annotations

from pathlib import Path

from continuum.manufactured import H_Y, KINDS, manufactured_profiles
from continuum.profiles import Profiles

from ..schema import Key

SCHEMA = {
    "source": Key(str, default="manufactured", choices=("manufactured", "file")),
    "kind": Key(str, default="mono", choices=KINDS, doc="manufactured problem"),
    "ny": Key(int, default=201, lo=4, hi=20001),
    "ngamma": Key(int, default=91, lo=4, hi=20001),
    "noise": Key(float, default=0.0, lo=0, doc="relative Gaussian noise on the flux"),
    "seed": Key(int, default=0, lo=0),
    "path": Key(str, default="", doc="profiles (.h5) or table (.csv/.txt/.dat) when source = \"file\""),
}


def validate(scene):
    d = scene["data"]
    if d["source"] == "manufactured":
        if scene.channel["H_y"] != H_Y:
            raise scene.error("channel", "H_y", scene.channel["H_y"], f"{H_Y:g} for manufactured data")
        want = "monodisperse" if d["kind"] == "mono" else "bidisperse"
        if scene.suspension["kind"] != want:
            raise scene.error("data", "kind", d["kind"], f"a {scene.suspension['kind']} kind "
                              + ("(\"mono\")" if scene.suspension["kind"] == "monodisperse" else "(\"bi\" or \"coupled\")"))
    else:
        if not d["path"]:
            raise scene.error("data", "path", d["path"], "a profiles or table file when source = \"file\"")
        if not _resolve(scene, d["path"]).is_file():
            raise scene.error("data", "path", d["path"], "an existing file")


def _resolve(scene, path):
    p = Path(path)
    return p if p.is_absolute() or p.is_file() else scene.path.parent / p


def load(scene):
    d = scene["data"]
    if d["source"] == "manufactured":
        return manufactured_profiles(d["kind"], ny=d["ny"], ng=d["ngamma"], noise=d["noise"], seed=d["seed"])
    path = _resolve(scene, d["path"])
    if path.suffix in (".h5", ".hdf5"):
        return Profiles.load(path)
    return Profiles.from_table(path)


def run(scene, out, progress=True):
    prof = load(scene)
    prof.attrs["scene"] = scene.text
    prof.save(out)
    return [f"data: {prof.attrs.get('source', scene['data']['source'])} on a {prof.shape[0]} x {prof.shape[1]} "
            f"(y, gamma) grid, species {', '.join(prof.species)}", f"wrote {out}"]
