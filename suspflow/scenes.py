"""Scene files: load, validate every key before any work, and say what went wrong in one line.

A scene (TOML) names the physical system once, in [channel] and [suspension],
then only the stages it wants, each in its own section. Stages run in the fixed
order of ``STAGE_ORDER``; a stage that the scene does not name is not computed.
Every stage is one module ``suspflow.stages.<name>`` with ``SCHEMA`` (its keys),
``validate(scene)`` (cross-key checks) and ``run(...)``.
"""

from __future__ import annotations

import importlib
import tomllib
from pathlib import Path

from continuum.settings import system_setting

from .schema import REQUIRED, BadValue, SceneError, fmt

STAGE_ORDER = ("data", "particles", "sbm", "calibrate", "flux", "recover", "learn")

def _system(name, **override):
    """The scene Key of a system quantity: the metadata of its settings field, with scene changes."""
    from .params import key_of

    f = system_setting(name)
    return key_of(dict(f.metadata, default=f.default), **override)



#: [channel] and [suspension]: the system quantities of continuum.settings.SYSTEM (one source for
#: their bounds and docs); in a scene the gap and the bulk fraction must be given.
COMMON = {
    "channel": {
        "H_y": _system("H_y", default=REQUIRED),
        "L_x": _system("L_x", default=None, doc="spanwise period [a_L] (particles only)"),
        "L_z": _system("L_z", default=None, doc="streamwise period [a_L] (particles only)"),
        "f_D": _system("f_D", lo_open=True),
        "walls": _system("walls"),
    },
    "suspension": {
        "kind": _system("kind"),
        "phi_B": _system("phi_B", default=REQUIRED, lo_open=True),
        "lambda": _system("lam", default=None),
        "beta": _system("beta", default=None),
    },
}


def section_schemas():
    """{section: schema} of every section a scene may have, in order."""
    return {**COMMON, **{st: stage_module(st).SCHEMA for st in STAGE_ORDER}}


class Scene:
    """A validated scene: ``scene["sbm"]["xi"]``; ``scene.stages`` lists the named stages in run order."""

    def __init__(self, path, text, sections, stages):
        self.path = Path(path)
        self.text = text
        self.sections = sections
        self.stages = stages

    def __getitem__(self, name):
        return self.sections[name]

    def has(self, name):
        return name in self.sections

    @property
    def channel(self):
        return self.sections["channel"]

    @property
    def suspension(self):
        return self.sections["suspension"]

    @property
    def bidisperse(self):
        return self.suspension["kind"] == "bidisperse"

    @property
    def name(self):
        return self.path.stem

    def error(self, section, key, value, allowed):
        """A SceneError naming the file, the key, its value and what is allowed."""
        return SceneError(f"{self.path}: [{section}] {key} = {fmt(value)}: allowed {allowed}")


def stage_module(name):
    return importlib.import_module(f"suspflow.stages.{name}")


def _check_section(path, section, raw, schema):
    if not isinstance(raw, dict):
        raise SceneError(f"{path}: [{section}] must be a table of keys")
    out = {}
    for key, value in raw.items():
        if key not in schema:
            raise SceneError(f"{path}: [{section}] unknown key {key!r}; allowed: {', '.join(schema)}")
        try:
            out[key] = schema[key].check(value)
        except BadValue as exc:
            raise SceneError(f"{path}: [{section}] {key} = {fmt(value)}: allowed {exc}") from None
    for key, spec in schema.items():
        if key not in out:
            if spec.required:
                raise SceneError(f"{path}: [{section}] missing key {key!r} ({spec.allowed()}"
                                 + (f": {spec.doc}" if spec.doc else "") + ")")
            out[key] = spec.default
    return out


def load_scene(path):
    """Read and validate a scene; raise SceneError (one line) on anything wrong."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: no such scene file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path}: not UTF-8 text (byte {exc.start}); allowed: a TOML scene in UTF-8") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML: {exc}") from None
    allowed_sections = list(COMMON) + list(STAGE_ORDER)
    for section in raw:
        if section not in allowed_sections:
            raise SceneError(f"{path}: unknown section [{section}]; allowed: "
                             + ", ".join(f"[{s}]" for s in allowed_sections))
    stages = [s for s in STAGE_ORDER if s in raw]
    if not stages:
        raise SceneError(f"{path}: names no stage; allowed stages: " + ", ".join(f"[{s}]" for s in STAGE_ORDER))
    sections = {}
    for section, schema in COMMON.items():
        if section not in raw:
            raise SceneError(f"{path}: missing section [{section}]")
        sections[section] = _check_section(path, section, raw[section], schema)
    modules = {}
    for st in stages:
        try:
            modules[st] = stage_module(st)
        except ModuleNotFoundError:
            raise SceneError(f"{path}: stage [{st}] is not available in this installation") from None
        sections[st] = _check_section(path, st, raw[st], modules[st].SCHEMA)
    scene = Scene(path, text, sections, stages)
    _validate_common(scene)
    for st in stages:
        modules[st].validate(scene)
    return scene


def _validate_common(scene):
    sus = scene.suspension
    if sus["kind"] == "bidisperse":
        for key in ("lambda", "beta"):
            if sus[key] is None:
                raise SceneError(f"{scene.path}: [suspension] kind = \"bidisperse\" needs {key!r} "
                                 f"({COMMON['suspension'][key].allowed()})")
    else:
        for key in ("lambda", "beta"):
            if sus[key] is not None:
                raise scene.error("suspension", key, sus[key], "only with kind = \"bidisperse\"")
