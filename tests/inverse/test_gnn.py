"""Galerkin neural network stress recovery on the manufactured problems (reduced budgets).

The default suite uses 3 bases (widths 20, 40, 80) on a 64 x 32 training rule with 300
epochs per basis; the paper's settings (7 bases, 256 x 128) are in test_gnn_paper.py (slow).
"""

import math

import numpy as np
import pytest
import torch

from continuum.manufactured import manufactured_problem, manufactured_profiles
from continuum.recovery import RecoveryProblem, recover_fe
from inverse.forms import RecoveryForms, Trace
from inverse.gnn import BasisNetwork, GNNResult, recover_gnn, train_basis
from inverse.quadrature import tensor_gauss_legendre

torch.set_num_threads(1)
FAST = dict(tol=0.0, n_bases=3, quadrature=(64, 32), epochs=200, validation=(96, 48))
ROUND_OFF = 1e-10


@pytest.fixture(scope="module")
def runs():
    return {kind: recover_gnn(manufactured_problem(kind), **FAST) for kind in ("mono", "coupled")}


def energy_difference(problem, f, h, shape=(96, 48)):
    """||f - h||_a on a Gauss rule, f, h given as (value fn, dy fn)."""
    q = tensor_gauss_legendre(problem.window, shape)
    forms = RecoveryForms(problem, q)
    yb = np.full_like(q.gamma_b, q.y0)
    d = Trace(torch.as_tensor(f[1](q.y, q.gamma) - h[1](q.y, q.gamma)),
              torch.as_tensor(f[0](yb, q.gamma_b) - h[0](yb, q.gamma_b)))
    return math.sqrt(float(forms.bilinear(d, d)))


@pytest.mark.parametrize("kind,target", [("mono", 1e-3), ("coupled", 3e-3)])
def test_error_falls_with_every_basis_and_meets_target(runs, kind, target):
    res = runs[kind]
    errs = res.errors
    assert all(b < a for a, b in zip(errs[:-1], errs[1:])), errs
    rel = [r["rel_l2"] for r in res.report["bases"]]
    assert rel[-1] <= target, rel
    assert all(np.isfinite(res.report["errors_validation"]))


@pytest.mark.parametrize("kind", ["mono", "coupled"])
def test_estimate_is_a_lower_bound_within_factor_two(runs, kind):
    for r in runs[kind].report["bases"]:
        # training-quadrature energy error: Cauchy-Schwarz bound, up to round-off
        assert r["estimate"] <= r["error_before"] * (1 + ROUND_OFF), r
        assert r["ratio"] >= 0.5, r
        # the finer validation rule measures the same error
        assert r["estimate"] <= r["error_before_validation"] * (1 + 1e-3), r


@pytest.mark.parametrize("kind", ["mono", "bi"])
def test_gnn_and_converged_fe_differ_by_less_than_the_estimate(kind):
    problem = manufactured_problem(kind)
    res = recover_gnn(problem, tol=0.0, n_bases=2, quadrature=(48, 24), epochs=150, validation=None)
    fe = recover_fe(problem, shape=(48, 24), order=2)
    gnn_fns = (res.evaluate, lambda y, g: res.evaluate(y, g, dy=True)[1])
    fe_fns = (fe.evaluate, fe.derivative)
    diff = energy_difference(problem, gnn_fns, fe_fns)
    fe_err = energy_difference(problem, fe_fns, (problem.exact, problem.sigma_derivative))
    assert fe_err < 0.1 * res.estimates[-1]
    assert diff <= res.estimates[-1], (diff, res.estimates)


def test_same_seed_same_result():
    problem = manufactured_problem("mono")
    kw = dict(n_bases=2, quadrature=(32, 16), epochs=60, validation=None, seed=3)
    a, b = recover_gnn(problem, **kw), recover_gnn(problem, **kw)
    y = np.linspace(5, 35, 7)
    g = np.full_like(y, 100.0)
    assert np.array_equal(a.evaluate(y, g), b.evaluate(y, g))
    assert a.estimates == b.estimates
    c = recover_gnn(problem, **dict(kw, seed=4))
    assert not np.array_equal(a.evaluate(y, g), c.evaluate(y, g))


def test_save_load_evaluates_without_retraining(tmp_path, runs):
    res = runs["coupled"]
    path = tmp_path / "gnn.pt"
    res.save(path)
    back = GNNResult.load(path)
    Y, G = np.meshgrid(np.linspace(5, 35, 9), np.linspace(20, 200, 5), indexing="ij")
    assert np.array_equal(res.evaluate(Y, G), back.evaluate(Y, G))
    assert back.estimates == res.estimates and back.species == ("large", "small")
    assert back.report["settings"]["widths"] == [20, 40, 80]
    problem = manufactured_problem("coupled")
    j = back.flux(problem, Y, G)
    assert np.max(np.abs(j - problem.j(Y, G))) < 1e-2 * np.max(np.abs(problem.j(Y, G)))


def test_fe_initial_approximation_is_improved():
    problem = manufactured_problem("mono")
    coarse = recover_fe(problem, shape=(4, 4), order=1)
    res = recover_gnn(problem, tol=0.0, n_bases=2, quadrature=(64, 32), epochs=150, validation=None,
                      init=coarse)
    zero_error = float(RecoveryForms(problem, tensor_gauss_legendre(problem.window, (64, 32)))
                       .energy_error(None))
    assert res.errors[0] < 0.1 * zero_error  # sigma_0 = coarse FE, far better than zero
    assert res.errors[2] < res.errors[1] < res.errors[0]
    assert res.estimates[0] <= res.errors[0] * (1 + ROUND_OFF)


def test_without_least_squares_output_layer_it_still_converges():
    problem = manufactured_problem("mono")
    res = recover_gnn(problem, tol=0.0, n_bases=2, quadrature=(32, 16), epochs=200, validation=None,
                      lsq_output=False)
    assert res.errors[2] < res.errors[1] < res.errors[0]
    assert all(r["estimate"] <= r["error_before"] * (1 + ROUND_OFF) for r in res.report["bases"])


def test_first_layer_scale_does_not_shrink_with_width():
    """The first layer sets the features' frequencies; Glorot's sqrt(2 / (2 + width)) would make a
    width-1280 basis nearly linear in (y, gamma) (the cause of the old 4e-7 error floor)."""
    for width in (20, 1280):
        net = BasisNetwork(width, 1, (5.0, 35.0, 20.0, 200.0)).initialise(torch.Generator().manual_seed(3))
        w0 = net.hidden[0].weight.detach()
        assert abs(float(w0.std()) - 1.0) < (0.25 if width == 20 else 0.05), (width, float(w0.std()))
        w1 = net.hidden[1].weight.detach()
        assert abs(float(w1.std()) * math.sqrt(width) - 1.0) < 0.1  # Glorot: sqrt(2 / (2 width))
        assert float(net.out.weight.detach().abs().max()) == 0.0


def test_qr_and_cholesky_output_layers_agree_when_well_conditioned():
    problem = manufactured_problem("coupled")
    forms = RecoveryForms(problem, tensor_gauss_legendre(problem.window, (32, 16)))
    q = {}
    for solver in ("qr", "cholesky"):
        _, q[solver], _ = train_basis(forms, None, 8, 2, problem.window, epochs=3, seed=5,
                                      output_solver=solver)
    assert q["qr"] == pytest.approx(q["cholesky"], rel=1e-9)
    with pytest.raises(ValueError, match="output_solver"):
        recover_gnn(problem, n_bases=1, epochs=1, output_solver="svd")


@pytest.mark.slow
def test_wide_bases_stay_sharp_below_the_normal_equations_floor():
    """Six bases (widths up to 640): the estimate stays within a factor 2 of the energy error on
    every basis and the error goes below 1.5e-8 of the initial one. With the Glorot first layer
    the error stalled at 4e-7 and the wide bases' ratios fell to 0.15; with the Cholesky output
    layer (normal equations, error resolved only to about sqrt(machine eps)) at 4e-8 with ratios
    0.5-0.7 (docs/gnn.md). Slow (about a CPU-minute): the default suite checks the factor-2 bound
    on three bases (test_estimate_is_a_lower_bound_within_factor_two), the fall of the error on
    every basis (test_error_falls_with_every_basis_and_meets_target) and the output layers
    (test_qr_and_cholesky_output_layers_agree_when_well_conditioned)."""
    res = recover_gnn(manufactured_problem("mono"), tol=0.0, n_bases=6, quadrature=(64, 32),
                      epochs=[200, 200, 200, 150, 100, 60], validation=None)
    ratios = [r["ratio"] for r in res.report["bases"]]
    assert min(ratios) >= 0.5, ratios
    assert all(r["estimate"] <= r["error_before"] * (1 + ROUND_OFF) for r in res.report["bases"])
    assert res.errors[-1] <= 1.5e-8 * res.errors[0], np.asarray(res.errors) / res.errors[0]


def test_cuda_asked_without_cuda_is_an_error():
    if torch.cuda.is_available():
        pytest.skip("CUDA present")
    with pytest.raises(ValueError, match="CUDA"):
        recover_gnn(manufactured_problem("mono"), n_bases=1, epochs=1, device="cuda")


# ------------------------------------------------------------------------ hard cases
HARD = dict(tol=0.0, n_bases=2, quadrature=(32, 16), epochs=100, validation=None)


def check_finite_and_bounded(res):
    for r in res.report["bases"]:
        assert np.isfinite(r["estimate"]) and np.isfinite(r["error_after"])
        assert r["estimate"] <= r["error_before"] * (1 + ROUND_OFF)
    assert res.errors[-1] < res.errors[0]


@pytest.mark.parametrize("noise", [0.1, 0.5])
def test_noisy_flux_does_not_diverge(noise):
    prof = manufactured_profiles("mono", ny=81, ng=37, noise=noise, seed=1)
    problem = RecoveryProblem.from_profiles(prof)
    res = recover_gnn(problem, **HARD)
    check_finite_and_bounded(res)


def test_phi_near_packing_does_not_diverge():
    problem = manufactured_problem("mono", phi_centre=0.15)  # centreline phi 0.67, phi_m = 0.68
    res = recover_gnn(problem, **HARD)
    check_finite_and_bounded(res)


def test_tiny_C_does_not_diverge():
    res = recover_gnn(manufactured_problem("coupled", C=1e-8), **HARD)
    check_finite_and_bounded(res)


def test_tol_stops_adding_bases_at_the_relative_energy_error():
    """The GNN stops once its own relative energy error (computable for least squares) meets tol,
    and that error is the true one: ||sigma - sigma_i||_a / ||sigma||_a against the exact solution."""
    problem = manufactured_problem("mono")
    res = recover_gnn(problem, tol=1e-5, n_bases=4, quadrature=(48, 24), epochs=150, validation=None)
    st = res.report["stopped"]
    assert st["early"] and st["bases"] == 2 < st["of"] == 4, st
    assert st["rel_energy_error"] <= 1e-5 < res.report["bases"][0]["rel_energy_error"]
    ex = (problem.exact, problem.sigma_derivative)
    zero = (lambda y, g: 0 * problem.exact(y, g), lambda y, g: 0 * problem.sigma_derivative(y, g))
    fns = (res.evaluate, lambda y, g: res.evaluate(y, g, dy=True)[1])
    true = energy_difference(problem, fns, ex) / energy_difference(problem, ex, zero)
    assert abs(true / st["rel_energy_error"] - 1) < 0.05, (true, st)
