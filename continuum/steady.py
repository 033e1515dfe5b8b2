"""Steady state of the channel suspension balance model, solved directly (no time stepping).

At steady state every flux vanishes, so (docs/physics.md section 4)

    Sigma_22 = -lambda_2 eta_n(phi) (|gdot| + gdot_NL) = -lambda_2 Pi   uniform,
    gdot = f_D (h - y) / eta_s(phi),   gdot_NL = xi a U_max / h^2,   U_max = int_0^h gdot dy,
    (1/h) int_0^h phi dy = phi_B.

For given (Pi, gdot_NL) the first line is, at each y, a scalar equation in phi whose
left side eta_n (|gdot| + gdot_NL) increases strictly with phi (eta_n and eta_n/eta_s
increase for both closures), so it has one root in (0, phi_max), found by vectorised
bisection to round-off. Pi follows from the mean constraint (Brent), gdot_NL from its
self-consistency (Brent). Integrals use composite Gauss-Legendre panels graded
geometrically toward the centreline, where the profile has its cusp.

Bidisperse (Eq. 15/21 with any coupling of non-zero determinant): j_L = j_S = 0 forces
both phase stresses (phi_i/phi) Sigma_22 to be uniform, hence the composition
phi_L/phi = 1 - beta is uniform and phi_c is the constant Eq. 18 value: the total phi
solves the monodisperse problem with phi_m = phi_c.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from .sbm import SBMParams


@dataclass
class SteadyState:
    y: np.ndarray          # positions in [0, H_y]
    phi: np.ndarray        # (ns, ny) per unknown species (all, or large/small)
    Pi: float              # Sigma_22 = -lambda_2 Pi
    gdot_nl: float
    U_max: float
    U_z: float


class _Quadrature:
    """Composite Gauss-Legendre on [0, h], panels graded toward y = h."""

    def __init__(self, h, n_uniform=48, n_graded=40, ratio=0.6, order=10):
        edges = list(np.linspace(0.0, 0.5 * h, n_uniform + 1))
        d = 0.5 * h
        graded = [0.5 * h]
        for _ in range(n_graded):
            d *= ratio
            graded.append(h - d)
        edges = np.array(edges[:-1] + graded + [h])
        gx, gw = np.polynomial.legendre.leggauss(order)
        a, b = edges[:-1], edges[1:]
        self.y = (a[:, None] + (b - a)[:, None] * (gx + 1) / 2).ravel()
        self.w = ((b - a)[:, None] * gw / 2).ravel()
        self.edges = edges


def _upper_integrals(q, fun, order=10):
    """int_{y_q}^{h} fun dy at every quadrature point y_q (panel tails plus a Gauss rule on [y_q, b])."""
    gx, gw = np.polynomial.legendre.leggauss(order)
    a, b = q.edges[:-1], q.edges[1:]
    npan = a.size
    per = q.y.size // npan
    panel = (q.w.reshape(npan, per) * fun(q.y).reshape(npan, per)).sum(axis=1)
    tail = np.concatenate([np.cumsum(panel[::-1])[::-1][1:], [0.0]])
    bq = np.repeat(b, per)
    pts = q.y[:, None] + (bq - q.y)[:, None] * (gx + 1) / 2
    part = (fun(pts.ravel()).reshape(pts.shape) @ gw) * (bq - q.y) / 2
    return np.repeat(tail, per) + part


def _phi_of_stress(params: SBMParams, y, Pi, gnl, comp, pmax, iters=64):
    """Root phi in (0, pmax) of eta_n(phi)(|f_D (h - y)| / eta_s(phi) + gnl) = Pi (vectorised bisection)."""
    lo = np.zeros_like(y)
    hi = np.full_like(y, pmax)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        phis = comp[:, None] * mid[None]
        with np.errstate(divide="ignore", invalid="ignore"):
            eta_s, eta_n = params.viscosities(phis)
            val = eta_n * (np.abs(params.f_D * (params.h - y)) / eta_s + gnl)
        val = np.where(np.isfinite(val), val, np.inf)
        up = val > Pi
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    return np.minimum(0.5 * (lo + hi), pmax * (1.0 - 1e-14))


def steady_state(params: SBMParams, y=None, quadrature=None) -> SteadyState:
    """The steady profile(s) of ``params`` on y (default 401 points across [0, H_y])."""
    params.validate()
    h = params.h
    q = quadrature or _Quadrature(h)
    comp = params.bulk / params.phi_B
    pmax = float(params.max_packing(params.bulk))

    def profile(Pi, gnl, yy):
        return _phi_of_stress(params, yy, Pi, gnl, comp, pmax)

    def mean_phi(Pi, gnl):
        return q.w @ profile(Pi, gnl, q.y) / h

    def stress_for(gnl):
        f = lambda lp: mean_phi(np.exp(lp), gnl) - params.phi_B
        return np.exp(brentq(f, np.log(1e-14), np.log(1e6), xtol=1e-15, rtol=1e-15, maxiter=400))

    def u_max(Pi, gnl):
        phi = profile(Pi, gnl, q.y)
        eta_s = params.viscosities(comp[:, None] * phi[None])[0]
        return q.w @ (params.f_D * (h - q.y) / eta_s)

    if params.xi == 0.0:
        gnl = 0.0
    else:
        res = lambda g: g - params.nonlocal_rate(u_max(stress_for(g), g))
        g_hi = params.nonlocal_rate(params.f_D * h**2 / 2.0)  # particle-free centreline velocity bound
        gnl = brentq(res, 0.0, g_hi, xtol=1e-16, rtol=1e-14)
    Pi = stress_for(gnl)
    phi_q = profile(Pi, gnl, q.y)
    eta_s = params.viscosities(comp[:, None] * phi_q[None])[0]
    gdot = params.f_D * (h - q.y) / eta_s
    Umax = q.w @ gdot
    # bulk particle velocity: int phi u / int phi with u(y) = int_0^y gdot, by parts
    upper = _upper_integrals(q, lambda yy: profile(Pi, gnl, yy))
    U_z = (q.w @ (gdot * upper)) / (q.w @ phi_q)
    if y is None:
        y = np.linspace(0.0, params.H_y, 401)
    y = np.asarray(y, dtype=float)
    yc = np.where(y > h, 2 * h - y, y)
    phi = profile(Pi, gnl, yc)
    return SteadyState(y=y, phi=comp[:, None] * phi[None], Pi=float(Pi), gdot_nl=float(gnl),
                       U_max=float(Umax), U_z=float(U_z))
