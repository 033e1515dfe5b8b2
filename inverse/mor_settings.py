"""Settings of the MOR-Physics operator learning (inverse.mor), without torch: the [learn] scene keys
and the ``learn`` flags are made from these fields' defaults, bounds and docs."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from continuum.settings import first_bad, setting

DTYPE_NAMES = ("float32", "float64")
INPUTS = ("u", "phi", "shear", "y")


class MORError(ValueError):
    """A MOR-Physics request that cannot be met; one-line message."""


@dataclass(frozen=True)
class MORSettings:
    """Architecture and training (defaults: the paper's Appendix A.3); each field's doc and bounds
    are in its metadata, from which the [learn] scene keys and the ``learn`` flags are made."""

    width: int = setting(64, "hidden width of h and g", lo=1, hi=4096)
    depth: int = setting(32, "hidden layers of h and g", lo=0, hi=512)
    residual: bool = setting(True, "ReZero residual form (false: a plain ELU stack)")
    steps: int = setting(10000, "Adam steps", lo=1, hi=10_000_000)
    lr: float = setting(1e-3, "Adam learning rate", lo=0.0, hi=1.0, lo_open=True)
    batch: int = setting(4, "strain snapshots per step (0: all training snapshots)", lo=0, hi=1_000_000)
    split: tuple = setting((0.6, 0.2, 0.2), "train, validation, test shares of the strain snapshots", item=float,
                           length=3, lo=0, hi=1)
    validate_every: int = setting(50, "steps between validation losses (the best is kept)", lo=1,
                                 hi=10_000_000)
    seed: int = setting(0, "seed of the split, the initialisation and the batches", lo=0, hi=2**31 - 1)
    n_y: int = setting(32, "points of the operator's uniform y grid over the window", lo=4, hi=4096)
    window: tuple = setting((5.0, 35.0, 20.0, 200.0), "[y0, y1, gamma0, gamma1] of the data used", item=float,
                            length=4)
    dtype: str = setting("float32", "floating point of the networks", choices=DTYPE_NAMES)
    inputs: tuple = setting(("u", "phi"), "pointwise input channels of h: u (u_z), phi, shear (du_z/dy), y", item=str,
                            choices=INPUTS)

    def validate(self):
        def bad(key, value, allowed):
            raise MORError(f"mor: {key} = {value!r}; allowed: {allowed}")

        first = first_bad(self)
        if first is not None:
            bad(*first)

        for key in ("width", "depth", "steps", "validate_every", "n_y", "batch", "seed"):
            lo, hi = (MORSettings.__dataclass_fields__[key].metadata[k] for k in ("lo", "hi"))
            v = getattr(self, key)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not lo <= v <= hi:
                bad(key, v, f"an integer in [{lo}, {hi}]")
        ins = tuple(self.inputs)
        if not ins or any(f not in INPUTS for f in ins) or len(set(ins)) != len(ins) or "u" not in ins:
            bad("inputs", list(self.inputs), f"distinct names from {', '.join(INPUTS)}, including u")
        if self.dtype not in DTYPE_NAMES:
            bad("dtype", self.dtype, " or ".join(DTYPE_NAMES))
        if not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and 0 < self.lr <= 1):
            bad("lr", self.lr, "a number in (0, 1]")
        sp = tuple(float(v) for v in self.split)
        if len(sp) != 3 or min(sp) < 0 or sp[0] <= 0 or sp[1] <= 0 or abs(sum(sp) - 1) > 1e-9:
            bad("split", self.split, "three fractions train, validation, test summing to 1 (train, validation > 0)")
        y0, y1, g0, g1 = self.window
        if not (y1 > y0 and g1 > g0):
            bad("window", self.window, "[y0, y1, gamma0, gamma1] with y1 > y0 and gamma1 > gamma0")
        return self
