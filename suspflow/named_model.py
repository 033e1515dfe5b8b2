"""The closure parameters of a run that names a balance model (``--model FIT.toml``, ``model = ...``).

A named model supplies every closure parameter it has (hindrance and its exponent alpha,
phi_m, K_n, K_s, xi, the Eq. 18 packing, the Eq. 21 coupling, ...), a flag or scene key
overrides one, and the rest keep the closure defaults. Each value keeps where it came from:

- ``model``: the model file sets it;
- ``model's closure default``: the model file leaves it at its closure's default;
- ``flag`` / ``key``: given on the command line / in the scene section;
- ``default``: no model named, nothing given.

The resolved SBMParams serve both the recovery's mobility k f(phi) and the closure inputs
(boundary stress, bulk velocity), so an override reaches every place the parameter enters.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

#: Closure parameters the recovery takes from a named model (k f(phi) and the Eq. 21 coupling).
RECOVERY_KEYS = ("hindrance", "alpha", "phi_m", "phi_mono_c", "packing_c", "eps_ab", "eps_ba")
#: Parameters of the closure's stress (for a boundary stress or bulk velocity from the model).
STRESS_KEYS = ("closure", "phi_m", "K_n", "K_s", "mu_1", "mu_2", "I_0", "xi", "lambda_2", "phi_mono_c", "packing_c")
MODEL = "model"
MODEL_DEFAULT = "model's closure default"


def model_keys(path):
    """The [sbm] keys a model scene file sets itself (empty for none or an unreadable file)."""
    if not path:
        return set()
    try:
        return set(tomllib.loads(Path(path).read_text(encoding="utf-8")).get("sbm", {}))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return set()


def given_keys(scene, section):
    """The keys the scene's ``section`` sets itself (the loader fills in the rest with defaults)."""
    return set(tomllib.loads(scene.text).get(section, {}))


def unset_defaults(scene, section, names):
    """{name: None} for the ``names`` the scene's section leaves at their defaults."""
    given = given_keys(scene, section)
    return {n: None for n in names if n not in given}


def model_values(params, path=None, keys=RECOVERY_KEYS + STRESS_KEYS):
    """({name: value}, {name: source}) of a named model's SBMParams (``path``: its file)."""
    own = model_keys(path)
    keys = tuple(dict.fromkeys(keys + tuple(k for k, _ in params.extra)))  # extra: registered closures' own
    return {k: params.value_of(k) for k in keys}, {k: MODEL if k in own else MODEL_DEFAULT for k in keys}


def resolve(values, sources, given, word="flag"):
    """(values, sources) with ``given`` ({name: value or None}) applied: a value that is not None
    (and a hindrance that is not "auto") overrides, its source ``word``."""
    values, sources = dict(values), dict(sources)
    for k, v in given.items():
        if v is not None and not (k == "hindrance" and v == "auto"):
            values[k], sources[k] = v, word
    return values, sources


def overrides(given):
    """The given values among ``given`` (for dataclasses.replace of the model's SBMParams)."""
    return {k: v for k, v in given.items() if v is not None and not (k == "hindrance" and v == "auto")}


def relevant(values, bidisperse, keys=RECOVERY_KEYS):
    """The ``keys`` that act. In the hindrance (RECOVERY_KEYS): alpha but under Shauly, phi_m for mono
    or Miller-Morris, the Eq. 18 packing under Shauly. In the stress: phi_m for mono (bidisperse: the
    Eq. 18 packing), Boyer's mu(J) for Boyer. The coupling only bidisperse."""
    shauly = str(values.get("hindrance") or "").startswith("shauly")
    out = []
    for k in keys:
        if k not in values:
            continue
        if keys is RECOVERY_KEYS:
            if k == "alpha" and shauly or k == "phi_m" and bidisperse and values["hindrance"] != "miller-morris":
                continue
            if k in ("phi_mono_c", "packing_c") and not shauly:
                continue
        elif k == "phi_m" and bidisperse or k in ("mu_1", "mu_2", "I_0") and values.get("closure") != "boyer":
            continue
        if k in ("eps_ab", "eps_ba", "phi_mono_c", "packing_c") and not bidisperse:
            continue
        out.append(k)
    return out


def provenance(values, sources, bidisperse, keys=RECOVERY_KEYS):
    """{name: {"value": v, "from": source}} of the parameters that act (for a file's attributes)."""
    return {k: {"value": _plain(values[k]), "from": sources[k]} for k in relevant(values, bidisperse, keys)}


def summary(values, sources, bidisperse, keys=RECOVERY_KEYS, label="closure parameters"):
    """One line: each acting parameter, its value and where it came from."""
    parts = [f"{k} = {_show(values[k])} ({sources[k]})" for k in relevant(values, bidisperse, keys)]
    return f"{label}: " + ", ".join(parts)


def _plain(v):
    return v if isinstance(v, str) else float(v)


def _show(v):
    return v if isinstance(v, str) else f"{float(v):.6g}"
