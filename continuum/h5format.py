"""The HDF5 file format of every file the project writes (profiles, trajectories, checkpoints).

Files are written with the file-format versions of HDF5 1.10 (``libver = LIBVER``: superblock
version 3, version-2 object headers, checksummed B-trees, heaps and chunk indices; trajectories,
appended to in place, with those of 1.8: ``APPEND_OPTIONS``), so that the library notices
damaged metadata instead of reading (or looping in) it, and every non-empty
dataset is chunked with the Fletcher-32 checksum filter, so that damaged data blocks are an
error on reading rather than wrong numbers. Readers of HDF5 1.10 and later (h5py >= 2.9,
MDAnalysis, ParaView) open these files.

String attributes are fixed-length UTF-8 (``text``; h5py returns them as bytes, ``as_str``
decodes): variable-length strings live in the global heap, which has no checksum. Only the
dimension-scale attributes HDF5 itself writes (DIMENSION_LIST, DIMENSION_LABELS) stay
variable-length; no suspflow reader reads them, and ``damage`` skips them.

Files of the older format (superblock version 0 or 1, as suspflow wrote before) carry no
checksums; ``probe`` reads such a file in a short-lived child process with a time limit, since
the HDF5 library can loop forever on some damaged old-format metadata.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

#: h5py's ``libver`` (low, high) of every file the project writes.
LIBVER = ("v110", "v110")
#: Keyword arguments of ``h5py.File`` for writing a file that is closed before anyone reads it
#: (profiles and checkpoints: a temporary, closed, then renamed).
FILE_OPTIONS = {"libver": LIBVER}
#: Keyword arguments of ``h5py.File`` for a file appended to in place (trajectories): the HDF5 1.8
#: versions (superblock 2, checksummed object headers, groups and attributes; the chunk index is
#: the older unchecksummed B-tree, the chunks keep their Fletcher-32). Superblock 3 records "open
#: for writing" in the file, so a writer killed mid-run would leave a file that no one can open.
APPEND_OPTIONS = {"libver": ("v108", "v108")}
#: How long the child process of ``probe`` may take to read an old-format file's metadata (s).
PROBE_TIMEOUT_S = 5.0

_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def dataset_options(shape, extendable=False):
    """Keyword arguments of ``create_dataset`` for data of ``shape``, wherever the data set is not
    scalar or empty: chunks with the Fletcher-32 checksum, after a light deflate (level 1). The
    deflate stream makes an all-zero chunk an error too: Fletcher-32 of zeros is zero, so a
    zeroed chunk with its zeroed checksum would pass the checksum alone. An ``extendable`` data set
    (given its chunks by the caller) gets them even while empty."""
    shape = tuple(shape)
    if not extendable and (not shape or 0 in shape):
        return {}
    return {"fletcher32": True, "compression": "gzip", "compression_opts": 1}


def text(value):
    """A string attribute value as fixed-length UTF-8, kept in the (checksummed) object header:
    variable-length strings live in the global heap, which has no checksum and on which a
    damaged file can make the HDF5 library loop."""
    return np.bytes_(str(value).encode("utf-8"))


def as_str(value):
    """An attribute value read back: fixed-length strings (bytes) decoded; anything else as is."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    return value


def superblock_version(path):
    """The HDF5 superblock version of ``path`` (0 and 1: no checksums; 2 and 3: checksummed
    metadata), or None when no HDF5 signature is found where the format puts it (offset 0, 512,
    1024, 2048, ...)."""
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            offset = 0
            while offset + 9 <= size:
                fh.seek(offset)
                head = fh.read(9)
                if head[:8] == _SIGNATURE:
                    return head[8]
                offset = 512 if offset == 0 else 2 * offset
    except OSError:
        return None
    return None


def checksummed(path):
    """Whether ``path`` is HDF5 with checksummed metadata (superblock version >= 2)."""
    v = superblock_version(path)
    return v is not None and v >= 2


def _vlen(attrs, key):
    """Whether attribute ``key`` holds variable-length data (kept in the unchecksummed global heap)."""
    import h5py

    dt = attrs.get_id(key).dtype
    return h5py.check_vlen_dtype(dt) is not None or (dt.kind == "O")


def _walk(f):
    def visit(name, obj):
        for key in obj.attrs:
            if not _vlen(obj.attrs, key):
                obj.attrs[key]

    visit("/", f)
    f.visititems(visit)


def damage(path):
    """None when the metadata of HDF5 file ``path`` read through; otherwise a short reason (one
    line). A checksummed file is read here (every object header, group index and attribute but the
    variable-length ones, the dimension-scale lists), which verifies each metadata checksum; its
    data blocks are verified by the Fletcher-32 filter as they are read. An old-format file is read
    in a child process with a time limit (``probe``). A file without the HDF5 signature gives None:
    opening it says what it is."""
    version = superblock_version(path)
    if version is None:
        return None                 # not HDF5 at all: opening it says so
    if version < 2:
        return probe(path)
    import h5py

    try:
        with h5py.File(path, "r", locking=False) as f:
            _walk(f)
    except Exception as exc:  # h5py reports damage as OSError, KeyError, RuntimeError or ValueError
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return f"damaged HDF5 ({msg})"
    return None


_PROBE = r"""
import sys, h5py
def visit(name, obj):
    for key in obj.attrs:
        obj.attrs[key]
    if isinstance(obj, h5py.Dataset) and obj.size * obj.dtype.itemsize <= (1 << 26):
        obj[()]
with h5py.File(sys.argv[1], "r", locking=False) as f:
    visit("/", f)
    f.visititems(visit)
"""


def probe(path, timeout=PROBE_TIMEOUT_S):
    """None when ``path`` (HDF5) can be read through (every attribute, and every data set up to
    64 MiB) within ``timeout`` seconds in a child process; otherwise a short reason. Checksummed
    files (``checksummed``) are not probed: the library detects their damage itself."""
    if checksummed(path):
        return None
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE, os.fspath(path)], capture_output=True,
                             timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return f"reading its metadata did not finish within {timeout:g} s (damaged old-format HDF5)"
    except OSError as exc:
        return f"cannot be checked ({exc.strerror or exc})"
    if res.returncode != 0:
        lines = [ln for ln in res.stderr.decode(errors="replace").splitlines() if ln.strip()]
        return f"damaged HDF5 ({lines[-1].strip() if lines else 'reading failed'})"
    return None
