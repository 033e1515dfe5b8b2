"""The IMEX Newton step of the stiff contact forces: Newton for  alpha d - h M0 F_c(pos + d) = rhs.

d is the displacement of the step, M0 = diag(1/(6 pi a_i)) the free-draining mobility and F_c the
force effects' forces (particles.motion.effects), linearised by their ``linearise`` into a normal stiffness
B = -dF_c/dY. Each Newton correction solves (alpha M0^-1 + h B) x = -g by block-Jacobi
preconditioned, inexact CG (particles.motion.dynamics describes the scheme). ``newton_loop`` is shared with
the torch path (particles.backends.torch_effects), whose correction runs on tensors.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["Stiffness", "newton_loop", "imex_newton"]


class Stiffness:
    """Forces and the linearised normal stiffness of the effects at one set of positions."""

    def __init__(self, n, npairs):
        self.forces = np.zeros((n, 3))
        self.unit = np.zeros((max(npairs, 1), 3))
        self.kn = np.zeros(max(npairs, 1))
        self.kw = np.zeros(n)

    def reset(self):
        self.forces[:] = 0.0
        self.kn[:] = 0.0
        self.kw[:] = 0.0


@numba.njit(cache=True)
def _apply(x, diag, h, pairs, npairs, unit, kn, kw, out):
    """out = (diag + h B) x for x of shape (N, 3), over the listed (active) pairs."""
    n = x.shape[0]
    for i in range(n):
        for k in range(3):
            out[i, k] = diag[i] * x[i, k]
        out[i, 1] += h * kw[i] * x[i, 1]
    for p in range(npairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        s = 0.0
        for k in range(3):
            s += unit[p, k] * (x[i, k] - x[j, k])
        s *= h * kn[p]
        for k in range(3):
            out[i, k] += s * unit[p, k]
            out[j, k] -= s * unit[p, k]


@numba.njit(cache=True, inline="always")
def _block_solve(pinv, i, r, z):
    """z[i] = pinv[i] r[i] (the 3 x 3 block of particle i)."""
    r0, r1, r2 = r[i, 0], r[i, 1], r[i, 2]
    for k in range(3):
        z[i, k] = pinv[i, k, 0] * r0 + pinv[i, k, 1] * r1 + pinv[i, k, 2] * r2


@numba.njit(cache=True)
def _active_pairs(pairs, npairs, unit, kn):
    """The pairs in contact (kn != 0), in list order, with their unit vectors and stiffness: the CG's
    pair loop visits only these."""
    m = 0
    for p in range(npairs):
        if kn[p] != 0.0:
            m += 1
    act_pairs = np.empty((m, 2), dtype=pairs.dtype)
    act_unit = np.empty((m, 3))
    act_kn = np.empty(m)
    m = 0
    for p in range(npairs):
        if kn[p] != 0.0:
            act_pairs[m, 0] = pairs[p, 0]
            act_pairs[m, 1] = pairs[p, 1]
            for k in range(3):
                act_unit[m, k] = unit[p, k]
            act_kn[m] = kn[p]
            m += 1
    return act_pairs, act_unit, act_kn


@numba.njit(cache=True)
def _block_jacobi(diag_m, h, kw, act_pairs, act_unit, act_kn):
    """The inverses of each particle's 3 x 3 diagonal block of (alpha M0^-1 + h B): its drag, the wall
    stiffness and the sum of its contacts' h k_n u u^T, inverted by the adjugate."""
    n = diag_m.shape[0]
    blk = np.zeros((n, 3, 3))
    for i in range(n):
        for k in range(3):
            blk[i, k, k] = diag_m[i]
        blk[i, 1, 1] += h * kw[i]
    for p in range(act_kn.shape[0]):
        i = act_pairs[p, 0]
        j = act_pairs[p, 1]
        for k in range(3):
            for l in range(3):
                c = h * act_kn[p] * act_unit[p, k] * act_unit[p, l]
                blk[i, k, l] += c
                blk[j, k, l] += c
    pinv = np.empty((n, 3, 3))
    for i in range(n):
        a = blk[i]
        c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
        c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
        c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
        inv_det = 1.0 / (a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02)
        pinv[i, 0, 0] = c00 * inv_det
        pinv[i, 1, 0] = c01 * inv_det
        pinv[i, 2, 0] = c02 * inv_det
        pinv[i, 0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv_det
        pinv[i, 1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv_det
        pinv[i, 2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv_det
        pinv[i, 0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv_det
        pinv[i, 1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv_det
        pinv[i, 2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv_det
    return pinv


@numba.njit(cache=True)
def _block_pcg(r, pinv, diag_m, h, act_pairs, act_unit, act_kn, kw, floor, eta, cg_max):
    """CG for (diag + h B) x = r from x = 0, preconditioned by the blocks ``pinv``; stops when the
    residual is ``eta`` times the first, at the floor (a squared norm), or after ``cg_max``
    iterations. Returns (x, iterations); r is overwritten."""
    n = r.shape[0]
    m = act_kn.shape[0]
    x = np.zeros((n, 3))
    z = np.empty((n, 3))
    q = np.empty((n, 3))
    ap = np.empty((n, 3))
    rr = 0.0
    rz = 0.0
    for i in range(n):
        _block_solve(pinv, i, r, z)
        for k in range(3):
            q[i, k] = z[i, k]
            rr += r[i, k] * r[i, k]
            rz += r[i, k] * z[i, k]
    target = max(floor, eta * eta * rr)
    cg_total = 0
    for cg in range(cg_max):
        if rr <= target:
            break
        _apply(q, diag_m, h, act_pairs, m, act_unit, act_kn, kw, ap)
        qap = 0.0
        for i in range(n):
            for k in range(3):
                qap += q[i, k] * ap[i, k]
        step = rz / qap
        rr = 0.0
        rz_new = 0.0
        for i in range(n):
            for k in range(3):
                x[i, k] += step * q[i, k]
                r[i, k] -= step * ap[i, k]
            _block_solve(pinv, i, r, z)
            for k in range(3):
                rr += r[i, k] * r[i, k]
                rz_new += r[i, k] * z[i, k]
        beta = rz_new / rz
        rz = rz_new
        for i in range(n):
            for k in range(3):
                q[i, k] = z[i, k] + beta * q[i, k]
        cg_total += 1
    return x, cg_total


@numba.njit(cache=True)
def _newton_correction(d, rhs, alpha, h, drag, forces, pairs, npairs, unit, kn, kw, tol, cg_max, eta):
    """One Newton correction of  alpha d - h M0 F_c(pos + d) = rhs  (M0 = 1 / (6 pi a_i)) with the
    effects' forces and stiffness at pos + d, by block-Jacobi preconditioned CG on the SPD system
    (alpha M0^-1 + h B); adds it to d. Returns (largest |correction|, CG iterations).

    The preconditioner is each particle's 3 x 3 diagonal block of the system (its drag, the wall
    stiffness and the sum of its contacts' h k_n u u^T), inverted. The CG is inexact (Eisenstat &
    Walker's forcing term): it stops when the residual is ``eta`` times the Newton residual |g|,
    or at the absolute floor 1e-3 tol alpha min(drag) that a tight solve reaches.
    """
    n = d.shape[0]
    diag_m = alpha * drag
    act_pairs, act_unit, act_kn = _active_pairs(pairs, npairs, unit, kn)
    r = np.empty((n, 3))
    for i in range(n):
        for k in range(3):
            r[i, k] = h * forces[i, k] - drag[i] * (alpha * d[i, k] - rhs[i, k])   # -g
    pinv = _block_jacobi(diag_m, h, kw, act_pairs, act_unit, act_kn)
    x, cg_total = _block_pcg(r, pinv, diag_m, h, act_pairs, act_unit, act_kn, kw,
                             (1e-3 * tol * alpha * drag.min()) ** 2, eta, cg_max)
    worst = 0.0
    for i in range(n):
        for k in range(3):
            d[i, k] += x[i, k]
            worst = max(worst, abs(x[i, k]))
    return worst, cg_total


@numba.njit(cache=True)
def _initial_displacement(rhs, alpha, h, drag, forces):
    """d = (rhs + h M0 F_c(pos)) / alpha: the explicit predictor of the Newton iteration."""
    n = rhs.shape[0]
    d = np.empty((n, 3))
    for i in range(n):
        for k in range(3):
            d[i, k] = (rhs[i, k] + h * forces[i, k] / drag[i]) / alpha
    return d


def newton_loop(effects, pos, stiff, predictor, correct, tol, newton_max):
    """Newton's loop of the IMEX step, for either array kind (NumPy here, torch in
    particles.backends.torch_effects): ``stiff`` holds the effects' forces and stiffness, ``predictor(stiff)``
    the first displacement from those at ``pos``, ``correct(d, stiff)`` adds one correction to d and
    returns (largest |correction|, CG iterations). Returns (d, Newton iterations, CG iterations,
    converged: the largest correction at most ``tol``)."""
    for e in effects:
        e.linearise(pos, stiff)
    d = predictor(stiff)
    cg_total = 0
    for it in range(newton_max):
        stiff.reset()
        for e in effects:
            e.linearise(pos + d, stiff)
        worst, cgs = correct(d, stiff)
        cg_total += cgs
        if not np.isfinite(worst):
            return d, it + 1, cg_total, False
        if worst <= tol:
            return d, it + 1, cg_total, True
    return d, newton_max, cg_total, False


def imex_newton(effects, pos, rhs, alpha, h, radii, pairs, npairs, tol, newton_max, cg_max, eta=1e-2):
    """Newton for  alpha d - h M0 F_c(pos + d) = rhs, F_c and its stiffness from the effects'
    ``linearise``; each correction's CG stops at ``eta`` times the Newton residual (inexact
    Newton). Converged when the largest correction is at most ``tol``. Returns (d, Newton
    iterations, CG iterations, converged)."""
    drag = 6.0 * math.pi * radii
    return newton_loop(
        effects, pos, Stiffness(pos.shape[0], npairs),
        lambda stiff: _initial_displacement(rhs, alpha, h, drag, stiff.forces),
        lambda d, stiff: _newton_correction(d, rhs, alpha, h, drag, stiff.forces, pairs, npairs, stiff.unit,
                                            stiff.kn, stiff.kw, tol, cg_max, eta),
        tol, newton_max)
