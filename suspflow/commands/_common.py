"""What the command modules share: the one-line usage error, the output-path check, flag values
checked against a stage's scene keys, and the parsing of series flags."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..cli_text import spelled


class UsageError(Exception):
    """Bad command-line use; one line."""


def series(text, name, words=("data", "closure")):
    """A number, one of ``words``, or the path of an existing (gamma, value) table."""
    if text is None:
        return None
    try:
        v = float(text)
    except ValueError:
        if text in words:
            return text
        if Path(text).is_file():
            return text
        raise UsageError(f"{name} {text!r}: allowed: a number, {', '.join(words)} or an existing (gamma, value) "
                         "table file") from None
    if not math.isfinite(v):
        raise UsageError(f"{name} {text!r}: allowed: a finite number")
    return v


def out_path(path, suffixes, name="-o", inputs=(), companions=()):
    """The output path, checked before any work: an allowed file type, and neither it nor a file
    written beside it (``companions``: e.g. the heavy data of an XDMF file, a figure, trained
    bases) is a folder, unwritable, or one of the command's inputs."""
    from ..outputs import check_written

    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UsageError(f"{name} {path}: allowed file types: {', '.join(suffixes)}")
    written = [(p, "the output")] + [(Path(c), "the file written beside it") for c in companions]
    check_written(written, [(src, "") for src in inputs if src], f"{name} {path}")
    return p


def check_flags(opts, schema, flags=None):
    """Check command-line values against the stage's scene schema (one set of bounds for both):
    a value out of range is ``--flag value: allowed ...``. ``None`` values mean the default."""
    from ..schema import BadValue, fmt

    for key, value in opts.items():
        if value is None or key not in schema:
            continue
        try:
            schema[key].check(value)
        except BadValue as exc:
            flag = spelled(key, (flags or {}).get(key, "--" + key.replace("_", "-")))
            shown = "x".join(str(v) for v in value) if isinstance(value, list) else fmt(value)
            allowed = str(exc)
            if isinstance(value, float) and not np.isfinite(value) and allowed.startswith("a number"):
                allowed = "a finite number" + allowed[len("a number"):]
            raise UsageError(f"{flag} {shown}: allowed: {allowed}") from None


def load(path):
    """Profiles of an input file; the error says what to do with a table or a trajectory."""
    from ..stages._inputs import load_profiles

    return load_profiles(path)


def torch_flags(s, what=""):
    """--device, --threads and -q of the commands that train torch networks."""
    s.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help=f"{what}torch device")
    s.add_argument("--threads", type=int, default=1, help=f"{what}torch CPU threads (default 1)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
