"""Scene files: load, validate every key before any work, and say what went wrong in one line.

A scene (TOML) names the physical system once, in [channel] and [suspension],
then only the stages it wants, each in its own section. Stages run in the fixed
order of ``STAGE_ORDER``; a stage that the scene does not name is not computed.
Every stage is one module ``suspflow.stages.<name>`` with ``SCHEMA`` (its keys),
``validate(scene)`` (cross-key checks) and ``run(...)``.
"""

from __future__ import annotations

import importlib
import re
import sys
import tomllib
from pathlib import Path

from continuum.settings import system_setting

from .schema import REQUIRED, BadValue, SceneError, brief, key_of

STAGE_ORDER = ("data", "particles", "sbm", "calibrate", "flux", "recover", "learn")

#: What a scene file may hold (a scene is a few kB; these bound what a broken or hostile one costs
#: before it is refused): its size, how deeply arrays and inline tables nest, and the length of a
#: section or key name (strings and lists: schema.MAX_STRING characters, schema.MAX_LIST entries).
MAX_SCENE_BYTES = 4 << 20
MAX_DEPTH = 16
MAX_NAME = 64

def _system(name, **override):
    """The scene Key of a system quantity: the metadata of its settings field, with scene changes."""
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
        return SceneError(f"{self.path}: [{section}] {key} = {brief(value)}: allowed {allowed}")


def stage_module(name):
    return importlib.import_module(f"suspflow.stages.{name}")


def _check_section(path, section, raw, schema):
    if not isinstance(raw, dict):
        raise SceneError(f"{path}: [{section}] must be a table of keys")
    out = {}
    for key, value in raw.items():
        if key not in schema:
            raise SceneError(f"{path}: [{section}] unknown key {_name(key)!r}; allowed: {', '.join(schema)}")
        try:
            out[key] = schema[key].check(value)
        except BadValue as exc:
            raise SceneError(f"{path}: [{section}] {key} = {brief(value)}: allowed {exc}") from None
    for key, spec in schema.items():
        if key not in out:
            if spec.required:
                raise SceneError(f"{path}: [{section}] missing key {key!r} ({spec.allowed()}"
                                 + (f": {spec.doc}" if spec.doc else "") + ")")
            out[key] = spec.default
    return out


def _name(name):
    """A section or key name as a message shows it: cut when long, escaped when not printable."""
    text = name if name.isprintable() else ascii(name)[1:-1]
    return text if len(text) <= 40 else f"{text[:24]}... ({len(name)} characters)"


#: What the nesting scan steps over (strings, comments) and what it counts (brackets, '=', newlines).
_TOKEN = re.compile(r'"""(?:[^"\\]|\\.|"(?!""))*"""|\'\'\'.*?\'\'\'|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'|#[^\n]*|[\[\]{}=\n]',
                    re.S)
_HEADER = re.compile(r"\[\[?([^\]\n]*)\]?\]?")


def _nesting_problem(text):
    """(line, section, key) of the first value nested more than MAX_DEPTH arrays or inline tables deep,
    or None: a scan that steps over strings and comments, so that the parser never recurses that deep."""
    depth, line, start, section, key, after_eq, skip = 0, 1, 0, None, None, False, 0
    for m in _TOKEN.finditer(text):
        tok = m.group()
        if m.start() < skip:
            continue
        if tok == "\n":
            line, start = line + 1, m.end()
            after_eq = after_eq and depth > 0
        elif tok[0] in "\"'":
            line += tok.count("\n")
        elif tok == "=":
            if depth == 0 and not after_eq:
                after_eq, key = True, text[start:m.start()].strip()
        elif tok in "[{":
            if tok == "[" and depth == 0 and not after_eq:
                h = _HEADER.match(text, m.start())
                section, key, skip = h.group(1).strip(), None, h.end()
                continue
            depth += 1
            if depth > MAX_DEPTH:
                return line, section, key
        elif tok in "]}":
            depth = max(0, depth - 1)
    return None


def _parse(path, text):
    """The TOML of a scene file, or a one-line SceneError (nesting checked before the parser recurses)."""
    deep = _nesting_problem(text)
    if deep:
        line, section, key = deep
        where = (f"[{_name(section)}] " if section else "") + (f"{_name(key)}" if key else "a value")
        raise SceneError(f"{path}: line {line}: {where}: arrays or inline tables nested more than {MAX_DEPTH} deep; "
                         f"allowed: values nested at most {MAX_DEPTH} deep (numbers, strings and lists of them)")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        at = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        if at:
            lines = text.split("\n")
            ln, col = int(at.group(1)), int(at.group(2))
            row = lines[ln - 1] if 0 < ln <= len(lines) else ""
            ch = row[col - 1] if 0 < col <= len(row) else ""
            if ch and not ch.isascii():
                raise SceneError(f"{path}: not valid TOML at line {ln}, column {col}: {ch!r} (U+{ord(ch):04X}) in a "
                                 "section or key name; allowed: names of ASCII letters, digits, '_' and '-' (the "
                                 "sections and keys a scene has are all ASCII)") from None
        raise SceneError(f"{path}: not valid TOML: {msg}") from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise SceneError(f"{path}: not valid TOML: {str(exc).split(';')[0]}; allowed: numbers of at most "
                         f"{sys.get_int_max_str_digits()} digits") from None
    except RecursionError:
        raise SceneError(f"{path}: values nested too deeply for the parser; allowed: values nested at most "
                         f"{MAX_DEPTH} deep") from None


def _check_names(path, raw):
    for section, body in raw.items():
        if len(section) > MAX_NAME:
            raise SceneError(f"{path}: a section name of {len(section)} characters ({_name(section)}); allowed: "
                             f"names of at most {MAX_NAME} characters, the sections " + ", ".join(
                                 f"[{s}]" for s in list(COMMON) + list(STAGE_ORDER)))
        for key in body if isinstance(body, dict) else ():
            if len(key) > MAX_NAME:
                raise SceneError(f"{path}: [{_name(section)}] a key name of {len(key)} characters ({_name(key)}); "
                                 f"allowed: names of at most {MAX_NAME} characters")


def load_scene(path):
    """Read and validate a scene; raise SceneError (one line) on anything wrong."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: no such scene file")
    size = path.stat().st_size
    if size > MAX_SCENE_BYTES:
        raise SceneError(f"{path}: a scene file of {size} bytes ({size / 2**20:.3g} MiB); allowed: a scene of at most "
                         f"{MAX_SCENE_BYTES >> 20} MiB ({MAX_SCENE_BYTES} bytes) of TOML")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path}: not UTF-8 text (byte {exc.start}); allowed: a TOML scene in UTF-8") from None
    raw = _parse(path, text)
    _check_names(path, raw)
    allowed_sections = list(COMMON) + list(STAGE_ORDER)
    for section in raw:
        if section not in allowed_sections:
            raise SceneError(f"{path}: unknown section [{_name(section)}]; allowed: "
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
