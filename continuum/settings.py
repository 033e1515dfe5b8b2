"""Settings fields that carry their own default, bounds, units and doc.

Every engine's settings are one frozen dataclass per solver (continuum.sbm.SBMParams,
SBMNumerics, continuum.recovery.RecoverySettings, inverse.gnn.GNNSettings,
inverse.mor_settings.MORSettings, particles.motion.dynamics.SimConfig). Each field is made with
``setting(...)``, so the dataclass is the one place where a parameter's default, allowed
range, units and meaning live; the application layer makes the scene schema, the
command-line flags with their help and the README key tables from these fields
(suspflow.params), and ``check_settings`` applies the same bounds to the engine's own calls.

Pure Python: no engine is imported here, so every engine can use it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

#: The default of a setting that has none (a required dataclass argument).
REQUIRED = dataclasses.MISSING

#: Types a setting may have (``kind``); ``list`` entries are typed by ``item``.
KINDS = (float, int, str, bool, list)


def setting(default, doc, *, kind=None, lo=None, hi=None, lo_open=False, hi_open=False, units="",
            choices=None, item=None, length=None, none=""):
    """A dataclass field with its metadata.

    kind: float, int, str, bool or list (default: the type of ``default``); lo, hi (open
    with lo_open, hi_open): the allowed range of a number or of every list entry; choices:
    the allowed values (of every entry for a list); item, length: a list's entry type and
    length; none: what a ``None`` default means (e.g. "the closure's value"). Tuples are
    stored as given and shown as lists.
    """
    if kind is None:
        if default is REQUIRED:
            raise TypeError("a required setting needs its kind")
        kind = list if isinstance(default, (tuple, list)) else type(default)
    md = metadata(doc, kind=kind, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, units=units, choices=choices,
                  item=item, length=length, none=none)
    if default is REQUIRED:
        return dataclasses.field(metadata=md)
    return dataclasses.field(default=default, metadata=md)


def metadata(doc, *, kind, lo=None, hi=None, lo_open=False, hi_open=False, units="", choices=None, item=None,
             length=None, none=""):
    """What ``setting`` stores of a value (see there): the dict ``value_ok`` and ``allowed`` read, also
    for values that are no dataclass field (e.g. the attributes of a profiles file)."""
    if kind not in KINDS:
        raise TypeError(f"setting kind {kind!r}; allowed: {KINDS}")
    return dict(doc=doc, kind=kind, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, units=units,
                choices=_choices(choices), item=item, length=length, none=none)


def _choices(choices):
    """A tuple of the choices, or a live view as given (e.g. continuum.closures.Names: the names
    registered when the value is checked)."""
    if choices is None or getattr(choices, "live", False):
        return choices
    return tuple(choices)


def spec(cls):
    """{name: metadata dict with 'default'} of the fields of ``cls`` made with ``setting``."""
    out = {}
    for f in dataclasses.fields(cls):
        if "kind" in f.metadata:
            out[f.name] = dict(f.metadata, default=f.default)
    return out


def allowed(md, show=str):
    """The allowed values of a setting, in words (as the one-line errors print them); ``show``
    writes a choice (suspflow's scene keys quote them as TOML does)."""
    kind = md["kind"]
    if md["choices"] is not None:
        return ("a list of " if kind is list else "one of ") + ", ".join(show(c) for c in md["choices"])
    names = {float: "a number", int: "an integer", str: "a string", bool: "true or false", list: "a list"}
    base = names.get(kind, getattr(kind, "__name__", "a list"))
    if kind is list and md["item"] is not None:
        count = f"{md['length']} " if md["length"] else ""
        items = {float: "numbers", int: "integers", str: "strings", bool: "booleans"}
        base = f"a list of {count}{items.get(md['item'], md['item'].__name__)}"
    rng = []
    if md["lo"] is not None:
        rng.append(f"{'>' if md['lo_open'] else '>='} {md['lo']:g}")
    if md["hi"] is not None:
        rng.append(f"{'<' if md['hi_open'] else '<='} {md['hi']:g}")
    return base + (" " + " and ".join(rng) if rng else "")


def _scalar_ok(v, kind, md):
    if kind is bool:
        return isinstance(v, bool)
    if kind is int:
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            return False
    elif kind is float:
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            return False
        if not math.isfinite(float(v)):
            return False
    elif kind is str:
        if not isinstance(v, str):
            return False
    if kind in (int, float):
        lo, hi = md["lo"], md["hi"]
        if lo is not None and (v < lo or (md["lo_open"] and v == lo)):
            return False
        if hi is not None and (v > hi or (md["hi_open"] and v == hi)):
            return False
    if md["choices"] is not None and kind is not list and v not in md["choices"]:
        return False
    return True


def value_ok(value, md):
    """Whether ``value`` is allowed for a setting (None is allowed where the default is None)."""
    if value is REQUIRED:
        return False
    if value is None:
        return md["default"] is None
    if md["kind"] is list:
        if not isinstance(value, (list, tuple)):
            return False
        if md["length"] is not None and len(value) != md["length"]:
            return False
        if md["choices"] is not None and any(v not in md["choices"] for v in value):
            return False
        return md["item"] is None or all(_scalar_ok(v, md["item"], dict(md, choices=None)) for v in value)
    return _scalar_ok(value, md["kind"], md)


def first_bad(obj):
    """(name, value, allowed) of the first field of dataclass ``obj`` outside its bounds, or None."""
    for name, md in spec(type(obj)).items():
        v = getattr(obj, name)
        if not value_ok(v, md):
            return name, (list(v) if isinstance(v, tuple) else v), allowed(md)
    return None


def check_settings(obj, error, prefix=""):
    """Raise ``error(one line)`` for the first field of dataclass ``obj`` outside its bounds."""
    first = first_bad(obj)
    if first is not None:
        raise error(f"{prefix}{first[0]} = {first[1]!r}; allowed: {first[2]}")
    return obj


#: The physical system's quantities, shared by every engine and by the scene's [channel] and
#: [suspension] sections (the paper's names; lam is the size ratio lambda, a Python keyword).
SYSTEM = {
    "H_y": dict(default=40.0, doc="gap between the walls (the period in y without walls)", lo=0, lo_open=True,
                hi=1e6,         # the model is meant for tens to thousands of radii; near 1e300 it overflows
                units="a_L"),
    "L_x": dict(default=REQUIRED, kind=float, doc="spanwise period", lo=0, lo_open=True, units="a_L"),
    "L_z": dict(default=REQUIRED, kind=float, doc="streamwise period", lo=0, lo_open=True, units="a_L"),
    "walls": dict(default=True, doc="no-slip walls at y = 0 and y = H_y (false: periodic in y)"),
    "f_D": dict(default=0.0288, doc="driving pressure gradient (body force on the fluid; sigma_w = f_D H_y / 2)",
                lo=0),
    "kind": dict(default="monodisperse", doc="monodisperse or bidisperse", choices=("monodisperse", "bidisperse")),
    "phi_B": dict(default=0.4, doc="bulk volume fraction", lo=0, hi=1, hi_open=True),
    "lam": dict(default=0.6, doc="size ratio lambda = a_S / a_L (bidisperse)", lo=0, hi=1, lo_open=True),
    "beta": dict(default=0.5, doc="small-particle fraction phi_S / phi_B (bidisperse)", lo=0, hi=1),
}


def system_metadata(name, **override):
    """The metadata (``metadata``) of a system quantity (SYSTEM), with changes (e.g. its doc)."""
    kw = dict(SYSTEM[name], **override)
    default = kw.pop("default")
    kind = kw.pop("kind", None) or (list if isinstance(default, (tuple, list)) else type(default))
    return metadata(kw.pop("doc"), kind=kind, **kw)


def system_setting(name, **override):
    """The setting of a system quantity (SYSTEM), with engine-specific changes (e.g. its default)."""
    kw = dict(SYSTEM[name], **override)
    return setting(kw.pop("default"), kw.pop("doc"), **kw)
