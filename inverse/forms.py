"""The least-squares forms of the stress recovery, written once in torch.

Every problem here is a least-squares problem  min_s ||d - T s||_W^2  with

    a(s, t) = <T s, T t>_W,     L(t) = <d, T t>_W,

so that L(t) - a(s, t) = <d - T s, T t>_W and, when the data are consistent
(d in the range of T), the energy error of any s is computable from the data:
||sigma - s||_a = ||d - T s||_W.

Stress recovery (Sec. 5.2, Eq. 21, Appendix A.2), species a, b = 1..ns:

    (T s)_a = k_a sum_b E[a, b] ds_b/dy  in Omega,   s_a  on Gamma = {y = y0},
    d_a     = j_a                          in Omega,  g_a  on Gamma,
    <u, v>_W = sum_a int_Omega u_a v_a dOmega + C sum_a int_Gamma u_a v_a dgamma,

with k_a = 2 a_a^2 f_a(phi) / (9 mu) and E the coupling matrix (ones on the
diagonal, E[a, b] = eps_ab). The exact minimiser has T sigma = d (sigma_y =
E^-1 j/k, sigma(y0) = g), so the data are always consistent.

L2 fit (phi^GNN, Fig. 15): (T u)_a = u_a in Omega, d_a = phi_a data.

A function on the quadrature is a ``Trace``: for the recovery forms its
y-derivative at the interior nodes and its values at the boundary nodes (all
the forms need); for the L2 fit its interior values.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch


class Trace(NamedTuple):
    """What the forms see of a function: interior (..., nq) and boundary (..., nb) parts."""

    interior: torch.Tensor
    boundary: torch.Tensor | None


def r_factor(X, b):
    """(R, z) with ||X c - b||^2 = ||R c - z||^2 + const for every c: the triangular factor of
    [X b] by Householder QR without forming Q (X itself is returned when it has too few rows)."""
    n, m = X.shape
    if n <= m:
        return X, b
    R = torch.linalg.qr(torch.cat((X, b[:, None]), dim=1), mode="r").R
    return R[:m, :m], R[:m, m]


def _tensor(x, device, dtype):
    return torch.as_tensor(np.asarray(x, dtype=float), device=device, dtype=dtype)


class _LeastSquaresForms:
    """Shared algebra: a(s, t) = <T s, T t>_W, L(t) = <d, T t>_W, with T, d, W set by subclasses."""

    needs_dy = True
    C = 0.0

    def inner(self, u: Trace, v: Trace):
        """<u, v>_W for observations u, v of shape (ns, nq) [+ (ns, nb)]."""
        val = torch.sum(self.w * u.interior * v.interior)
        if u.boundary is not None and v.boundary is not None:
            val = val + self.C * torch.sum(self.wb * u.boundary * v.boundary)
        return val

    def bilinear(self, s: Trace, t: Trace):
        """a(s, t)."""
        return self.inner(self.observe(s), self.observe(t))

    def linear(self, t: Trace):
        """L(t)."""
        return self.inner(self.data, self.observe(t))

    def defect(self, s: Trace | None) -> Trace:
        """d - T s: the data residual, so that L(t) - a(s, t) = <defect(s), T t>_W."""
        if s is None:
            return self.data
        o = self.observe(s)
        b = None if o.boundary is None else self.data.boundary - o.boundary
        return Trace(self.data.interior - o.interior, b)

    def energy_error(self, s: Trace | None):
        """||sigma - s||_a = ||d - T s||_W (exact minimiser sigma, consistent data)."""
        r = self.defect(s)
        return torch.sqrt(self.inner(r, r))

    def quotient(self, s: Trace | None, t: Trace):
        """(L(t) - a(s, t)) / a(t, t)^(1/2): the GNN error estimate of s (Eq. 23)."""
        ot = self.observe(t)
        return self.inner(self.defect(s), ot) / torch.sqrt(self.inner(ot, ot))

    def weighted(self, o: Trace):
        """W^(1/2) o as one vector: <u, v>_W = weighted(u) . weighted(v) for observations u, v."""
        parts = [(torch.sqrt(self.w) * o.interior).reshape(-1)]
        if o.boundary is not None and self.C > 0:
            parts.append((math.sqrt(self.C) * torch.sqrt(self.wb) * o.boundary).reshape(-1))
        return torch.cat(parts)

    def combine(self, coefficients, features: Trace) -> Trace:
        """Trace of t_b = sum_k c[b, k] psi_k from feature traces (nq, m), (nb, m)."""
        inner = coefficients @ features.interior.T
        bnd = None if features.boundary is None else coefficients @ features.boundary.T
        return Trace(inner, bnd)

    def points(self):
        """Interior (y, gamma) and boundary (y, gamma) nodes as torch tensors."""
        return self._interior, self._boundary


class RecoveryForms(_LeastSquaresForms):
    """The stress-recovery forms a, L of a RecoveryProblem on a quadrature (torch)."""

    needs_dy = True

    def __init__(self, problem, quadrature, device="cpu", dtype=torch.float64):
        self.problem = problem
        self.quadrature = q = quadrature
        self.device, self.dtype = torch.device(device), dtype
        self.ns = len(problem.species)
        self.C = float(problem.C)
        E = np.asarray(getattr(problem, "coupling", None) if getattr(problem, "coupling", None)
                       is not None else np.eye(self.ns), dtype=float)
        if E.shape != (self.ns, self.ns):
            raise ValueError(f"coupling must be {self.ns}x{self.ns}, got shape {E.shape}")
        self.E = _tensor(E, device, dtype)
        yb = np.full_like(q.gamma_b, q.y0)
        k = np.asarray(problem.k(q.y, q.gamma), dtype=float).reshape(self.ns, -1)
        j = np.asarray(problem.j(q.y, q.gamma), dtype=float).reshape(self.ns, -1)
        g = np.asarray(problem.g(q.gamma_b), dtype=float).reshape(self.ns, -1)
        if not (np.all(np.isfinite(k)) and np.all(k > 0)):
            raise ValueError("the mobility k = 2 a^2 f(phi) / (9 mu) must be finite and positive "
                             "on the quadrature (phi at or above maximum packing?)")
        self.k = _tensor(k, device, dtype)
        self.w = _tensor(q.weights, device, dtype)
        self.wb = _tensor(q.weights_b, device, dtype)
        self.data = Trace(_tensor(j, device, dtype), _tensor(g, device, dtype))
        self._interior = (_tensor(q.y, device, dtype), _tensor(q.gamma, device, dtype))
        self._boundary = (_tensor(yb, device, dtype), _tensor(q.gamma_b, device, dtype))

    def operator(self, dy):
        """(B s)_a = k_a sum_b E[a, b] ds_b/dy for dy of shape (ns, nq)."""
        return self.k * (self.E @ dy)

    def observe(self, s: Trace) -> Trace:
        """T s = (B s in Omega, s on Gamma)."""
        return Trace(self.operator(s.interior), s.boundary)

    def flux(self, dy):
        """Flux implied by a stress: j = B sigma (Eq. 21)."""
        return self.operator(dy)

    def gram(self, features: Trace):
        """a(e_a psi_k, e_b psi_l) for feature traces D = dpsi/dy (nq, m), P = psi|Gamma (nb, m).

        Returned as (ns m, ns m), index (a, k) -> a m + k:
        block(a, b) = sum_c E[c, a] E[c, b] D^T diag(w k_c^2) D + C delta_ab P^T diag(w_b) P.
        """
        D, P = features.interior, features.boundary
        m = D.shape[1]
        Mc = [D.T @ (D * (self.w * self.k[c] ** 2)[:, None]) for c in range(self.ns)]
        Mb = self.C * (P.T @ (P * self.wb[:, None]))
        G = D.new_zeros((self.ns * m, self.ns * m))
        for a in range(self.ns):
            for b in range(self.ns):
                blk = sum(self.E[c, a] * self.E[c, b] * Mc[c] for c in range(self.ns))
                if a == b:
                    blk = blk + Mb
                G[a * m:(a + 1) * m, b * m:(b + 1) * m] = blk
        return G

    def reduced(self, features: Trace, defect: Trace):
        """(A_r, b_r) with A_r^T A_r = gram and A_r^T b_r = load(features, defect), A_r of
        ns m + ns nb rows: each species' interior block sqrt(w) k_c D reduced to its triangular
        factor first (the coupling E only mixes those factors), so the output-layer least squares
        costs one QR of nq x (m + 1) per species instead of one of (ns nq) x (ns m).
        """
        D, P = features.interior, features.boundary
        sw = torch.sqrt(self.w)
        rows, rhs = [], []
        for c in range(self.ns):
            Rc, zc = r_factor(D * (sw * self.k[c])[:, None], sw * defect.interior[c])
            rows.append(torch.cat([self.E[c, b] * Rc for b in range(self.ns)], dim=1))
            rhs.append(zc)
        if self.C > 0:
            swb = math.sqrt(self.C) * torch.sqrt(self.wb)
            Pw = P * swb[:, None]
            for a in range(self.ns):
                rows.append(torch.cat([Pw if b == a else torch.zeros_like(Pw) for b in range(self.ns)], dim=1))
                rhs.append(swb * defect.boundary[a])
        return torch.cat(rows, dim=0), torch.cat(rhs)

    def load(self, features: Trace, defect: Trace):
        """L(e_b psi_k) - a(s, e_b psi_k) = <d - T s, T e_b psi_k>_W, shape (ns m,)."""
        D, P = features.interior, features.boundary
        u = self.E.T @ (self.w * self.k * defect.interior)
        r = u @ D + self.C * (defect.boundary * self.wb) @ P
        return r.reshape(-1)


class L2Forms(_LeastSquaresForms):
    """L2 projection a(u, v) = (u, v)_Omega, L(v) = (phi_data, v)_Omega (phi^GNN)."""

    needs_dy = False

    def __init__(self, quadrature, data, device="cpu", dtype=torch.float64):
        self.quadrature = q = quadrature
        self.device, self.dtype = torch.device(device), dtype
        data = np.asarray(data, dtype=float).reshape(-1, q.size)
        self.ns = data.shape[0]
        self.w = _tensor(q.weights, device, dtype)
        self.wb = None
        self.data = Trace(_tensor(data, device, dtype), None)
        self._interior = (_tensor(q.y, device, dtype), _tensor(q.gamma, device, dtype))
        self._boundary = None

    def observe(self, s: Trace) -> Trace:
        return Trace(s.interior, None)

    def gram(self, features: Trace):
        V = features.interior
        M = V.T @ (V * self.w[:, None])
        return torch.block_diag(*([M] * self.ns))

    def reduced(self, features: Trace, defect: Trace):
        """(A_r, b_r) with A_r^T A_r = gram, A_r^T b_r = load: per-species triangular factors."""
        V = features.interior * torch.sqrt(self.w)[:, None]
        parts = [r_factor(V, torch.sqrt(self.w) * defect.interior[a]) for a in range(self.ns)]
        return torch.block_diag(*[R for R, _ in parts]), torch.cat([z for _, z in parts])

    def load(self, features: Trace, defect: Trace):
        return ((self.w * defect.interior) @ features.interior).reshape(-1)
