"""Flux from measured stress: the paper's forward check (Eq. 11).

Eq. 11:  j = (2 a^2 / (9 mu)) f(phi) d sigma_22/dy, which needs the derivative of a
noisy measured stress. Two derivative methods, per strain column:

- ``polyfit``: the paper's least-squares polynomial of degree 20 (in a scaled
  variable, numpy's Polynomial.fit), differentiated exactly.
- ``fe``: a regularised finite-element projection: u in the C1 cubic Hermite
  space on a 1-D mesh minimising sum_i (u(y_i) - sigma_i)^2 + alpha int (u'')^2 dy
  (a finite-element smoothing spline), with alpha chosen by generalised
  cross-validation (GCV) over a log grid unless given; then du/dy.  Penalising
  the curvature rather than the slope (an H1 penalty) leaves linear trends, and
  so the mean derivative, unbiased; an H1 penalty shrinks every derivative
  toward zero.

The flux from volume fraction alone (Eq. 22) is ``continuum.conservation``.
"""

from __future__ import annotations

import numpy as np

METHODS = ("polyfit", "fe")


class DerivativeError(ValueError):
    """Bad request for a derivative; one-line message."""


def derivative_polyfit(y, values, degree=20):
    """d/dy of a degree-``degree`` least-squares polynomial fit, column by column.

    values: (ny, ncol). Returns (fit, derivative), both (ny, ncol).
    """
    from numpy.polynomial import Polynomial

    y = np.asarray(y, dtype=float)
    values = np.atleast_2d(np.asarray(values, dtype=float).T).T
    if degree >= y.size:
        raise DerivativeError(f"polynomial degree {degree} needs more than {degree} points in y, got {y.size}")
    fit = np.empty_like(values)
    der = np.empty_like(values)
    for c in range(values.shape[1]):
        p = Polynomial.fit(y, values[:, c], degree)
        fit[:, c] = p(y)
        der[:, c] = p.deriv()(y)
    return fit, der


def _fe_smoother(y, n_el=None):
    from skfem import Basis, BilinearForm, ElementLineHermite, MeshLine, asm

    @BilinearForm
    def curvature_energy(u, v, _):
        return u.hess[0][0] * v.hess[0][0]

    n_el = n_el or max(8, y.size // 2)
    mesh = MeshLine(np.linspace(y[0], y[-1], n_el + 1))
    basis = Basis(mesh, ElementLineHermite())
    K = asm(curvature_energy, basis).toarray()
    P = basis.probes(y[None, :]).toarray()
    cells = mesh.element_finder()(y)
    loc = basis.mapping.invF(y[None, :, None], tind=cells)
    D = np.zeros_like(P)
    for i in range(basis.Nbfun):
        g = basis.elem.gbasis(basis.mapping, loc, i, tind=cells)[0].grad[0].reshape(-1)
        np.add.at(D, (np.arange(y.size), basis.element_dofs[i, cells]), g)
    return P, K, D


def derivative_fe(y, values, alpha=None, alphas=None):
    """Curvature-regularised Hermite projection of each column and its derivative.

    alpha: the regularisation weight (relative to trace(P^T P)/trace(K)); None
    picks it by GCV, one alpha for all columns, minimising the summed score.
    The generalised eigenbasis of (K, P^T P) (Demmler-Reinsch) makes every
    trial alpha cost O(n^2): influence-matrix trace sum 1/(1 + alpha lambda_i).
    Returns (fit, derivative, alpha).
    """
    from scipy.linalg import eigh

    y = np.asarray(y, dtype=float)
    values = np.atleast_2d(np.asarray(values, dtype=float).T).T
    n = y.size
    P, K, D = _fe_smoother(y, n_el=max(4, n // 3))
    PtP = P.T @ P
    scale = np.trace(PtP) / max(np.trace(K), 1e-300)
    lam, V = eigh(scale * K, PtP + 1e-14 * np.trace(PtP) / PtP.shape[0] * np.eye(PtP.shape[0]))
    lam = np.clip(lam, 0.0, None)
    PV = P @ V            # (n, m), PV^T PV = I
    beta = PV.T @ values  # (m, ncol)

    def coefs(a):
        return V @ (beta / (1.0 + a * lam)[:, None])

    if alpha is None:
        grid = alphas if alphas is not None else np.logspace(-12, 4, 65)
        vv = np.sum(values**2)
        best = None
        for a in grid:
            shrink = 1.0 / (1.0 + a * lam)
            fitted = PV @ (beta * shrink[:, None])
            rss = max(vv - 2 * np.sum(values * fitted) + np.sum(fitted**2), 0.0)
            tr = n - np.sum(shrink)
            score = n * rss / max(tr, 1e-12) ** 2
            if best is None or score < best[0]:
                best = (score, a)
        alpha = best[1]
    c = coefs(alpha)
    return P @ c, D @ c, float(alpha)


def flux_from_stress(y, sigma22, k, method="fe", degree=20, alpha=None):
    """Eq. 11: j = k d sigma22/dy with k = 2 a^2 f(phi)/(9 mu) given on the same grid (ny, ncol)."""
    if method == "polyfit":
        _, d = derivative_polyfit(y, sigma22, degree)
        return k * d
    if method == "fe":
        _, d, _ = derivative_fe(y, sigma22, alpha)
        return k * d
    raise DerivativeError(f"unknown derivative method {method!r}; allowed: {', '.join(METHODS)}")
