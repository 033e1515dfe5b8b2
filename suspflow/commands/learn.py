"""`suspflow learn`: learn the particle stress operator u_z -> sigma22 (MOR-Physics)."""

from __future__ import annotations

from pathlib import Path

from continuum.settings import spec

from ..cli_text import alias
from ..params import add_flags
from ..resources import device_problem
from ._common import UsageError, check_flags, out_path, torch_flags

NAME = "learn"
RANK = 90
HELP = "learn the particle stress operator u_z -> sigma22 (MOR-Physics)"
DESCRIPTION = (
    'Learn the particle stress operator u_z -> sigma22 (MOR-Physics) from profiles with u_z and sigma22 '
    '(e.g. from `suspflow forward` or a particle run); writes the model (.pt) and a figure (.png).')


def add_arguments(s):
    s.add_argument("method", choices=("mor",), help="operator learning method")
    s.add_argument("data", nargs="+", help="training profiles (.h5) with u_z and sigma22")
    s.add_argument("-o", "--output", required=True, help="model file (.pt)")
    s.add_argument("--test", nargs="+", help="profiles held out entirely (generalisation)")
    from inverse.mor_settings import MORSettings

    add_flags(s, MORSettings, [n for n in spec(MORSettings) if n != "residual"], {"width": "--hidden-width"})
    alias(s, "--hidden-width", "--width")
    s.add_argument("--plain", action="store_true", help="a plain ELU stack instead of the residual form")
    torch_flags(s)


def run(args):
    from ..stages.learn import learn

    out = out_path(args.output, (".pt",), inputs=list(args.data) + list(args.test or []),
                    companions=(Path(args.output).with_suffix(".png"),))
    for p in list(args.data) + list(args.test or []):
        if not Path(p).is_file():
            raise UsageError(f"{p}: no such file")
    opts = {k: getattr(args, k) for k in ("width", "depth", "steps", "lr", "batch", "validate_every", "seed", "n_y",
                                          "dtype", "device", "threads")}
    opts["residual"] = not args.plain
    opts.update(inputs=args.inputs, split=args.split, window=args.window)
    from ..stages.learn import SCHEMA, check_learn_memory

    check_flags({k: opts[k] for k in ("device", "threads")}, SCHEMA)
    if device_problem(args.device):
        raise UsageError(f"--device {args.device}: {device_problem(args.device)}; allowed: cpu")

    def too_big(msg):
        raise UsageError(f"learn: {msg}")
    check_learn_memory(opts, too_big)
    _, lines = learn(args.data, opts, args.test or (), progress=not args.quiet, out=out)
    for line in lines:
        print(line)
    return 0
