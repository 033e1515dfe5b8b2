"""Synthetic measurements: a model's profiles sampled as an experiment or a particle code would give them.

``measurement_grid`` gives the points (uniform, or Gauss-Legendre as public FCM data
use them) on a window of the channel; ``sampling_noise`` adds noise of a given rms to a
field, independent from one y to the next and, optionally, correlated along the strain
with correlation exp(-|gamma_k - gamma_l| / length) (an average over a slowly
rearranging particle configuration is correlated over a few strain units).
"""

from __future__ import annotations

import numpy as np

from .profiles import Profiles
from .smoothing import exponential_correlation

GRIDS = ("uniform", "gauss-legendre")


def measurement_grid(window, shape, grid="gauss-legendre"):
    """(y, gamma) points of a (ny, ngamma) grid on the window (y0, y1, gamma0, gamma1)."""
    y0, y1, g0, g1 = (float(v) for v in window)
    ny, ng = (int(v) for v in shape)
    if grid == "uniform":
        return np.linspace(y0, y1, ny), np.linspace(g0, g1, ng)
    if grid == "gauss-legendre":
        xy, _ = np.polynomial.legendre.leggauss(ny)
        xg, _ = np.polynomial.legendre.leggauss(ng)
        return y0 + 0.5 * (y1 - y0) * (xy + 1), g0 + 0.5 * (g1 - g0) * (xg + 1)
    raise ValueError(f"grid {grid!r}; allowed: {', '.join(GRIDS)}")


def sampling_noise(shape, gamma, rms, correlation_length=0.0, rng=None):
    """Noise (ny, ng): white in y, exponentially correlated along gamma (0: white), standard deviation rms."""
    rng = np.random.default_rng(rng)
    z = rng.standard_normal(shape)
    if correlation_length:
        C = exponential_correlation(gamma, correlation_length)
        L = np.linalg.cholesky(C + 1e-12 * np.eye(len(gamma)))
        z = z @ L.T
    return rms * z


def noisy_measurement(truth: Profiles, fields=("phi",), rms=0.0, correlation_length=0.0, seed=0,
                      keep_attrs=("H_y", "f_D", "phi_B", "sigma_w", "radius_large", "radius_small", "beta",
                                  "lambda", "bulk_velocity")):
    """The fields of ``truth`` (noise added to phi only) and the attributes a measurement would record."""
    rng = np.random.default_rng(seed)
    out = {}
    for sp in truth.species:
        out[sp] = {}
        for name in fields:
            if not truth.has(name, sp):
                continue
            v = truth.field(name, sp)
            measured = sp != "all" or not truth.bidisperse()  # bidisperse: each species is measured
            if name == "phi" and rms > 0 and measured:
                v = v + sampling_noise(v.shape, truth.gamma, rms, correlation_length, rng)
            out[sp][name] = v
    if truth.bidisperse() and "all" in out and "phi" in out["all"] and "phi" in fields:
        out["all"]["phi"] = out["large"]["phi"] + out["small"]["phi"]
    out = {sp: fs for sp, fs in out.items() if fs}
    attrs = {k: truth.attrs[k] for k in keep_attrs if k in truth.attrs}
    attrs.update(source="synthetic measurement", noise_rms=float(rms),
                 noise_correlation_length=float(correlation_length), noise_seed=int(seed))
    return Profiles(truth.y, truth.gamma, out, attrs)


PAPER_WINDOW = (5.0, 35.0, 1.0, 200.0)   # the paper's data: y in (5a, 35a), gamma in (1, 200)
PAPER_SHAPE = (256, 128)                 # ... on 256 x 128 Gauss-Legendre points


def sbm_measurement(params=None, shape=PAPER_SHAPE, window=PAPER_WINDOW, grid="gauss-legendre", tol=1e-7,
                    n_y=256, progress=False):
    """The forward balance model (continuum.sbm) sampled on a measurement grid, noise free: the truth."""
    from .sbm import ChannelSBM, SBMNumerics, SBMParams, to_profiles

    params = params or SBMParams()
    y, gamma = measurement_grid(window, shape, grid)
    solver = ChannelSBM(params, SBMNumerics(n_y=n_y, tol=tol))
    states, times, _ = solver.integrate(gamma, progress=progress)
    return to_profiles(solver, states, times, y, gamma)
