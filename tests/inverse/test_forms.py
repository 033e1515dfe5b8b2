"""The torch least-squares forms against the scikit-fem assembly on the same functions."""

import numpy as np
import pytest
import torch

from continuum.manufactured import manufactured_problem
from continuum.recovery import assemble_fe, make_basis, make_mesh
from inverse.forms import L2Forms, RecoveryForms, Trace
from inverse.quadrature import (Quadrature, composite_gauss_legendre, gauss_legendre, parse_shape,
                                tensor_gauss_legendre, trapezoid_grid)

torch.set_num_threads(1)


def fe_quadrature(problem, basis):
    """The scikit-fem basis' own quadrature (interior and the y = y0 facets) as a Quadrature."""
    from skfem import FacetBasis

    mesh = basis.mesh
    y0 = problem.window[0]
    facets = mesh.facets_satisfying(lambda x: np.isclose(x[0], y0, atol=1e-12 * max(1.0, abs(y0))))
    fb = FacetBasis(mesh, basis.elem, facets=facets, intorder=getattr(basis, "intorder", 6))  # as assemble_fe
    X = np.asarray(basis.global_coordinates())
    Xb = np.asarray(fb.global_coordinates())
    q = Quadrature(X[0].ravel(), X[1].ravel(), basis.dx.ravel(), Xb[1].ravel(), fb.dx.ravel(), y0)
    return q, fb


@pytest.mark.parametrize("kind", ["mono", "bi", "coupled"])
def test_forms_match_scikit_fem_assembly(kind):
    problem = manufactured_problem(kind)
    basis = make_basis(make_mesh(problem.window, (6, 4)), order=2)
    A, b = assemble_fe(problem, basis)
    q, fb = fe_quadrature(problem, basis)
    forms = RecoveryForms(problem, q)
    rng = np.random.default_rng(1)
    ns, N = problem.ns, basis.N
    u, v = rng.standard_normal((2, ns * N))

    def trace(c):
        c = c.reshape(ns, N)
        dy = np.stack([basis.interpolate(ci).grad[0].ravel() for ci in c])
        bnd = np.stack([np.asarray(fb.interpolate(ci)).ravel() for ci in c])
        return Trace(torch.as_tensor(dy), torch.as_tensor(bnd))

    tu, tv = trace(u), trace(v)
    a_fe, a_nn = u @ (A @ v), float(forms.bilinear(tu, tv))
    L_fe, L_nn = b @ v, float(forms.linear(tv))
    assert abs(a_nn - a_fe) <= 1e-12 * (abs(a_fe) + np.abs(u) @ (abs(A) @ np.abs(v)))
    assert abs(L_nn - L_fe) <= 1e-12 * (np.abs(b) @ np.abs(v))


@pytest.mark.parametrize("kind", ["mono", "coupled"])
def test_gram_and_load_are_the_forms_on_each_feature(kind):
    problem = manufactured_problem(kind)
    forms = RecoveryForms(problem, tensor_gauss_legendre(problem.window, (12, 6)))
    ns, m = problem.ns, 3
    gen = torch.Generator().manual_seed(0)
    feats = Trace(torch.randn(forms.w.numel(), m, generator=gen, dtype=torch.float64),
                  torch.randn(forms.wb.numel(), m, generator=gen, dtype=torch.float64))
    current = forms.combine(torch.randn(ns, m, generator=gen, dtype=torch.float64), feats)
    G = forms.gram(feats)
    r = forms.load(feats, forms.defect(current))
    for a in range(ns):
        for k in range(m):
            ca = torch.zeros(ns, m, dtype=torch.float64)
            ca[a, k] = 1.0
            ta = forms.combine(ca, feats)
            expect = forms.linear(ta) - forms.bilinear(current, ta)
            assert torch.isclose(r[a * m + k], expect, rtol=1e-12, atol=1e-15)
            for b in range(ns):
                for l in range(m):
                    cb = torch.zeros(ns, m, dtype=torch.float64)
                    cb[b, l] = 1.0
                    assert torch.isclose(G[a * m + k, b * m + l],
                                         forms.bilinear(ta, forms.combine(cb, feats)),
                                         rtol=1e-12, atol=1e-15)


def test_energy_error_of_exact_solution_is_zero_and_of_zero_is_norm():
    problem = manufactured_problem("coupled")
    q = tensor_gauss_legendre(problem.window, (32, 16))
    forms = RecoveryForms(problem, q)
    yb = np.full_like(q.gamma_b, q.y0)
    exact = Trace(torch.as_tensor(problem.sigma_derivative(q.y, q.gamma)),
                  torch.as_tensor(problem.exact(yb, q.gamma_b)))
    assert float(forms.energy_error(exact)) < 1e-13 * float(forms.energy_error(None))
    assert np.isclose(float(forms.energy_error(None)) ** 2, float(forms.bilinear(exact, exact)),
                      rtol=1e-12)


def test_gauss_legendre_rules_are_exact():
    x, w = gauss_legendre(5, 1.0, 3.0)
    assert np.isclose(w @ x**9, (3.0**10 - 1.0) / 10, rtol=1e-13)
    q = tensor_gauss_legendre((0, 2, 1, 4), (4, 3))
    assert np.isclose(q.integrate(q.y**7 * q.gamma**5), (2**8 / 8) * (4**6 - 1) / 6, rtol=1e-13)
    assert np.isclose(q.weights_b.sum(), 3.0)
    c = composite_gauss_legendre(np.linspace(0, 1, 4), np.linspace(0, 2, 3), (2, 2))
    assert np.isclose(c.integrate(c.y**3 * c.gamma), 0.25 * 2.0, rtol=1e-13)
    t = trapezoid_grid(np.linspace(0, 1, 11), np.linspace(0, 2, 5))
    assert np.isclose(t.integrate(t.y * t.gamma), 1.0, rtol=1e-13)
    assert parse_shape("256x128") == (256, 128)
    with pytest.raises(ValueError):
        parse_shape("256")


def test_l2_forms_gram_is_mass_matrix():
    q = trapezoid_grid(np.linspace(0, 1, 9), np.linspace(0, 1, 5))
    forms = L2Forms(q, np.ones(q.size))
    V = torch.stack([torch.ones(q.size, dtype=torch.float64), torch.as_tensor(q.y)], dim=1)
    G = forms.gram(Trace(V, None))
    assert torch.allclose(G, torch.tensor([[1.0, 0.5], [0.5, q.integrate(q.y**2)]],
                                          dtype=torch.float64), rtol=1e-13)


@pytest.mark.parametrize("kind", ["mono", "bi", "coupled"])
def test_reduced_least_squares_has_the_same_normal_equations(kind):
    """forms.reduced (per-species triangular factors) gives the output layer's normal equations,
    and weighted(u) . weighted(v) = <u, v>_W (the QR output layer and Galerkin solve)."""
    problem = manufactured_problem(kind)
    forms = RecoveryForms(problem, tensor_gauss_legendre(problem.window, (16, 8)))
    gen = torch.Generator().manual_seed(2)
    feats = Trace(torch.randn(forms.w.numel(), 6, generator=gen, dtype=torch.float64),
                  torch.randn(forms.wb.numel(), 6, generator=gen, dtype=torch.float64))
    d = forms.defect(forms.combine(torch.randn(problem.ns, 6, generator=gen, dtype=torch.float64), feats))
    A, b = forms.reduced(feats, d)
    assert A.shape == (problem.ns * (6 + forms.wb.numel()), problem.ns * 6)
    G = forms.gram(feats)
    assert torch.allclose(A.T @ A, G, rtol=1e-12, atol=1e-12 * float(G.abs().max()))
    assert torch.allclose(A.T @ b, forms.load(feats, d), rtol=1e-12, atol=1e-12)
    assert torch.isclose(forms.weighted(d) @ forms.weighted(forms.data), forms.inner(d, forms.data), rtol=1e-13)
    lf = L2Forms(forms.quadrature, np.ones((2, forms.w.numel())))
    A2, b2 = lf.reduced(Trace(feats.interior, None), lf.defect(None))
    assert torch.allclose(A2.T @ A2, lf.gram(Trace(feats.interior, None)), rtol=1e-12, atol=1e-12)
    assert torch.allclose(A2.T @ b2, lf.load(Trace(feats.interior, None), lf.defect(None)), rtol=1e-12, atol=1e-12)
