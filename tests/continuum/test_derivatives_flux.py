"""Fluxes from stress (Eq. 11: polyfit and FE smoothing derivatives) and from volume fraction (Eq. 22)."""

import numpy as np
import pytest

from continuum.derivatives import DerivativeError, derivative_fe, derivative_polyfit, flux_from_phi, flux_from_stress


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


def test_flux_from_phi_eq22_analytic_and_conservative():
    """j = A sin(2 pi y/H) e^(-gamma/50) and the phi that conservation implies; both wall sides agree."""
    H, h, U, A = 40.0, 20.0, 1.3, 1e-3
    y = np.linspace(0, H, 201)
    g = np.linspace(0, 100, 101)
    Y, G = np.meshgrid(y, g, indexing="ij")
    phi = 0.4 + (h / U) * A * 2 * np.pi / H * np.cos(2 * np.pi * Y / H) * 50 * (np.exp(-G / 50) - 1)
    exact = A * np.sin(2 * np.pi * Y / H) * np.exp(-G / 50)
    for side in ("lower", "upper", "nearest"):
        j = flux_from_phi(y, g, phi, U, h, side=side)
        assert np.abs(j - exact).max() < 1e-3 * np.abs(exact).max(), side
    # second order in the strain spacing
    errs = []
    y = np.linspace(0, H, 2001)
    for n in (26, 51, 101):
        gg = np.linspace(0, 100, n)
        YY, GG = np.meshgrid(y, gg, indexing="ij")
        ph = 0.4 + (h / U) * A * 2 * np.pi / H * np.cos(2 * np.pi * YY / H) * 50 * (np.exp(-GG / 50) - 1)
        ex = A * np.sin(2 * np.pi * YY / H) * np.exp(-GG / 50)
        errs.append(np.abs(flux_from_phi(y, gg, ph, U, h) - ex).max())
    rate = -np.polyfit(np.log([26, 51, 101]), np.log(errs), 1)[0]
    assert rate > 1.8
