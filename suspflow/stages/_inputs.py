"""Checks of a stage's input data made by ``validate`` (so by ``suspflow check`` and before ``run``
writes anything): an input file must be readable profiles (the loader's own validation), and a
window must lie in the channel and in the data the stage will get
(continuum.recovery.window_problem, the recovery's own rule)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from continuum import h5format

#: Stages that leave profiles for the stages after them, and whose grid is the one they were given.
_PASS_ON = ("flux",)


TABLE_SUFFIXES = (".csv", ".txt", ".dat", ".tsv", ".tab")


def profiles_hint(path, message=""):
    """What to do with a file that is not profiles (.h5): a table is read in with ``suspflow import``;
    an FCM trajectory or checkpoint has its profiles in the run's profiles.h5. "" when nothing fits.
    ``message``: the loader's error (the HDF5 file is only opened again when its root could be read)."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(512)
    except OSError:
        return ""
    if h5format.superblock_version(path) is None:           # no HDF5 signature where the format puts one
        text = b"\0" not in head and (head.strip()[:1].isalpha() or head.startswith(b"#") or b"," in head)
        if path.suffix.lower() in TABLE_SUFFIXES or text:
            return (f"it is a table, not profiles (.h5); allowed: profiles (.h5): read the table in with "
                    f"`suspflow import {path} -o {path.with_suffix('.h5').name}`")
        return ""
    if "not a suspflow profiles file" not in message:
        return ""
    try:
        import h5py

        with h5py.File(path, "r") as f:
            if "h5md" in f:
                kind = "an FCM trajectory (H5MD)"
            elif "positions" in f and "step" in f.attrs:
                kind = "an FCM checkpoint"
            else:
                return ""
    except Exception:
        return ""
    prof = path.parent / "profiles.h5"
    where = f"{prof}, the run's averaged profiles" if prof.is_file() else \
        "the run's profiles.h5 (`suspflow simulate` writes it beside the trajectory)"
    return f"it is {kind}; allowed: profiles (.h5): use {where}"


def scene_file(scene, path):
    """A file a scene names: absolute, in the working folder if it is there, else in the scene's folder."""
    p = Path(path)
    return p if p.is_absolute() or p.is_file() else scene.path.parent / p


def load_profiles(path):
    """Profiles.load, whose one-line error says what to do with a table or a trajectory."""
    from continuum.profiles import Profiles, ProfilesError

    try:
        return Profiles.load(path)
    except ProfilesError as exc:
        hint = profiles_hint(path, str(exc))
        if hint:
            raise ProfilesError(f"{exc}: {hint}") from None
        raise


def load_input(scene, section, key, value, path):
    """Profiles of an input file named by ``[section] key = value``, or the scene's one-line error."""
    from continuum.profiles import Profiles, ProfilesError

    path = Path(path)
    try:
        if path.suffix.lower() in (".h5", ".hdf5") or section != "data":
            return Profiles.load(path)
        return Profiles.from_table(path)
    except ProfilesError as exc:
        what = "a profiles (.h5) or table file" if section == "data" else "a suspflow profiles (.h5) file"
        hint = profiles_hint(path, str(exc)) if section != "data" else ""
        if hint.startswith("it is a table"):
            hint = f"it is a table: name it in a [data] section (source = \"file\") or read it in with " \
                   f"`suspflow import {path} -o {path.with_suffix('.h5').name}`"
        raise scene.error(section, key, value, f"{what} that can be read ({exc})" + (f"; {hint}" if hint else "")) \
            from None


def input_grid(scene, stage):
    """(y, gamma) of the profiles ``stage`` will read, when known before any work; else None."""
    from ..phi_route import resolve_path

    sec = scene[stage]
    if sec.get("input"):
        return _grid_of(load_input(scene, stage, "input", sec["input"], resolve_path(scene.path, sec["input"])))
    order = list(scene.stages)
    for name in reversed(order[:order.index(stage)]):
        if name in _PASS_ON and not scene[name]["input"]:
            continue
        if name in _PASS_ON:
            return input_grid(scene, name)
        if name == "sbm":
            s = scene["sbm"]
            gamma = (np.array(sorted(set(s["strains"]))) if s["strains"] is not None
                     else np.linspace(0.0, s["strain"], s["n_strains"]))
            return np.linspace(0.0, scene.channel["H_y"], s["ny_out"]), gamma
        if name == "data":
            d = scene["data"]
            if d["source"] == "manufactured":
                from continuum.manufactured import H_Y, WINDOW

                return np.linspace(0.0, H_Y, d["ny"]), np.linspace(WINDOW[2], WINDOW[3], d["ngamma"])
            if d["source"] == "file":
                return _grid_of(load_input(scene, "data", "path", d["path"], scene_file(scene, d["path"])))
            return None
        if name == "particles":
            return None
    return None


def _grid_of(prof):
    return np.asarray(prof.y, float), np.asarray(prof.gamma, float)
