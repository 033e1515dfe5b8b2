"""Shared by the command-line tests: run ``suspflow`` in-process and capture its output."""

from pathlib import Path

from suspflow.cli import main

ROOT = Path(__file__).resolve().parents[2]


def run_cli(args, capsys):
    """(exit status, stdout, stderr) of ``suspflow ARGS``."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err
