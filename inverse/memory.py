"""Memory of the inverse methods' training, estimated from their settings alone (no torch import, before
anything is allocated); checked against this machine's memory by ``continuum.memory.memory_problem``."""

from __future__ import annotations

from continuum.memory import BYTES_BASE  # the interpreter and its libraries

#: GNN bytes per (quadrature point x width of the widest basis): two hidden layers, their gradients
#: and the least-squares features.
BYTES_GNN = 32

def gnn_bytes(points, width0, n_bases, n_species=1):
    """(bytes, widest basis) of a GNN training on ``points`` nodes (training and validation together):
    the widest basis is width0 * 2^(n_bases - 1)."""
    w = int(width0) * 2 ** (int(n_bases) - 1)
    return points * w * BYTES_GNN * n_species, w


def mor_bytes(width, depth, n_y, batch, dtype):
    """(bytes, weights) of training a MOR-Physics operator: the two pointwise networks h and g (depth
    hidden width x width layers each) as weights, gradients and the two Adam moments, and the
    activations of a batch (kept for the backward pass)."""
    item = 8 if dtype == "float64" else 4
    params = 2 * ((depth + 2) * (width * width + width) + depth)
    activations = 2 * depth * width * batch * n_y * 4
    return item * (4 * params + activations) + BYTES_BASE, params
