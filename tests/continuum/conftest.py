"""Session fixtures: the forward model of the paper's channel sampled like public FCM data.

256 x 128 Gauss-Legendre points of y in (5a, 35a), gamma in (1, 200) (continuum.synthetic);
the model (P3, 256 elements per half gap, tol 1e-7) is the truth whose sigma22 and flux judge
the phi-only route. Built once per session (about 5 s each).
"""

import pytest

from continuum.sbm import SBMParams
from continuum.synthetic import sbm_measurement


@pytest.fixture(scope="session")
def sbm_truth():
    return sbm_measurement()


@pytest.fixture(scope="session")
def sbm_truth_bi():
    return sbm_measurement(SBMParams(kind="bidisperse", lam=0.6, beta=0.5))
