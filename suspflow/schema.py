"""Typed keys of scene sections: each key knows its type, default and allowed range.

A stage module declares ``SCHEMA = {"key": Key(float, default=1.0, lo=0, lo_open=True)}``;
the scene loader checks every key of the section against it before any work
starts, and a bad value becomes a one-line SceneError naming file, key, value and
what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from continuum.settings import REQUIRED as MISSING, allowed

REQUIRED = object()
#: Most characters of a string value (a path: the system's PATH_MAX), and most entries of a list
#: without a fixed length (output strains: as many as ``n_strains`` allows).
MAX_STRING = 4096
MAX_LIST = 100_001


class SceneError(Exception):
    """A scene that cannot run; str() is one line naming file, key, value and what is allowed."""


class BadValue(ValueError):
    """Raised by Key.check with the 'allowed' text."""


@dataclass(frozen=True)
class Key:
    """One scene key. ``type`` is float, int, str, bool or list (then ``item`` types the entries)."""

    type: type
    default: Any = REQUIRED
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple | None = None
    item: type | None = None
    length: int | None = None
    doc: str = ""
    words: tuple | None = None  # strings a number key also takes (e.g. "data", "closure")
    path: bool = False          # ... and any other string, as the path of a table file

    @property
    def required(self):
        return self.default is REQUIRED

    def allowed(self) -> str:
        if self.words or self.path:
            alts = [fmt(w) for w in (self.words or ())] + (["a (gamma, value) table file"] if self.path else [])
            return self._plain_allowed() + ", " + ", ".join(alts[:-1]) + (" or " if len(alts) > 1 else "") + alts[-1]
        return self._plain_allowed()

    def _plain_allowed(self) -> str:
        return allowed(vars(self) | {"kind": self.type}, show=fmt)

    def _scalar(self, value, typ):
        if typ is bool:
            if not isinstance(value, bool):
                raise BadValue(self.allowed())
            return value
        if typ is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise BadValue(self.allowed())
        elif typ is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise BadValue(self.allowed())
            value = float(value)
            if not math.isfinite(value):
                raise BadValue(self.allowed())
        elif typ is str:
            if not isinstance(value, str):
                raise BadValue(self.allowed())
            if self.choices is None and len(value) > MAX_STRING:
                raise BadValue(f"{self.allowed()} of at most {MAX_STRING} characters (this one has {len(value)})")
        if typ in (int, float):
            if self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)):
                raise BadValue(self.allowed())
            if self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi)):
                raise BadValue(self.allowed())
        return value

    def check(self, value):
        """Return the value converted to the key's type, or raise BadValue(allowed)."""
        if self.type is list:
            if not isinstance(value, list):
                raise BadValue(self.allowed())
            if self.length is not None and len(value) != self.length:
                raise BadValue(self.allowed())
            if len(value) > MAX_LIST:
                raise BadValue(f"{self.allowed()}, at most {MAX_LIST} of them (this one has {len(value)})")
            out = [self._scalar(v, self.item) if self.item else v for v in value]
            if self.choices is not None and any(v not in self.choices for v in out):
                raise BadValue(self.allowed())
            return out
        if isinstance(value, str) and self.type is not str and (self.words or self.path):
            if len(value) > MAX_STRING:
                raise BadValue(f"{self.allowed()} (a path of at most {MAX_STRING} characters; this one has "
                               f"{len(value)})")
            if value in (self.words or ()) or (self.path and value.strip()):
                return value
            raise BadValue(self.allowed())
        value = self._scalar(value, self.type)
        if self.choices is not None and value not in self.choices:
            raise BadValue(self.allowed())
        return value


def key_of(md, **override):
    """The scene Key of one settings field's metadata (continuum.settings.setting); ``override``
    replaces fields (e.g. a stage-level default)."""
    kw = dict(type=md["kind"], default=md["default"], lo=md["lo"], hi=md["hi"], lo_open=md["lo_open"],
              hi_open=md["hi_open"], choices=md["choices"], item=md["item"], length=md["length"],
              doc=setting_doc(md))
    if isinstance(kw["default"], tuple):
        kw["default"] = list(kw["default"])
    if kw["default"] is MISSING:
        kw["default"] = REQUIRED
    kw.update(override)
    return Key(**kw)


def setting_doc(md):
    """A settings field's doc with its units and what a None default means."""
    doc = md["doc"]
    if md["units"]:
        doc += f" [{md['units']}]"
    if md["default"] is None and md["none"]:
        doc += f"; default: {md['none']}"
    return doc


def with_defaults(schema, opts, unset=()):
    """``opts`` with every key of ``schema`` it lacks, or gives as None, at the key's default (the one
    place a stage's defaults come from: None means "the default", as for a flag not given), the keys
    ``unset`` at None (not given: e.g. a named model supplies them)."""
    filled = {k: (None if k in unset else key.default) for k, key in schema.items() if not key.required}
    given = {k: v for k, v in opts.items() if v is not None or k not in filled}
    return {**filled, **given}


def fmt(value) -> str:
    """Show a value as it would appear in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value).replace("'", '"')
    return repr(value)


def brief(value, limit=80) -> str:
    """``fmt(value)`` for a message: a long value cut to ``limit`` characters, with its length (so a
    message stays one short line)."""
    cut = isinstance(value, (list, dict)) and len(value) > 64
    if cut:
        text = fmt(value[:64] if isinstance(value, list) else dict(list(value.items())[:64]))
    else:
        text = fmt(value)
    if isinstance(value, (list, dict)):
        text = " ".join(text.split())
    if len(text) <= limit and not cut:
        return text
    n = f"{len(value)} entries" if isinstance(value, (list, dict)) else f"{len(value if isinstance(value, str) else text)} characters"
    return f"{text[:limit - 24]}... ({n})"
