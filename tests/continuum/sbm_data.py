"""Helpers of the phi-only tests: the recovery window, masks and errors (the data: continuum.synthetic)."""

import numpy as np

from continuum.synthetic import PAPER_WINDOW, sbm_measurement  # noqa: F401

RECOVERY_WINDOW = (5.0, 35.0, 20.0, 200.0)


def recovery_mask(prof, window=RECOVERY_WINDOW):
    return (prof.gamma >= window[2]) & (prof.gamma <= window[3])


def rel_l2(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))
