"""Progress bars that suit where they are shown: a tqdm bar on a terminal, plain periodic lines in
a log file or pipe (each refresh its own line, no carriage returns running into the next report).

Off a terminal a bar writes a line at most every ``log_interval`` seconds and one at the end:
``set_postfix`` / ``set_postfix_str`` only record the postfix for the next line (on a terminal
tqdm redraws at once, which in a log is a line per call). :func:`finish` ends a bar whose work
stopped early (e.g. a tolerance met) at 100 % with the reason, instead of leaving "1/3 33%"."""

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


def _log_bar_class():
    from tqdm import tqdm

    class LogBar(tqdm):
        """tqdm whose postfix waits for the next timed line."""

        def set_postfix(self, ordered_dict=None, refresh=True, **kwargs):
            super().set_postfix(ordered_dict, refresh=False, **kwargs)

        def set_postfix_str(self, s="", refresh=True):
            super().set_postfix_str(s, refresh=False)
    return LogBar


def progress_bar(total, tty_interval=0.5, log_interval=30.0, stream=None, **kw):
    """A tqdm bar on ``stream`` (default stderr): refreshed every ``tty_interval`` s on a terminal,
    else a plain line every ``log_interval`` s and one at the end."""
    from tqdm import tqdm

    stream = sys.stderr if stream is None else stream
    tty = bool(getattr(stream, "isatty", lambda: False)())
    if tty:
        return tqdm(total=total, file=stream, mininterval=tty_interval, **kw)
    kw.setdefault("leave", True)
    return _log_bar_class()(total=total, file=_Lines(stream), mininterval=log_interval, maxinterval=max(log_interval, 10.0),
                            ncols=120, **kw)


def finish(bar, note=""):
    """Close ``bar`` at 100 %: a bar whose work ended before its total (a tolerance met) takes the
    count reached as its total and ``note`` (e.g. "met tol") as its postfix."""
    if bar is None:
        return
    if bar.total is not None and bar.n < bar.total:
        bar.total = bar.n
    if note:
        bar.set_postfix_str(note, refresh=False)
    bar.close()
