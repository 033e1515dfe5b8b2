"""Output paths checked before any work: every file a command will write is a writable file path
(not a folder, in a folder that exists or can be made) and none of them is one of its inputs.

Used by every command (``suspflow.cli``) for its main output and the files it writes beside it
(e.g. ``OUT.gnn.pt``, ``OUT.png``, the heavy data of an XDMF file), and by ``suspflow run`` for
the fixed names its stages write into the output folder.
"""

from __future__ import annotations

import os
from pathlib import Path


class OutputPathError(Exception):
    """An output path that would be unusable or overwrite an input; str() is one line."""


def same_file(a, b):
    a, b = Path(a), Path(b)
    try:
        if a.resolve() == b.resolve():
            return True
    except (OSError, RuntimeError):  # RuntimeError: a symbolic link loop (Python < 3.13)
        return False
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def link_loop(path):
    """``a -> b -> a`` when ``path`` runs into a loop of symbolic links (ELOOP), else None."""
    import errno

    try:
        os.stat(path)
        return None
    except OSError as exc:
        if exc.errno != errno.ELOOP:
            return None
    chain, p = [os.path.normpath(path)], Path(path)
    while p.is_symlink() and len(chain) < 6:
        p = p.parent / os.readlink(p)
        chain.append(os.path.normpath(p))
        if chain[-1] in chain[:-1]:
            return " -> ".join(chain)
    return " -> ".join(chain) + (" -> ..." if p.is_symlink() else "")


def writable_folder(path, label):
    """Raise unless ``path``'s folder exists and is writable, or can be made (its nearest existing
    ancestor is a writable folder)."""
    anc = Path(path).parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise OutputPathError(f"{label}: {anc} is a file, not a folder; allowed: a path in a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputPathError(f"{label}: the folder {anc} is not writable; allowed: a path in a writable folder")


def check_written(written, inputs, label):
    """Check the files a command will write.

    written: [(path, what)] (``what`` names the output, e.g. "the [sbm] stage's figure");
    inputs: [(path, what)] of the files it reads (missing or empty entries are skipped);
    label: how the user gave the output (e.g. ``-o out/``), the start of the error line.
    """
    for path, what in written:
        p = Path(path)
        loop = link_loop(p)
        if loop:
            raise OutputPathError(f"{label}: {p} ({what}) runs into a loop of symbolic links ({loop}); allowed: a new "
                                  "path, a file or a link to one")
        if p.is_dir():
            raise OutputPathError(f"{label}: {p} ({what}) is a directory; allowed: a file path")
        if p.exists() and not p.is_file():
            raise OutputPathError(f"{label}: {p} ({what}) is not a regular file; allowed: a new path or a file")
        writable_folder(p, label)
        if p.is_file() and not os.access(p, os.W_OK) and not os.access(p.parent, os.W_OK | os.X_OK):
            raise OutputPathError(f"{label}: {p} ({what}) is not writable")
    for src, src_what in inputs:
        loop = src and link_loop(src)
        if loop:
            raise OutputPathError(f"{src} ({src_what or 'an input'}) runs into a loop of symbolic links ({loop}); "
                                  "allowed: an existing file or a link to one")
    for path, what in written:
        for src, src_what in inputs:
            if src and same_file(path, src):
                raise OutputPathError(f"{label}: {what} {path} would overwrite the input {src}"
                                      + (f" ({src_what})" if src_what else "") + "; allowed: an output path that "
                                      "is none of the inputs")
