"""The ``suspflow`` command: run scenes and the individual solvers.

Each subcommand is one module of ``suspflow.commands`` (its flags and its handler); this module
builds the parser from them and runs one. Every error that bad input can cause is printed as one
line, ``suspflow: error: ...``, with exit status 2 and nothing written.
"""

from __future__ import annotations

import argparse
import sys

from .cli_text import record_spellings as _record_spellings, version_text as _version
from .commands import registered
from .commands._common import UsageError

_REGISTERED = registered()
COMMANDS = tuple(_REGISTERED)
#: cmd_NAME: each command's handler, looked up here when it runs (so that a wrapper may replace one).
globals().update({f"cmd_{name}": mod.run for name, mod in _REGISTERED.items()})


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # main prints "suspflow: error: ", so a subcommand's message starts with the subcommand alone
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        raise UsageError(f"{command}: {message}" if command else message)


def build_parser():
    p = _Parser(prog="suspflow", description="Particle stress development in suspension Poiseuille flows.",
                epilog="`suspflow COMMAND --help` describes a command; `suspflow check SCENE` validates a scene "
                       "(cases/ holds examples, cases/quickstart.toml runs in seconds).")
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    for name, mod in _REGISTERED.items():
        mod.add_arguments(sub.add_parser(name, help=mod.HELP, description=mod.DESCRIPTION))
    return p


def _known_errors():
    from continuum.derivatives import DerivativeError
    from continuum.profiles import ProfilesError
    from continuum.recovery import RecoveryError

    from .schema import SceneError

    from continuum.conservation import FluxError
    from continuum.momentum import ClosureError
    from continuum.series import SeriesError
    from continuum.smoothing import SmoothingError

    from .phi_route import RouteError

    try:
        from inverse.mor_settings import MORError

        errs_mor = [MORError]
    except ImportError:
        errs_mor = []
    from .ensemble import EnsembleError
    from .outputs import OutputPathError

    errs = errs_mor + [EnsembleError, OutputPathError, UsageError, SceneError, ProfilesError, RecoveryError, DerivativeError, FluxError, ClosureError,
            SeriesError, SmoothingError, RouteError]
    try:
        from inverse.calibration import CalibrationError

        errs.append(CalibrationError)
    except ImportError:
        pass
    try:
        from continuum.sbm import SBMError, SBMSolveError

        errs += [SBMError, SBMSolveError]
    except ImportError:
        pass
    try:
        from particles.motion.dynamics import GuardError
        from particles.errors import RunError

        errs += [GuardError, RunError]
    except ImportError:
        pass
    return tuple(errs)


class _HeldWarnings:
    """Numerical warnings (RuntimeWarning: numpy's overflow, invalid value, ...) held back while a
    command runs: printed when it succeeds, dropped when it ends in its one-line error (which
    then says what was wrong). Other warnings (e.g. solver convergence) are printed at once."""

    def __enter__(self):
        import warnings

        self.held = []
        self._orig = warnings.showwarning

        def hold(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, RuntimeWarning):
                self.held.append((message, category, filename, lineno, file, line))
            else:
                self._orig(message, category, filename, lineno, file, line)
        warnings.showwarning = hold
        return self

    def __exit__(self, *exc):
        import warnings

        warnings.showwarning = self._orig
        return False

    def release(self):
        for w in self.held:
            self._orig(*w)
        self.held = []


def main(argv=None):
    import contextlib
    import signal

    with contextlib.suppress(AttributeError, ValueError):  # past a file-size limit a write fails with EFBIG
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)          # instead of killing the process (main thread only)
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        # nothing asked: the help is the answer (exit 0, like --help); no input was bad
        parser.print_help()
        return 0
    held = _HeldWarnings()
    try:
        with held:
            _record_spellings(parser, argv)
            args = parser.parse_args(argv)
            if not args.command:
                raise UsageError("a command is needed; allowed: " + ", ".join(COMMANDS))
            code = globals()[f"cmd_{args.command}"](args)
        held.release()
        return code
    except BrokenPipeError:  # the reader of stdout went away (`suspflow ... | head`): no error of the input
        import os

        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())   # no second error at exit
        return 141                                                          # 128 + SIGPIPE, as other tools
    except _known_errors() as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"suspflow: error: {msg}", file=sys.stderr)
        return 2
    except MemoryError:  # a size the estimates let through (e.g. other processes hold the memory)
        from .resources import machine_memory

        print(f"suspflow: error: ran out of memory (this machine has {machine_memory() / 2**30:.3g} GiB); allowed: "
              "smaller sizes (mesh, quadrature, grid, network)", file=sys.stderr)
        return 2
    except OSError as exc:  # a path the system refuses (missing folder, a file in the way, permissions, disk full)
        import errno

        from continuum.files import room_message

        if exc.errno in (errno.ENOSPC, errno.EFBIG):
            print(f"suspflow: error: {room_message(exc.errno, exc.filename)}", file=sys.stderr)
            return 2
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"suspflow: error: {where}{exc.strerror or exc}; allowed: a writable path whose folders exist or "
              "can be made", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("suspflow: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
