"""Progress bars that suit where they are shown: a tqdm bar on a terminal, plain periodic lines in
a log file or pipe (each refresh its own line, no carriage returns running into the next report)."""

from __future__ import annotations

import sys


class _Lines:
    """A text stream for tqdm off a terminal: every refresh becomes one line of its own."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, s):
        lines = [part.rstrip() for part in s.replace("\r", "\n").split("\n")]
        lines = [part for part in lines if part.strip()]
        if lines:
            self.stream.write("\n".join(lines) + "\n")

    def flush(self):
        self.stream.flush()


def progress_bar(total, tty_interval=0.5, log_interval=30.0, stream=None, **kw):
    """A tqdm bar on ``stream`` (default stderr): refreshed every ``tty_interval`` s on a terminal,
    else a plain line every ``log_interval`` s and one at the end."""
    from tqdm import tqdm

    stream = sys.stderr if stream is None else stream
    tty = bool(getattr(stream, "isatty", lambda: False)())
    if tty:
        return tqdm(total=total, file=stream, mininterval=tty_interval, **kw)
    kw.setdefault("leave", True)
    return tqdm(total=total, file=_Lines(stream), mininterval=log_interval, ncols=100, **kw)
