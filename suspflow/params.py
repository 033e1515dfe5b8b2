"""Scene keys, command-line flags and README key tables made from the engines' settings dataclasses.

The engines' settings fields (continuum.settings.setting) are the one source of every
parameter's default, bounds, units and doc. Here they become:

- scene keys: ``keys(cls)`` gives ``{name: schema.Key}`` for a stage's SCHEMA;
- flags: ``add_flags(parser, cls, names)`` adds ``--name`` flags whose defaults are the
  dataclass's and whose help is its doc (the values are checked against the same keys by
  the command);
- documentation: ``key_table(schema)`` is the markdown table of a stage's keys, and
  ``python -m suspflow.params --write-readme`` rewrites the README's generated tables
  (between ``<!-- keys:SECTION -->`` and ``<!-- /keys -->``); a test checks they agree.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from continuum.files import atomic_write_text
from continuum.settings import spec

from . import scenes
from .schema import REQUIRED, fmt, key_of, setting_doc as _doc


def keys(cls, names=None, rename=None, **overrides):
    """{scene key: Key} of the settings fields of ``cls`` (all, or ``names``).

    rename: {field: scene key} where the scene spells a field differently (none should);
    overrides: {field: dict of Key fields} for stage-level changes (e.g. a word like "auto").
    """
    sp = spec(cls)
    out = {}
    for name in names or sp:
        out[(rename or {}).get(name, name)] = key_of(sp[name], **overrides.get(name, {}))
    return out


# ----------------------------------------------------------------------------- flags
def flag_name(name):
    return "--" + name.replace("_", "-")


def _example(md, sep):
    d = md["default"]
    if isinstance(d, (list, tuple)) and d:
        return sep.join(str(v) for v in d)
    return sep.join(["1", "2"])


def _list_type(md, sep):
    item = md["item"] or str

    def parse(text):
        body = str(text).strip()
        if len(body) >= 2 and (body[0], body[-1]) in (("[", "]"), ("(", ")")):  # "[5, 35, 20, 200]", as scenes write it
            body = body[1:-1]
        parts = [p.strip() for p in body.replace(sep, ",").split(",")]
        try:
            return [item(p) for p in parts if p != ""]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: allowed: {sep}-separated {item.__name__} values, e.g. "
                                             f"{_example(md, sep)}") from None
    return parse


def _add_flag(parser, name, md, flag, joiner):
    d = md["default"]
    if d is None:
        shown = md["none"] or "none"
    elif isinstance(d, (list, tuple)):
        shown = joiner.join(str(v) for v in d)
    else:
        shown = fmt(d).strip('"')
    doc = _doc(dict(md, none=""))
    help_text = doc if (d is None and not md["none"] and "default" in doc) else f"{doc} (default {shown})".strip()
    if md["kind"] is bool:
        parser.add_argument(flag, dest=name, default=d, action=argparse.BooleanOptionalAction, help=help_text)
    elif md["kind"] is list:
        parser.add_argument(flag, dest=name, default=None if d is None else list(d), type=_list_type(md, joiner),
                            help=help_text)
    else:
        parser.add_argument(flag, dest=name, default=d, type=md["kind"], help=help_text,
                            **({"choices": md["choices"]} if md["choices"] else {}))
    return flag


def add_flags(parser, cls, names, flags=None, sep=None, overrides=None):
    """Add one flag per settings field: ``--name`` (or ``flags[name]``), typed, with the field's
    default and doc as help. Lists take comma-separated values (or ``sep[name]``, e.g. "x" for
    a mesh 64x32). Booleans are --name / --no-name. Returns {field: flag}."""
    sp = spec(cls)
    return {name: _add_flag(parser, name, dict(sp[name], **(overrides or {}).get(name, {})),
                            (flags or {}).get(name, flag_name(name)), (sep or {}).get(name, ","))
            for name in names}


def add_key_flags(parser, schema, names, flags=None, sep=None):
    """Flags made from a stage's scene keys (stages whose keys are their own, not an engine's
    dataclass): same default, choices and doc. Returns {key: flag}."""
    made = {}
    for name in names:
        k = schema[name]
        md = dict(kind=k.type, default=None if k.default is REQUIRED else k.default, lo=k.lo, hi=k.hi,
                  lo_open=k.lo_open, hi_open=k.hi_open, choices=k.choices, item=k.item, length=k.length,
                  doc=k.doc, units="", none="")
        made[name] = _add_flag(parser, name, md, (flags or {}).get(name, flag_name(name)), (sep or {}).get(name, ","))
    return made


# ----------------------------------------------------------------------------- tables
def key_table(schema):
    """Markdown table of a stage's keys: key, default, allowed, meaning."""
    rows = ["| key | default | allowed | meaning |", "|---|---|---|---|"]
    for name, k in schema.items():
        if k.default is REQUIRED:
            d = "(required)"
        elif k.default is None:
            d = "(none)"
        else:
            d = "`" + fmt(k.default).replace("'", '"') + "`"
        rows.append(f"| `{name}` | {d} | {k.allowed()} | {k.doc.replace('|', '/')} |")
    return "\n".join(rows)


def stage_schemas():
    """{section: SCHEMA} of every section a scene may have, in the README's order."""
    return scenes.section_schemas()


_BLOCK = re.compile(r"(<!-- keys:(\w+) -->\n)(.*?)(<!-- /keys -->)", re.S)


def readme_with_tables(text):
    """``text`` with every generated key table block replaced by the current table."""
    schemas = stage_schemas()

    def repl(m):
        return m.group(1) + key_table(schemas[m.group(2)]) + "\n" + m.group(4)
    return _BLOCK.sub(repl, text)


def main(argv=None):
    ap = argparse.ArgumentParser(description="print or rewrite the README's generated scene key tables")
    ap.add_argument("--write-readme", action="store_true", help="rewrite README.md's tables in place")
    args = ap.parse_args(argv)
    readme = Path(__file__).resolve().parents[1] / "README.md"
    if args.write_readme:
        atomic_write_text(readme, readme_with_tables(readme.read_text()))
        print(f"wrote {readme}")
    else:
        for name, schema in stage_schemas().items():
            print(f"[{name}]\n{key_table(schema)}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
