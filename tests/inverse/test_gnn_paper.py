"""The paper's settings: 7 bases, widths 20 * 2^(i-1), 256 x 128 Gauss-Legendre (slow).

The paper gives no epoch budget. On CUDA every basis gets the default 400 epochs; on CPU
the wide bases get fewer (the least-squares output layer makes a basis useful after few
Adam steps): 300, 300, 300, 200, 100, 60, 30, which is what benchmarks/bench_gnn_paper.py
records (benchmarks/results/gnn_paper_*.md; 31-37 min per problem on one core).
``pytest -m slow tests/inverse/test_gnn_paper.py``.

Measured there (CPU, 1 thread, 31 and 37 min): relative L2 1.6e-8 (mono) and 1.7e-8
(coupled); relative energy error 1.9e-9 / 1.4e-9 after 7 bases, the same on the validation
rule; estimator ratios 0.86-1.00 (mono) and 0.79-1.00 (coupled) on every basis. (Before the
first-layer initialisation stopped shrinking with the width and the output layer was solved
by QR, the error stalled at 3-5e-7 after four bases and the ratios fell to 0.002; docs/gnn.md.)
"""

import numpy as np
import pytest
import torch

from continuum.manufactured import manufactured_problem
from inverse.gnn import recover_gnn

DEVICE = "cuda" if torch.cuda.is_available() else "cpu"
torch.set_num_threads(1)  # as the benchmark; two such runs at once on 2 cores must not oversubscribe
EPOCHS = 400 if DEVICE == "cuda" else [300, 300, 300, 200, 100, 60, 30]


@pytest.mark.slow
@pytest.mark.parametrize("kind,target", [("mono", 1e-3), ("coupled", 3e-3)])
def test_paper_settings_accuracy_and_estimator(kind, target):
    res = recover_gnn(manufactured_problem(kind), tol=0.0, quadrature=(256, 128), epochs=EPOCHS, device=DEVICE)
    bases = res.report["bases"]
    assert len(bases) == 7 and [b["width"] for b in bases] == [20 * 2**i for i in range(7)]
    assert all(b < a for a, b in zip(res.errors[:-1], res.errors[1:])), res.errors
    assert bases[-1]["rel_l2"] <= target
    for r in bases:
        assert r["estimate"] <= r["error_before"] * (1 + 1e-10), r
        assert r["ratio"] >= 0.5, r  # within a factor 2 on every basis
    assert res.errors[-1] <= 1e-8 * res.errors[0], res.errors
    ev = res.report["errors_validation"]
    assert ev[-1] <= 2 * res.errors[-1] * ev[0] / res.errors[0]  # no overfitting between the nodes
