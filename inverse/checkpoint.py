"""What the saved models (GNN bases, MOR operators) store beside their tensors."""

from __future__ import annotations

import numpy as np
import torch


def plain(obj):
    """Report data as python scalars, lists and dicts only, so that ``torch.load(weights_only=True)`` reads them."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, (np.ndarray, torch.Tensor)):
        return obj.tolist()
    return obj
