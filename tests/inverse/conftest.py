"""Session fixtures: forward-model truths for calibration and the model-regularised route.

``sbm_truth``: the paper's channel with the closure defaults; ``sbm_truth_off``: the same
channel with alpha = 4.5, K_n = 0.9, xi = 0.6, phi_m = 0.66 (so a fit must move every
parameter); both on the paper's 256 x 128 Gauss-Legendre grid of (5a, 35a) x (1, 200).
"""

import pytest

from continuum.sbm import SBMParams
from continuum.synthetic import sbm_measurement

OFF_DEFAULT = dict(alpha=4.5, K_n=0.9, xi=0.6, phi_m=0.66)


@pytest.fixture(scope="session")
def sbm_truth():
    return sbm_measurement()


@pytest.fixture(scope="session")
def sbm_truth_off():
    return sbm_measurement(SBMParams(**OFF_DEFAULT))
