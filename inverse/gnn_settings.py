"""Settings of the GNN stress recovery (inverse.gnn), without torch: the [recover] scene keys and
the ``recover --method gnn`` flags are made from these fields' defaults, bounds and docs."""

from __future__ import annotations

from dataclasses import dataclass

from continuum.settings import setting

from .quadrature import TRAINING_SHAPE

DEFAULT_EPOCHS = 400


@dataclass(frozen=True)
class GNNSettings:
    """Settings of the GNN stress recovery (paper Appendix A.2 schedule, stopped at ``tol``); the
    [recover] scene keys and the ``recover --method gnn`` flags are made from these fields."""

    n_bases: int = setting(7, "most basis functions (basis i has width width0 * 2^(i-1))", lo=1, hi=12)
    width0: int = setting(20, "width of the first basis network", lo=1, hi=4096)
    quadrature: tuple = setting(TRAINING_SHAPE, "Gauss-Legendre training points in y and gamma", item=int, length=2,
                                lo=2, hi=2048)
    epochs: int = setting(DEFAULT_EPOCHS, "training epochs per basis", lo=1, hi=1_000_000)
    tol: float = setting(1e-3, "stop adding bases once the relative energy error ||sigma - sigma_i||_a / "
                               "||sigma||_a (computable for least squares) meets this; 0: all n_bases (the "
                               "paper's schedule)", lo=0, hi=1)
    seed: int = setting(0, "seed of the initialisation", lo=0, hi=2**31 - 1)
    device: str = setting("cpu", "torch device", choices=("cpu", "cuda"))
    threads: int = setting(1, "torch CPU threads (1: small networks gain nothing from more, and a busy machine "
                              "makes more threads much slower)", lo=1, hi=256)
