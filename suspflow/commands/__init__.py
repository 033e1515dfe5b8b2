"""The ``suspflow`` subcommands, one module each.

A command module defines ``NAME`` (the word typed), ``RANK`` (its place in the help's list),
``HELP`` (one line for the list), ``DESCRIPTION`` (what ``suspflow NAME --help`` says),
``add_arguments(parser)`` and ``run(args)`` (the exit status; bad input raises a one-line
error). Every module here whose name does not start with ``_`` is a command: a new one is one
new file (and its line in the README's command list).
"""

from __future__ import annotations

import importlib
import pkgutil


def registered():
    """{name: module} of every command, in the help's order."""
    mods = [importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)
            if not m.name.startswith("_")]
    return {m.NAME: m for m in sorted(mods, key=lambda m: (m.RANK, m.NAME))}
