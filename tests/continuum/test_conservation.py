"""Eq. 22 (flux from volume fraction) on data as they come: windowed, Gauss-Legendre, noisy."""

import numpy as np
import pytest

from sbm_data import RECOVERY_WINDOW, recovery_mask, rel_l2
from continuum.conservation import FluxError, flux_from_phi, mass_operator, mirror_operator, resolve_anchor
from continuum.momentum import closure_flow, closure_stress
from continuum.profiles import Profiles
from continuum.recovery import RecoveryProblem, recover_fe
from continuum.sbm import SBMParams
from continuum.smoothing import NoiseModel, PenalizedSpline, estimate_noise
from continuum.synthetic import sampling_noise


def recover(prof, phi_s, flux, g0=None, species="all", window=RECOVERY_WINDOW):
    """FE recovery (Q2, 64 x 32) of the truth's hindrance with the given phi, flux and boundary stress."""
    fields = {species: {"phi": phi_s, "flux": flux}}
    if g0 is None:
        fields[species]["sigma22"] = prof.field("sigma22", species)
    p = Profiles(prof.y, prof.gamma, fields, dict(prof.attrs))
    prob = RecoveryProblem.from_profiles(p, window=window, hindrance="richardson-zaki", boundary_stress=g0)
    sol = recover_fe(prob, (64, 32), 2)
    m = recovery_mask(prof, window)
    Y, G = np.meshgrid(prof.y, prof.gamma[m], indexing="ij")
    return sol.evaluate(Y, G)[0], prof.field("sigma22", species)[:, m]


def test_anchor_is_never_a_window_edge():
    y = np.linspace(5, 35, 31)
    assert resolve_anchor(y, 40.0) == "symmetry"
    assert resolve_anchor(np.linspace(0, 40, 41), 40.0) == "walls"
    assert resolve_anchor(np.linspace(0.25, 15, 41), 40.0) == "lower-wall"
    assert resolve_anchor(np.linspace(25, 39.9, 41), 40.0) == "upper-wall"
    with pytest.raises(FluxError, match="contain neither"):
        resolve_anchor(np.linspace(5, 15, 31), 40.0)
    with pytest.raises(FluxError, match="declared asymmetric"):
        resolve_anchor(y, 40.0, symmetric=False)
    # the mass operator integrates to the anchor: a uniform phi gives M = (y_a - y) phi
    W = mass_operator(y, 40.0, "symmetry")
    np.testing.assert_allclose(W @ np.full(y.size, 0.4), 0.4 * (20.0 - y), atol=1e-12)
    Sym = mirror_operator(y, 40.0)
    np.testing.assert_allclose(Sym @ y, np.full(y.size, 20.0), atol=1e-12)
    assert mirror_operator(np.linspace(5, 30, 26), 40.0) is None


def test_full_gap_analytic_flux_from_both_walls():
    """j = A sin(2 pi y/H) e^(-gamma/50) and the phi conservation implies; exact data, both walls as anchors."""
    H, h, U, A = 40.0, 20.0, 1.3, 1e-3
    y = np.linspace(0, H, 201)
    errs = []
    for n in (26, 51, 101):
        g = np.linspace(0, 100, n)
        Y, G = np.meshgrid(y, g, indexing="ij")
        phi = 0.4 + (h / U) * A * 2 * np.pi / H * np.cos(2 * np.pi * Y / H) * 50 * (np.exp(-G / 50) - 1)
        exact = A * np.sin(2 * np.pi * Y / H) * np.exp(-G / 50)
        r = flux_from_phi(y, g, phi, H_y=H, bulk_velocity=U, smoother="none")
        assert r.info["anchor"] == "walls"
        errs.append(np.abs(r.flux - exact).max() / np.abs(exact).max())
    assert errs[-1] < 1e-4
    rate = -np.polyfit(np.log([26, 51, 101]), np.log(errs), 1)[0]
    assert rate > 3.0  # cubic-spline derivative in gamma


def test_windowed_gauss_legendre_sbm_phi_gives_the_models_flux_and_stress(sbm_truth):
    """Item 1: noise-free phi of the paper's channel on the paper's window and grid.

    The centreplane anchors Eq. 22 (never y = 5a, where the flux is near its peak). On the
    recovery window gamma in [20, 200] flux and recovered sigma22 agree with the model to 1e-3;
    over the whole (1, 200) the first strains are limited by the data: at gamma ~ 1 the model's
    centreline layer is ~0.15a wide against a 0.18a Gauss-Legendre spacing (0.6% there).
    """
    t = sbm_truth
    m = recovery_mask(t)
    U = np.asarray(t.attrs["bulk_velocity"])
    for smoother in ("none", "fe"):
        r = flux_from_phi(t.y, t.gamma, t.field("phi"), H_y=40.0, bulk_velocity=U, smoother=smoother)
        assert r.info["anchor"] == "symmetry" and r.info["symmetrized"]
        e_flux = rel_l2(r.flux[:, m], t.field("flux")[:, m])
        assert e_flux < 1e-3, (smoother, e_flux)
        S, truth = recover(t, r.phi, r.flux)
        assert rel_l2(S, truth) < 1e-3, smoother
    whole = rel_l2(flux_from_phi(t.y, t.gamma, t.field("phi"), H_y=40.0, bulk_velocity=U, smoother="none").flux,
                   t.field("flux"))
    assert whole < 3e-3


def test_closure_bulk_velocity_and_boundary_stress_from_windowed_phi(sbm_truth):
    """The closure's U_z (strips filled conserving phi_B) and Sigma_22 at y0 against the model's own."""
    t = sbm_truth
    p = SBMParams()
    flow = closure_flow(p, t.y, t.field("phi")[None])
    assert np.abs(flow["U_z"] / np.asarray(t.attrs["bulk_velocity"]) - 1).max() < 6e-3
    g = closure_stress(p, t.y[:1], t.field("phi")[None, :1], flow["gdot_nl"])[0, 0]
    assert np.abs(g / t.field("sigma22")[0] - 1).max() < 2e-4
    edge = closure_flow(p, t.y, t.field("phi")[None], fill="edge")
    assert np.abs(edge["U_z"] / np.asarray(t.attrs["bulk_velocity"]) - 1).max() > 0.02  # the cruder fill


def test_noise_model_is_estimated_from_the_roughness_in_y(sbm_truth):
    t = sbm_truth
    for ell, seed in ((0.0, 3), (5.0, 4)):
        noisy = t.field("phi") + sampling_noise(t.shape, t.gamma, 0.009, ell, seed)
        nm = estimate_noise(t.y, t.gamma, noisy)
        assert abs(nm.rms / 0.009 - 1) < 0.05
        if ell:
            assert abs(nm.correlation_length / ell - 1) < 0.25
        else:
            assert nm.correlation_length == 0.0


def test_penalized_spline_is_near_the_oracle_on_gauss_legendre_points():
    """REML and GCV with a knot at every second point: derivative close to the best lam's; exact for cubics."""
    x, _ = np.polynomial.legendre.leggauss(128)
    x = 100.5 + 99.5 * x
    s = np.log1p(x)
    f = np.exp(-x / 60.0)
    df = -np.exp(-x / 60.0) / 60.0
    rng = np.random.default_rng(0)
    D = f[:, None] + 0.01 * rng.standard_normal((x.size, 40))
    sm = PenalizedSpline(s)
    best = min(np.sqrt(np.mean((sm.fit(D, lam=lam)(s, 1) / (1 + x)[:, None] - df[:, None]) ** 2))
               for lam in np.logspace(-2, 12, 29))
    for criterion, factor in (("gcv", 1.25), ("reml", 2.0)):  # REML takes a smaller lam here (1.3e3 vs 4e3)
        fit = sm.fit(D, criterion=criterion)
        d = fit(s, 1) / (1 + x)[:, None]
        err = np.sqrt(np.mean((d - df[:, None]) ** 2))
        assert err < factor * best, criterion
        assert abs(fit.noise.mean() / 0.01 - 1) < 0.1
    # the penalty's null space (linear functions) is never shrunk; cubics lie in the spline space
    line = (2.0 - 0.5 * s)[:, None]
    np.testing.assert_allclose(sm.fit(line, lam=1e8)(s, 1), -0.5, rtol=1e-7)
    cubic = (s**3)[:, None]
    np.testing.assert_allclose(sm.fit(cubic, lam=1e-12)(s, 1), 3 * s[:, None] ** 2, rtol=1e-6, atol=1e-6)


NOISE_SEEDS = (11, 12, 13, 14, 15)


@pytest.mark.parametrize("seed", NOISE_SEEDS)
def test_data_driven_route_with_white_noise(sbm_truth, seed):
    """Item 2: white noise rms 0.009 on phi only; sigma22 within 15% and negative where the truth is < -0.05 sigma_w.

    Boundary stress from the (uncalibrated) closure on the smoothed phi: no fitted model in the route.
    """
    t = sbm_truth
    sw = t.attrs["sigma_w"]
    noisy = t.field("phi") + sampling_noise(t.shape, t.gamma, 0.009, 0.0, seed)
    U = np.asarray(t.attrs["bulk_velocity"])
    r = flux_from_phi(t.y, t.gamma, noisy, H_y=40.0, bulk_velocity=U)
    flow = closure_flow(SBMParams(), t.y, r.phi[None])
    g0 = closure_stress(SBMParams(), t.y[:1], r.phi[None, :1], flow["gdot_nl"])[0, 0]
    S, truth = recover(t, r.phi, r.flux, g0=g0)
    e = rel_l2(S, truth)
    assert e < 0.15, e
    assert not np.any((S >= 0) & (truth < -0.05 * sw))


@pytest.mark.parametrize("seed", NOISE_SEEDS[:2])
def test_correlated_noise_does_not_fool_the_parameter_choice(sbm_truth, seed):
    """Noise correlated along gamma over 5 strain units: plain (white) GCV takes it for signal."""
    t = sbm_truth
    noisy = t.field("phi") + sampling_noise(t.shape, t.gamma, 0.009, 5.0, seed)
    U = np.asarray(t.attrs["bulk_velocity"])
    aware = flux_from_phi(t.y, t.gamma, noisy, H_y=40.0, bulk_velocity=U)
    assert abs(aware.info["noise_correlation_length"] / 5.0 - 1) < 0.25
    fooled = flux_from_phi(t.y, t.gamma, noisy, H_y=40.0, bulk_velocity=U, noise=NoiseModel(0.009, 0.0))
    e_aware = rel_l2(recover(t, aware.phi, aware.flux)[0], recover(t, aware.phi, aware.flux)[1])
    S_f, truth = recover(t, fooled.phi, fooled.flux)
    e_fooled = rel_l2(S_f, truth)
    assert e_aware < 0.15 and e_fooled > 3 * e_aware, (e_aware, e_fooled)
    assert aware.info["lam"] > 100 * fooled.info["lam"]


def test_bad_windows_and_inputs_are_one_line_errors(sbm_truth):
    t = sbm_truth
    U = np.asarray(t.attrs["bulk_velocity"])
    half = t.y < 15
    with pytest.raises(FluxError, match="contain neither") as exc:
        flux_from_phi(t.y[half], t.gamma, t.field("phi")[half], H_y=40.0, bulk_velocity=U)
    assert "\n" not in str(exc.value)
    with pytest.raises(FluxError, match="declared asymmetric"):
        flux_from_phi(t.y, t.gamma, t.field("phi"), H_y=40.0, bulk_velocity=U, symmetric=False)
    asym = t.y < 30
    with pytest.raises(FluxError, match="mirror image"):
        flux_from_phi(t.y[asym], t.gamma, t.field("phi")[asym], H_y=40.0, bulk_velocity=U, symmetrize=True)
    with pytest.raises(FluxError, match="positive and finite"):
        flux_from_phi(t.y, t.gamma, t.field("phi"), H_y=40.0, bulk_velocity=-U)
    with pytest.raises(FluxError, match="smoother"):
        flux_from_phi(t.y, t.gamma, t.field("phi"), H_y=40.0, bulk_velocity=U, smoother="magic")
