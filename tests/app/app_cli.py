"""Shared by the command-line tests: run ``suspflow`` in-process and capture its output."""

import hashlib
import os
from pathlib import Path

from suspflow.cli import main

ROOT = Path(__file__).resolve().parents[2]


def run_cli(args, capsys):
    """(exit status, stdout, stderr) of ``suspflow ARGS``."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def run_cli_in(folder, args, capsys):
    """:func:`run_cli` with ``folder`` as the working directory (restored afterwards)."""
    here = os.getcwd()
    os.chdir(folder)
    try:
        return run_cli(args, capsys)
    finally:
        os.chdir(here)


def snapshot(root):
    """Every folder and every file's SHA-256 under ``root``: equal before and after a refused command
    when it wrote and changed nothing."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.join(dirpath, d)] = "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            if os.path.islink(p) and not os.path.exists(p):  # a dangling link or a loop: its target's name
                out[p] = "link " + os.readlink(p)
                continue
            with open(p, "rb") as fh:
                out[p] = hashlib.sha256(fh.read()).hexdigest()
    return out


def bench_module(name):
    """The benchmark script benchmarks/NAME.py imported as a module (its folder on sys.path only while importing)."""
    import importlib
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.pop(0)
