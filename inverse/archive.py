"""Model files (MOR-Physics operators, GNN bases) are zip archives as ``torch.save`` writes them; here
their entries' sizes are checked before torch inflates anything, so that a damaged or hostile file
(a zip bomb: megabytes on disk, gigabytes inflated) is a one-line error, not memory exhaustion.

``torch.save`` stores every entry uncompressed: its inflated size equals its stored size and the
entries together are no larger than the file. A model file is refused when an entry would inflate
to more than ``MAX_RATIO`` times its stored size (plus ``RATIO_SLACK``), when the entries would
inflate to more than ``MAX_INFLATED`` in all (the pickle entry to more than ``MAX_PICKLE``), when an
entry's data run past the end of the file, or when a compressed entry's stream does not inflate to
exactly its declared size (inflated in ``CHUNK`` pieces, so checking costs no memory).
"""

from __future__ import annotations

import os
import zipfile
import zlib

#: Most bytes the entries of one model file may inflate to (a MOR operator of width 2048 and depth 64
#: in float32 is 2.2e9 bytes; the defaults, width 64 and depth 32, 1.1e6).
MAX_INFLATED = 4 << 30
#: Most bytes of the pickle entry (settings, species, scaling and the training report).
MAX_PICKLE = 256 << 20
#: Most entries (one per tensor and a few more; a MOR operator of depth 512 has about 3100 tensors).
MAX_ENTRIES = 65536
#: Largest inflated / stored size of an entry, and the bytes any entry may add beyond it.
MAX_RATIO = 16
RATIO_SLACK = 1 << 20
CHUNK = 1 << 20


def _size(n):
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n} bytes"


def archive_problem(path, max_inflated=MAX_INFLATED):
    """None when the model file at ``path`` may be handed to ``torch.load``; else what is wrong with it
    (one line, without the path, ending in what is allowed)."""
    allowed = ("allowed: a model file as suspflow writes it (entries stored uncompressed, at most "
               f"{_size(max_inflated)} in all)")
    try:
        disk = os.path.getsize(path)
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as exc:
        return f"not a zip archive as torch.save writes it ({exc}); {allowed}"
    with zf:
        infos = zf.infolist()
        if len(infos) > MAX_ENTRIES:
            return f"{len(infos)} archive entries; {allowed} and at most {MAX_ENTRIES} entries"
        total = 0
        for info in infos:
            name, size, stored = info.filename, info.file_size, info.compress_size
            total += size
            if size > MAX_RATIO * stored + RATIO_SLACK:
                return (f"archive entry {name!r} would inflate to {_size(size)} from {_size(stored)} on disk "
                        f"(a zip bomb, or a damaged file); {allowed}")
            if info.compress_type == zipfile.ZIP_STORED and size != stored:
                return f"archive entry {name!r} is stored with {stored} bytes but declares {size}; {allowed}"
            if info.header_offset + stored > disk:
                return (f"archive entry {name!r} runs past the end of the file ({_size(disk)}: truncated?); "
                        f"{allowed}")
            if name.endswith("data.pkl") and size > MAX_PICKLE:
                return f"archive entry {name!r} would inflate to {_size(size)}; {allowed} (at most " \
                       f"{_size(MAX_PICKLE)} of settings and report)"
        if total > max_inflated:
            return f"its archive entries would inflate to {_size(total)} in all; {allowed}"
        for info in infos:
            if info.compress_type == zipfile.ZIP_STORED:
                continue
            n = 0
            try:
                with zf.open(info) as fh:  # stops at the declared size; a wrong CRC-32 raises
                    while chunk := fh.read(CHUNK):
                        n += len(chunk)
            except (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, EOFError, OSError) as exc:
                return f"archive entry {info.filename!r} cannot be inflated ({exc}); {allowed}"
            if n != info.file_size:
                return (f"archive entry {info.filename!r} inflates to {n} bytes but declares {info.file_size}; "
                        f"{allowed}")
    return None
