"""Checks of a stage's input data made by ``validate`` (so by ``suspflow check`` and before ``run``
writes anything): an input file must be readable profiles (the loader's own validation), and a
window must lie in the channel and in the data the stage will get
(continuum.recovery.window_problem, the recovery's own rule)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Stages that leave profiles for the stages after them, and whose grid is the one they were given.
_PASS_ON = ("flux",)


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
        raise scene.error(section, key, value, f"{what} that can be read ({exc})") from None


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
                from .data import _resolve

                return _grid_of(load_input(scene, "data", "path", d["path"], _resolve(scene, d["path"])))
            return None
        if name == "particles":
            return None
    return None


def _grid_of(prof):
    return np.asarray(prof.y, float), np.asarray(prof.gamma, float)
