"""Every file the project writes goes through :func:`atomic_path`.

``with atomic_path(target) as tmp:`` makes a fresh private folder beside the target
(``os.mkdir`` of a name never used: it fails on any existing name or link, and names are
drawn until one is free), yields ``tmp``, a path inside it with the target's own name
(so h5py, torch.save, savefig, meshio and np.savez write to a plain new file), then
fsyncs it, renames it onto the target, fsyncs the folder and removes the private folder.
On any failure the temporary is removed and the target is left as it was. Nothing is
ever opened by a predictable name, so a stale link at a name like ``OUT.tmp`` is never
written through. Several targets in one folder (an XDMF file and its heavy data) are
written and renamed together, the first given last.

A write that fails for lack of room (``ENOSPC``, or ``EFBIG`` under a file-size limit,
also when a library hides the errno) is raised as :class:`NoRoom`, an OSError whose
one-line message names the target. ``room_for`` checks the room before a write that
must not fail half-way (HDF5 can crash when its writes fail): a generous estimate of
the bytes against the free space and the process's file-size limit.

Files appended in place are the two exceptions: particle trajectories (their checkpoint,
written by this helper, counts the last good frame, and a resume truncates the file to it) and
live logs (:func:`open_log`: a record of a process while it runs, never an input or a result,
opened without following a link at its name).
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
from pathlib import Path

#: Free space kept beyond twice the bytes a write needs (HDF5 metadata, B-tree nodes, other writers).
MARGIN = 1 << 20
#: How many names :func:`atomic_path` tries before giving up.
TRIES = 64


class NoRoom(OSError):
    """A write refused or failed for lack of room; str() is one line naming the file."""

    def __str__(self):
        return room_message(self.errno, self.filename)


def room_message(code, path):
    """The one line for a full file system (ENOSPC) or a file-size limit (EFBIG) while writing ``path``."""
    if code == errno.EFBIG:
        return (f"file size limit exceeded while writing {path}; allowed: a larger limit (ulimit -f) "
                "or smaller output")
    return f"no space left on device while writing {path}; allowed: free space there, or another output folder"


def temporary_names(target):
    """Default name source: hidden, random names beside ``target``."""
    target = Path(target)
    while True:
        yield target.parent / f".{target.name}.{secrets.token_hex(8)}.tmp"


def _fsize_limit():
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return None
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    return None if soft == resource.RLIM_INFINITY else soft


def room_for(path, nbytes, grows=False):
    """Raise :class:`NoRoom` unless ``path``'s file system has 2 nbytes + MARGIN free, and the
    file-size limit lets the file reach nbytes + 64 KiB (beyond its size now, where it ``grows``)."""
    path = Path(path)
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    st = os.statvfs(folder)
    if st.f_bavail * st.f_frsize < 2 * int(nbytes) + MARGIN:
        raise NoRoom(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    limit = _fsize_limit()
    base = path.stat().st_size if grows and path.exists() else 0
    if limit is not None and base + int(nbytes) + 65536 > limit:
        raise NoRoom(errno.EFBIG, os.strerror(errno.EFBIG), str(path))


def _chain(exc):
    seen = []
    while exc is not None and exc not in seen:
        seen.append(exc)
        exc = exc.__cause__ or exc.__context__
    return seen


def lack_of_room_in(text):
    """ENOSPC or EFBIG when a message (a library's, or a child process's one line: room_message's
    wording) says the write failed for lack of room; None otherwise."""
    low = str(text).lower()
    if "no space left" in low or "errno = 28" in low or "[errno 28]" in low:
        return errno.ENOSPC
    if "file too large" in low or "file size limit exceeded" in low or "errno = 27" in low or "[errno 27]" in low:
        return errno.EFBIG
    return None


def _lack_of_room(exc, tmp):
    """ENOSPC or EFBIG when the failure was for lack of room (also where a library kept only the text)."""
    for e in _chain(exc):
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EFBIG):
            return e.errno
        code = lack_of_room_in(e)
        if code is not None:
            return code
    if not isinstance(exc, Exception):
        return None
    limit = _fsize_limit()
    try:
        size = os.stat(tmp).st_size if os.path.exists(tmp) else 0
        if limit is not None and size >= limit - 65536:
            return errno.EFBIG
        st = os.statvfs(os.path.dirname(tmp))
        if st.f_bavail * st.f_frsize < 65536:
            return errno.ENOSPC
    except OSError:
        return None
    return None


def _fsync(path, flags=os.O_RDONLY):
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _missing_folders(folder):
    """The folders ``folder.mkdir(parents=True)`` would make, deepest first."""
    missing = []
    folder = Path(folder)
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    return missing


def _remove_empty(folders):
    """Remove the folders a failed write made (deepest first), where they are still empty."""
    for f in folders:
        try:
            f.rmdir()
        except OSError:
            return


@contextlib.contextmanager
def atomic_path(target, *others, size=None, names=None):
    """Yield a fresh temporary path for ``target`` (a tuple, one per target, with ``others``:
    files in the same folder); on success each is fsynced and renamed onto its target.

    size: bytes the write needs at most (checked first with :func:`room_for`; None: not checked).
    names: an iterable of folder paths to try for the private folder (default :func:`temporary_names`)."""
    targets = [Path(target), *map(Path, others)]
    folder = targets[0].parent
    if any(t.parent != folder for t in targets):
        raise ValueError("atomic_path: every target must be in the same folder")
    if size is not None:
        room_for(targets[0], size)
    made = _missing_folders(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = iter(temporary_names(targets[0]) if names is None else names)
    for _ in range(TRIES):
        private = Path(next(names))
        try:
            os.mkdir(private, 0o700)
            break
        except FileExistsError:
            continue
        except OSError as exc:
            _remove_empty(made)
            if exc.errno in (errno.ENOSPC, errno.EFBIG):
                raise NoRoom(exc.errno, exc.strerror, str(targets[0])) from None
            raise
    else:
        _remove_empty(made)
        raise FileExistsError(errno.EEXIST, f"no free temporary name after {TRIES} tries", str(targets[0]))
    tmps = [private / t.name for t in targets]
    try:
        yield tmps[0] if len(tmps) == 1 else tuple(tmps)
        mask = os.umask(0)
        os.umask(mask)
        for tmp in tmps:
            if os.path.isfile(tmp) and not os.path.islink(tmp):
                os.chmod(tmp, 0o666 & ~mask)
                _fsync(tmp)
        for tmp, t in reversed(list(zip(tmps, targets))):
            if os.path.lexists(tmp):
                os.replace(tmp, t)
        _fsync(folder)
    except BaseException as exc:
        code = None if isinstance(exc, NoRoom) else _lack_of_room(exc, tmps[0])
        shutil.rmtree(private, ignore_errors=True)
        _remove_empty(made)
        if code is not None:          # (a NoRoom from within keeps the file it names)
            raise NoRoom(code, os.strerror(code), str(targets[0])) from None
        raise
    shutil.rmtree(private, ignore_errors=True)


@contextlib.contextmanager
def locked(path, wait=False):
    """Hold an exclusive ``flock`` on ``path``: a folder (nothing is made in it), or a lock file
    (created empty, never through a link, never written). The kernel releases it when the process
    ends, however it ends. Raises BlockingIOError where another holds it and not ``wait``."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    if os.path.isdir(path):
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    else:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except OSError as exc:
            if exc.errno not in (errno.EOPNOTSUPP, errno.ENOLCK, errno.EINVAL):  # a file system without locks: go on
                raise
        yield
    finally:
        os.close(fd)


def hold(folder):
    """Make ``folder`` if need be and hold it with :func:`locked` (nothing written in it) until the
    returned holder's ``release()``: the one folder lock of run, simulate and ensemble. Raises
    BlockingIOError while another process holds it; the kernel releases it when a holder is killed."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    holder = locked(folder)
    holder.__enter__()
    holder.release = lambda: holder.__exit__(None, None, None)
    return holder


def open_log(path):
    """A live log at ``path``, open for appending text line by line (a member's output while it runs).

    A link at the name is removed and never followed (its target is left alone); a plain file
    there is kept and appended to, so a resumed run's log follows the earlier runs' (their lines
    are the only record of those runs' speed). The one writer besides :func:`atomic_path` and the
    trajectories."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        fd = os.open(path, flags, 0o666)
    except OSError as exc:
        if exc.errno != errno.ELOOP:
            raise
        os.unlink(path)
        fd = os.open(path, flags | os.O_EXCL, 0o666)
    return os.fdopen(fd, "w")


def atomic_write_text(path, text):
    """Write text to ``path`` through :func:`atomic_path`."""
    with atomic_path(path, size=len(text.encode())) as tmp:
        with open(tmp, "x") as fh:
            fh.write(text)
    return Path(path)
