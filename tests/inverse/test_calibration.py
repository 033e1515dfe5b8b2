"""Calibration of the balance model from phi, and the model-regularised route built on it."""

import numpy as np
import pytest

from continuum.conservation import flux_from_phi
from continuum.momentum import closure_flow, closure_stress
from continuum.profiles import Profiles
from continuum.recovery import RecoveryProblem, recover_fe
from continuum.sbm import ChannelSBM, SBMNumerics, SBMParams, to_profiles
from continuum.smoothing import NoiseModel
from continuum.synthetic import sampling_noise
from inverse.calibration import CalibrationError, calibrate

TRUE = dict(alpha=4.5, K_n=0.9, xi=0.6, phi_m=0.66)
WINDOW = (5.0, 35.0, 20.0, 200.0)


def noisy(prof, rms, seed, ell=0.0):
    out = Profiles(prof.y, prof.gamma, {"all": {"phi": prof.field("phi") + sampling_noise(
        prof.shape, prof.gamma, rms, ell, seed)}}, dict(prof.attrs))
    return out


def test_noise_free_data_give_back_four_parameters(sbm_truth_off):
    """Item 3: alpha, K_n, xi, phi_m from the defaults (5, 0.75, 1, 0.68) back to within 2%."""
    res = calibrate(sbm_truth_off, list(TRUE), SBMParams(), noise=NoiseModel(0.009))
    for name, value in zip(res.names, res.values):
        assert abs(value / TRUE[name] - 1) < 0.02, (name, value)
    assert res.rmse["all/phi"] < 1e-4
    assert not any("not told apart" in w for w in res.warnings)


def test_exactly_degenerate_pair_is_flagged(sbm_truth):
    """Sigma_22 = -lambda_2 K_n ...: only the product is determined, and the report says so in one line."""
    res = calibrate(sbm_truth, ["K_n", "lambda_2"], SBMParams(), window=(5, 35, 20, 200), max_nfev=8,
                    noise=NoiseModel(0.009))
    flagged = [w for w in res.warnings if "K_n and lambda_2 are not told apart" in w]
    assert len(flagged) == 1 and "\n" not in flagged[0]
    assert abs(res.correlation[0, 1]) > 0.999
    assert abs(res.values[0] * res.values[1] / (0.75 * 0.8) - 1) < 1e-3  # the product is determined


@pytest.mark.parametrize("seed", [21, 22])
def test_noisy_fit_within_two_standard_errors(sbm_truth, seed):
    """White noise rms 0.009: each fitted value within its reported 2 sigma (ten seeds: slow test)."""
    res = calibrate(noisy(sbm_truth, 0.009, seed), ["K_n", "xi", "phi_m"], SBMParams(K_n=0.6, xi=1.4, phi_m=0.7))
    truth = dict(K_n=0.75, xi=1.0, phi_m=0.68)
    for name, value, err in zip(res.names, res.values, res.std_errors):
        assert abs(value - truth[name]) < 2 * err, (name, value, err)
    assert abs(res.chi2_reduced - 1) < 0.05
    assert any("K_n and phi_m are not told apart" in w for w in res.warnings)  # correlation ~0.998


def test_fit_of_a_parameter_the_model_lacks_is_a_one_line_error(sbm_truth):
    for fit, needle in ((["eps_ab"], "no parameter 'eps_ab'"), (["mu_1"], "no parameter 'mu_1'"),
                        (["phi_mono_c"], "no parameter 'phi_mono_c'"), ([], "nothing to fit")):
        with pytest.raises(CalibrationError, match=needle) as exc:
            calibrate(sbm_truth, fit, SBMParams())
        assert "\n" not in str(exc.value)
    with pytest.raises(CalibrationError, match="no all/flux"):
        calibrate(noisy(sbm_truth, 0.009, 1), ["K_n"], SBMParams(), fields=("flux",))


def model_on_grid(params, prof):
    solver = ChannelSBM(params, SBMNumerics())
    states, times, _ = solver.integrate(prof.gamma)
    return to_profiles(solver, states, times, prof.y, prof.gamma)


def recovered_error(truth, phi_s, flux, method="fe"):
    """Relative L2 error of the recovery (truth's hindrance; g from the default closure on phi_s):
    FE (Q2, 64 x 32) or GNN (3 bases, 64 x 32 points, 200 epochs per basis: the benchmark's budget)."""
    p = SBMParams()
    flow = closure_flow(p, truth.y, phi_s[None])
    g0 = closure_stress(p, truth.y[:1], phi_s[None, :1], flow["gdot_nl"])[0, 0]
    prof = Profiles(truth.y, truth.gamma, {"all": {"phi": phi_s, "flux": flux}}, dict(truth.attrs))
    prob = RecoveryProblem.from_profiles(prof, window=WINDOW, hindrance="richardson-zaki", boundary_stress=g0)
    if method == "fe":
        sol = recover_fe(prob, (64, 32), 2)
    else:
        import torch

        from inverse.gnn import recover_gnn

        torch.set_num_threads(1)
        torch.manual_seed(0)
        sol = recover_gnn(prob, tol=0.0, n_bases=3, quadrature=(64, 32), epochs=200, validation=None)
    m = (truth.gamma >= WINDOW[2]) & (truth.gamma <= WINDOW[3])
    Y, G = np.meshgrid(truth.y, truth.gamma[m], indexing="ij")
    S, T = sol.evaluate(Y, G)[0], truth.field("sigma22")[:, m]
    return float(np.linalg.norm(S - T) / np.linalg.norm(T)), S, T


@pytest.mark.parametrize("seed", [31, 32, 33, 34, 35])
def test_model_regularised_route_within_five_percent(sbm_truth, seed):
    """Item 2: the calibrated model as prior for phi and its strain derivative; only the residual is smoothed."""
    data = noisy(sbm_truth, 0.009, seed)
    fit = calibrate(data, ["K_n", "xi", "phi_m"], SBMParams())
    model = model_on_grid(fit.params, sbm_truth)
    U = np.asarray(sbm_truth.attrs["bulk_velocity"])
    r = flux_from_phi(data.y, data.gamma, data.field("phi"), H_y=40.0, bulk_velocity=U,
                      prior=(model.field("phi"), model.field("flux")))
    assert r.info["route"].startswith("model-regularised")
    e, S, T = recovered_error(sbm_truth, r.phi, r.flux)
    assert e < 0.05, e
    sw = sbm_truth.attrs["sigma_w"]
    assert not np.any((S >= 0) & (T < -0.05 * sw))


def test_gnn_recovery_of_noisy_phi_agrees_with_fe(sbm_truth):
    """Item 2 for the GNN: the data-driven route (white noise rms 0.009, no fitted model) and the
    model-regularised route recovered by the Galerkin network: within 15% and 5% of the truth,
    negative where the truth is below -0.05 sigma_w, and within 1% of the FE recovery."""
    sw = sbm_truth.attrs["sigma_w"]
    U = np.asarray(sbm_truth.attrs["bulk_velocity"])
    data = noisy(sbm_truth, 0.009, 13)  # the white-noise seed with the largest FE error of the benchmark but one
    free = flux_from_phi(data.y, data.gamma, data.field("phi"), H_y=40.0, bulk_velocity=U)
    fit = calibrate(data, ["K_n", "xi", "phi_m"], SBMParams())
    model = model_on_grid(fit.params, sbm_truth)
    prior = flux_from_phi(data.y, data.gamma, data.field("phi"), H_y=40.0, bulk_velocity=U,
                          prior=(model.field("phi"), model.field("flux")))
    for r, bound in ((free, 0.15), (prior, 0.05)):
        e_fe, S_fe, _ = recovered_error(sbm_truth, r.phi, r.flux)
        e_gnn, S_gnn, T = recovered_error(sbm_truth, r.phi, r.flux, method="gnn")
        assert e_gnn < bound, (r.info["route"], e_gnn)
        assert not np.any((S_gnn >= 0) & (T < -0.05 * sw))
        assert np.linalg.norm(S_gnn - S_fe) < 0.01 * np.linalg.norm(S_fe), (e_fe, e_gnn)


@pytest.mark.slow
def test_noisy_fit_coverage_over_ten_seeds(sbm_truth):
    """Item 3 with noise: 3 parameters x 10 seeds; each fitted value within its reported 2 sigma."""
    truth = dict(K_n=0.75, xi=1.0, phi_m=0.68)
    misses, z = [], []
    for seed in range(100, 110):
        res = calibrate(noisy(sbm_truth, 0.009, seed), list(truth), SBMParams(K_n=0.6, xi=1.4, phi_m=0.7))
        for name, value, err in zip(res.names, res.values, res.std_errors):
            z.append((value - truth[name]) / err)
            if abs(z[-1]) >= 2:
                misses.append((seed, name, value, err))
    assert not misses, misses
    assert 0.5 < np.std(z) < 1.5


def small_truth(params):
    from continuum.synthetic import sbm_measurement

    return sbm_measurement(params, shape=(64, 48))


def test_boyer_and_coupled_howard_models_calibrate():
    """Boyer (K_n, phi_m) and Howard bidisperse with the Eq. 21 coupling (eps_ab) back from noise-free phi;
    Boyer's mu_1 barely moves phi (0.28 -> 0.25: 2e-5 rms) and is reported as not determined."""
    from inverse.calibration import model_of

    truth = small_truth(SBMParams(closure="boyer", K_n=0.8, phi_m=0.6))
    start = model_of("boyer", SBMParams())
    res = calibrate(truth, ["K_n", "phi_m"], start, noise=NoiseModel(0.009))
    assert abs(res.values[0] / 0.8 - 1) < 0.02 and abs(res.values[1] / 0.6 - 1) < 0.02, res.values
    res = calibrate(small_truth(SBMParams(closure="boyer", phi_m=0.6)), ["mu_1", "phi_m"],
                    model_of("boyer", SBMParams(mu_1=0.25)), noise=NoiseModel(0.009))
    assert any("mu_1 is not determined" in w for w in res.warnings), res.warnings
    assert abs(res.values[1] / 0.6 - 1) < 0.02
    bi = SBMParams(kind="bidisperse", lam=0.6, beta=0.5)
    truth = small_truth(SBMParams(kind="bidisperse", lam=0.6, beta=0.5, eps_ab=0.3))
    res = calibrate(truth, ["eps_ab"], bi, noise=NoiseModel(0.009))
    assert abs(res.values[0] / 0.3 - 1) < 0.02, res.values


def test_stress_data_enter_the_fit_where_present(sbm_truth):
    """With sigma22 in the data K_n and lambda_2 stay a product, but the stress pins K_n once lambda_2 is fixed."""
    data = Profiles(sbm_truth.y, sbm_truth.gamma, {"all": {"phi": sbm_truth.field("phi"),
                                                           "sigma22": sbm_truth.field("sigma22")}},
                    dict(sbm_truth.attrs))
    noise = {("phi", "all"): NoiseModel(0.009), ("sigma22", "all"): NoiseModel(0.002)}
    res = calibrate(data, ["K_n"], SBMParams(K_n=0.6), fields=("phi", "sigma22"), noise=noise, window=WINDOW)
    assert abs(res.values[0] / 0.75 - 1) < 0.01
    assert set(res.rmse) == {"all/phi", "all/sigma22"}


SYSTEM = dict(H_y=40.0, f_D=0.0288, phi_B=0.4)


def _measured(params, rms, seed):
    from continuum.synthetic import noisy_measurement, sbm_measurement

    truth = sbm_measurement(params, shape=(40, 24), window=(5.0, 35.0, 1.0, 200.0), tol=1e-6, n_y=64)
    return noisy_measurement(truth, ("phi",), rms, 0.0, seed=seed)


def test_misfit_is_reported_and_the_error_bars_include_it():
    """Boyer data fitted with the Morris-Boulay closure: reduced chi^2 well above 2 is called a misfit,
    and the standard errors are the noise-only ones scaled by sqrt(chi^2_red), said so."""
    data = _measured(SBMParams(closure="boyer", **SYSTEM), 0.003, 3)
    res = calibrate(data, ["K_n", "xi"], SBMParams(**SYSTEM), SBMNumerics(n_y=64), noise=NoiseModel(0.003, 0.0))
    assert res.chi2_reduced > 2.5 and res.misfit
    np.testing.assert_allclose(res.std_errors, np.sqrt(res.chi2_reduced) * res.std_errors_noise, rtol=1e-12)
    text = "\n".join(res.lines())
    assert "above 2: the model misfits" in text and "warning: the model misfits these data: reduced chi^2" in text
    assert "> 2 (threshold)" in text and "rms residual" in text
    assert f"standard errors scaled by sqrt(reduced chi^2) = {np.sqrt(res.chi2_reduced):.3g}" in text


def test_fitted_closure_with_known_noise_fits_and_its_error_bars_cover_the_truth():
    true = dict(K_n=1.2, xi=0.5)
    data = _measured(SBMParams(**SYSTEM, **true), 0.003, 1)
    res = calibrate(data, list(true), SBMParams(**SYSTEM), SBMNumerics(n_y=64), noise=NoiseModel(0.003, 0.0))
    assert 0.8 < res.chi2_reduced < 1.25 and not res.misfit
    assert not any("misfit" in ln for ln in res.lines())
    for name, value, err in zip(res.names, res.values, res.std_errors):
        assert abs(value - true[name]) < 3 * err, (name, value, err)
        assert err < 0.2 * true[name]


def test_a_parameter_the_model_does_not_respond_to_is_undetermined_not_exact():
    """A zero Jacobian column (the model's response to xi vanishes, e.g. at a jammed state) gave a standard
    error of 0 and a correlation of 0: the parameter looked known exactly. It is undetermined: inf and a warning;
    the parameters the data do see keep their Gauss-Newton errors."""
    from inverse.calibration import _statistics

    rng = np.random.default_rng(0)
    J = np.column_stack([rng.standard_normal(50), np.zeros(50), rng.standard_normal(50)])
    r = rng.standard_normal(50)
    theta = np.array([1.0, 0.5, 2.0])
    st = _statistics(r, J, ["K_n", "xi", "phi_m"], theta, [("log", None), ("log", None), ("linear", (0.05, 0.95))], 0.99)
    assert np.isinf(st["std"][1]) and np.isinf(st["std_noise"][1])
    assert np.all(np.isfinite(st["std"][[0, 2]])) and np.all(st["std"][[0, 2]] > 0)
    assert any(w.startswith("xi is not determined") for w in st["warnings"])
    zero = _statistics(r, np.zeros((50, 2)), ["K_n", "xi"], theta[:2], [("log", None)] * 2, 0.99)
    assert np.all(np.isinf(zero["std"]))
