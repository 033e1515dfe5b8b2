"""Finite-element least-squares stress recovery: manufactured solutions and hard cases."""

import warnings

import numpy as np
import pytest

from continuum import closures
from continuum.manufactured import dsigma_dy, manufactured_problem, manufactured_profiles, phi_exact
from continuum.recovery import (ConditioningWarning, RecoveryError, RecoveryProblem, coupling_matrix,
                                l2_error, recover_fe)


def fitted_rate(problem, order, ns=(4, 8, 16, 32)):
    errs = [l2_error(problem, recover_fe(problem, shape=(n, n // 2 or 1), order=order).evaluate)[0] for n in ns]
    return -np.polyfit(np.log(ns), np.log(errs), 1)[0], errs


@pytest.mark.parametrize("kind", ["mono", "bi", "coupled"])
@pytest.mark.parametrize("order,expected", [(1, 2.0), (2, 3.0)])
def test_manufactured_convergence_rate(kind, order, expected):
    rate, errs = fitted_rate(manufactured_problem(kind), order)
    assert abs(rate - expected) <= 0.25, (rate, errs)
    assert errs[-1] < (3e-4 if order == 1 else 1e-5)


def test_exact_minimiser_matches_closed_form():
    """The mesh-free reference sigma = g + int E^-1 j/k equals the closed form (coupled)."""
    p = manufactured_problem("coupled")
    y = np.linspace(5, 35, 13)
    g = np.linspace(20, 200, 7)
    Y, G = np.meshgrid(y, g, indexing="ij")
    np.testing.assert_allclose(p.exact_minimiser(Y, G), p.exact(Y, G), rtol=1e-10, atol=1e-13)


def test_coupling_is_used():
    """Solving coupled data as if uncoupled is visibly wrong; with the coupling it is right."""
    p = manufactured_problem("coupled")
    good = l2_error(p, recover_fe(p, shape=(16, 8)).evaluate)[0]
    wrong = RecoveryProblem(p.species, p.window, p.k, p.j, p.g, np.eye(2), p.C, p.exact)
    bad = l2_error(p, recover_fe(wrong, shape=(16, 8)).evaluate)[0]
    assert good < 1e-4 and bad > 100 * good


def test_implied_flux_matches_data():
    p = manufactured_problem("bi")
    sol = recover_fe(p, shape=(32, 16))
    Y, G = np.meshgrid(np.linspace(6, 34, 15), np.linspace(25, 195, 9), indexing="ij")
    J = p.j(Y, G)
    np.testing.assert_allclose(sol.implied_flux(Y, G), J, atol=2e-3 * np.abs(J).max())


# ---------------------------------------------------------------------- hard cases
def test_phi_close_to_maximum_packing():
    """phi up to phi_m - 1e-3 with the Miller-Morris hindrance (k -> 0 at phi_m)."""
    s_max = 1 - np.exp(-200 / 120)
    shift = closures.PHI_M - 1e-3 - (0.40 + 0.12 * s_max)
    p = manufactured_problem("mono", phi_centre=shift, hindrance="miller-morris")
    Y, G = np.meshgrid(np.linspace(5, 35, 301), np.linspace(20, 200, 91), indexing="ij")
    assert phi_exact("all", Y, G, shift).max() == pytest.approx(closures.PHI_M - 1e-3, abs=1e-6)
    err = l2_error(p, recover_fe(p, shape=(64, 32)).evaluate)[0]
    assert np.isfinite(err) and err < 1e-4


@pytest.mark.parametrize("C", [1e-6, 1e-3, 1.0, 1e3, 1e6])
def test_boundary_weight_range(C):
    p = manufactured_problem("mono", C=C)
    err = l2_error(p, recover_fe(p, shape=(32, 16)).evaluate)[0]
    assert err < 1e-4


def test_strongly_graded_mesh():
    """Cells clustered toward y0 by t -> t^3 (size ratio ~ 3n): still converges at the Q2 rate."""
    p = manufactured_problem("mono")
    errs = [l2_error(p, recover_fe(p, shape=(n, n // 2), grading=lambda t: t**3).evaluate)[0] for n in (8, 16, 32)]
    rate = -np.polyfit(np.log([8, 16, 32]), np.log(errs), 1)[0]
    assert rate > 2.5 and errs[-1] < 1e-4


@pytest.mark.parametrize("noise,bound", [(0.1, 0.01), (0.5, 0.05)])
def test_noisy_flux_error_bounded(noise, bound):
    """Noise on j, at 10% and 50% of its RMS, averages out in the integral: the error stays bounded."""
    prof = manufactured_profiles("mono", noise=noise, seed=3)
    p = RecoveryProblem.from_profiles(prof)
    err = l2_error(manufactured_problem("mono"), recover_fe(p, shape=(64, 32)).evaluate)[0]
    print(f"relative L2 error with {noise:.0%} flux noise: {err:.3e}")
    assert np.isfinite(err) and err < bound


def test_coupling_near_singular_warns_and_singular_is_an_error():
    with pytest.warns(ConditioningWarning):
        E = coupling_matrix(("large", "small"), 0.999, 1.0)
    assert np.linalg.det(E) > 0
    with pytest.raises(RecoveryError, match="singular"):
        coupling_matrix(("large", "small"), 1.0, 1.0)
    with pytest.raises(RecoveryError, match="singular"):
        coupling_matrix(("large", "small"), 2.0, 0.5)


def test_coupled_product_0999_solves():
    """eps_ab * eps_ba = 0.999: warns about conditioning, still recovers the exact solution."""
    base = manufactured_problem("bi")
    with pytest.warns(ConditioningWarning):
        E = coupling_matrix(base.species, 0.999, 1.0)
    k = base.k

    def j(y, g):
        ds = np.stack([dsigma_dy(s, y, g) for s in base.species])
        return k(y, g) * np.einsum("ab,b...->a...", E, ds)

    p = RecoveryProblem(base.species, base.window, k, j, base.g, E, base.C, base.exact)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConditioningWarning)
        err = l2_error(p, recover_fe(p, shape=(32, 16)).evaluate)[0]
    assert err < 1e-3


def test_empty_window_is_an_error():
    prof = manufactured_profiles("mono", ny=41, ng=11)
    with pytest.raises(RecoveryError, match="empty recovery window"):
        RecoveryProblem.from_profiles(prof, window=(20, 20, 20, 200))
    with pytest.raises(RecoveryError, match="leaves the data range"):
        RecoveryProblem.from_profiles(prof, window=(5, 35, 0, 100))


def test_phi_at_packing_is_an_error():
    prof = manufactured_profiles("mono", ny=41, ng=11)
    phi = prof.field("phi").copy()
    phi[20, 5] = 0.7
    bad = prof.with_fields("all", {"phi": phi})
    with pytest.raises(RecoveryError, match="phi_m"):
        RecoveryProblem.from_profiles(bad)


def test_missing_boundary_stress_is_an_error():
    prof = manufactured_profiles("mono", ny=41, ng=11)
    prof.fields["all"].pop("sigma22")
    with pytest.raises(RecoveryError, match="boundary-stress"):
        RecoveryProblem.from_profiles(prof)
    p = RecoveryProblem.from_profiles(prof, boundary_stress=-0.3)
    assert p.g(np.array([30.0]))[0, 0] == -0.3


@pytest.mark.parametrize("kind", ["mono", "coupled"])
def test_pcg_matches_direct_with_mesh_independent_iterations(kind):
    """The gamma-lumped preconditioner: same solution as SuperLU, iterations not growing with the mesh."""
    p = manufactured_problem(kind)
    its = []
    for n in (16, 64):
        d = recover_fe(p, shape=(n, n // 2), solver="direct")
        c = recover_fe(p, shape=(n, n // 2), solver="pcg")
        np.testing.assert_allclose(c.coefficients, d.coefficients, atol=1e-9 * np.abs(d.coefficients).max())
        its.append(c.timings["iterations"])
    assert its[1] <= its[0] + 2 and its[1] < 30, its
