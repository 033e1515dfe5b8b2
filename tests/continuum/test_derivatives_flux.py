"""Fluxes from stress (Eq. 11: polyfit and FE smoothing derivatives)."""

import numpy as np
import pytest

from continuum.derivatives import DerivativeError, derivative_fe, derivative_polyfit, flux_from_stress


def test_polyfit_degree20_exact_for_polynomials():
    y = np.linspace(5, 35, 75)
    p = np.polynomial.Polynomial(np.random.default_rng(1).standard_normal(21), domain=[5, 35])
    fit, d = derivative_polyfit(y, p(y)[:, None], degree=20)
    np.testing.assert_allclose(d[:, 0], p.deriv()(y), rtol=1e-6, atol=1e-6 * np.abs(p.deriv()(y)).max())


def test_fe_derivative_converges_for_smooth_data():
    y = np.linspace(0, 40, 161)
    f = np.sin(y / 6)
    _, d, _ = derivative_fe(y, f[:, None], alpha=1e-12)
    assert np.abs(d[:, 0] - np.cos(y / 6) / 6).max() < 1e-4


@pytest.mark.parametrize("noise", [0.01, 0.05])
def test_fe_derivative_beats_polyfit_on_noisy_stress(noise):
    """At realistic FCM noise levels the smoothing FE derivative is more accurate than the degree-20 fit."""
    y = np.linspace(5, 35, 121)
    rng = np.random.default_rng(7)
    clean = -0.6 * (1 - 0.2 * np.cos(np.pi * (y - 20) / 20))
    exact = -0.6 * 0.2 * np.pi / 20 * np.sin(np.pi * (y - 20) / 20)
    errs_fe, errs_poly = [], []
    for _ in range(5):
        data = clean + noise * 0.6 * rng.standard_normal(y.size)
        _, d_fe, alpha = derivative_fe(y, data[:, None])
        _, d_poly = derivative_polyfit(y, data[:, None])
        errs_fe.append(np.sqrt(np.mean((d_fe[:, 0] - exact) ** 2)))
        errs_poly.append(np.sqrt(np.mean((d_poly[:, 0] - exact) ** 2)))
    assert np.mean(errs_fe) < 0.5 * np.mean(errs_poly)
    assert np.mean(errs_fe) < 0.2 * np.abs(exact).max()


def test_flux_from_stress_uses_hindrance():
    y = np.linspace(5, 35, 61)
    sig = 0.01 * y[:, None] * np.ones((1, 3))
    k = np.full_like(sig, 0.5)
    np.testing.assert_allclose(flux_from_stress(y, sig, k, method="polyfit"), 0.005, rtol=1e-8)
    np.testing.assert_allclose(flux_from_stress(y, sig, k, method="fe"), 0.005, rtol=1e-6)
    with pytest.raises(DerivativeError, match="allowed: polyfit, fe"):
        flux_from_stress(y, sig, k, method="spline")
