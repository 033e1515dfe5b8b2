"""Quadrature rules on the recovery window Omega = (y0, y1) x (gamma0, gamma1).

A rule carries interior nodes and weights (the integral over Omega, Eq. 24 of the
paper) and a boundary rule on Gamma = {y = y0} x (gamma0, gamma1) for the
C int_Gamma s t dgamma term of the least-squares form. The paper trains on a
256 x 128 Gauss-Legendre tensor rule in (y, gamma); errors are measured on a
separate, finer rule (``validation_quadrature``) whose nodes are not the
training nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TRAINING_SHAPE = (256, 128)
VALIDATION_SHAPE = (384, 192)


@dataclass(frozen=True)
class Quadrature:
    """Nodes and weights: interior (y, gamma, weights), boundary (gamma_b, weights_b) at y = y0.

    ``shape`` is (ny, ngamma) for tensor rules (nodes flattened y-major), else None.
    """

    y: np.ndarray
    gamma: np.ndarray
    weights: np.ndarray
    gamma_b: np.ndarray
    weights_b: np.ndarray
    y0: float
    shape: tuple | None = None

    @property
    def size(self):
        return self.weights.size

    def integrate(self, values):
        """sum_q w_q f_q over Omega for values of shape (..., nq)."""
        return np.asarray(values) @ self.weights


def gauss_legendre(n, a, b):
    """n-point Gauss-Legendre nodes and weights on (a, b); exact for degree 2n - 1."""
    if n < 1:
        raise ValueError(f"a Gauss-Legendre rule needs at least one point, got {n}")
    x, w = np.polynomial.legendre.leggauss(int(n))
    half = 0.5 * (b - a)
    return a + half * (x + 1.0), half * w


def tensor_gauss_legendre(window, shape=TRAINING_SHAPE):
    """Tensor Gauss-Legendre rule with shape = (ny, ngamma) points on the window (y0, y1, g0, g1).

    The boundary rule is the ngamma-point rule in gamma at y = y0.
    """
    y0, y1, g0, g1 = (float(v) for v in window)
    ny, ng = (int(v) for v in shape)
    yq, wy = gauss_legendre(ny, y0, y1)
    gq, wg = gauss_legendre(ng, g0, g1)
    Y, G = np.meshgrid(yq, gq, indexing="ij")
    return Quadrature(Y.ravel(), G.ravel(), np.outer(wy, wg).ravel(), gq, wg, y0, (ny, ng))


def composite_gauss_legendre(y_breaks, gamma_breaks, points=(3, 3)):
    """Composite tensor Gauss-Legendre rule on the cells of a tensor mesh.

    ``points`` per cell in (y, gamma); exact for piecewise polynomials on that mesh of
    degree 2 p - 1 in each direction (used to integrate finite-element functions).
    """
    def composite(breaks, p):
        breaks = np.asarray(breaks, dtype=float)
        x, w = np.polynomial.legendre.leggauss(int(p))
        h = np.diff(breaks)[:, None]
        nodes = breaks[:-1, None] + 0.5 * h * (x + 1.0)
        return nodes.ravel(), (0.5 * h * w).ravel()

    yq, wy = composite(y_breaks, points[0])
    gq, wg = composite(gamma_breaks, points[1])
    Y, G = np.meshgrid(yq, gq, indexing="ij")
    return Quadrature(Y.ravel(), G.ravel(), np.outer(wy, wg).ravel(), gq, wg,
                      float(y_breaks[0]), (yq.size, gq.size))


def trapezoid_grid(y, gamma):
    """Tensor trapezoid rule on a data grid (the grid's own points, for L2 fits of gridded data)."""
    y = np.asarray(y, dtype=float)
    gamma = np.asarray(gamma, dtype=float)

    def trap(x):
        w = np.zeros_like(x)
        d = np.diff(x)
        w[:-1] += 0.5 * d
        w[1:] += 0.5 * d
        return w

    wy, wg = trap(y), trap(gamma)
    Y, G = np.meshgrid(y, gamma, indexing="ij")
    return Quadrature(Y.ravel(), G.ravel(), np.outer(wy, wg).ravel(), gamma.copy(), wg,
                      float(y[0]), (y.size, gamma.size))


def validation_quadrature(window, shape=VALIDATION_SHAPE):
    """The finer rule on which errors are measured (default 384 x 192 Gauss-Legendre)."""
    return tensor_gauss_legendre(window, shape)


def parse_shape(text):
    """'256x128' -> (256, 128)."""
    if isinstance(text, (tuple, list)):
        parts = list(text)
    else:
        parts = str(text).lower().replace("*", "x").split("x")
    try:
        shape = tuple(int(p) for p in parts)
    except ValueError:
        raise ValueError(f"quadrature must be NYxNGAMMA (e.g. 256x128), got {text!r}") from None
    if len(shape) != 2 or min(shape) < 1:
        raise ValueError(f"quadrature must be NYxNGAMMA with positive sizes, got {text!r}")
    return shape
