"""FCM grid operators (Numba): Gaussian envelopes, spreading and interpolation.

Envelopes (physics.md section 2), separable Gaussians truncated at |x_d - Y_d| <= R
in each direction (a cube of half-width R = support * s):

    Delta(r)  = (2 pi s^2)^(-3/2)  exp(-r^2 / (2 s^2)),    s  = a / sqrt(pi)
    Delta'(r) = (2 pi s'^2)^(-3/2) exp(-r^2 / (2 s'^2)),   s' = a / (6 sqrt(pi))^(1/3)

Spreading:      f_i(x) = sum_n F_ni Delta_n(x) + G_nij d_j Delta'_n(x),   G = S + (1/2) eps . T
Interpolation:  V_ni = int u_i Delta_n dV,
                Gamma_nim = int (d_m u_i) Delta'_n dV = - int u_i d_m Delta'_n dV

The gradient is interpolated through the derivative of the envelope (integration by
parts): there is no boundary term because u = 0 on the walls and the envelope is
negligible on the faces of its truncation cube. In y the interpolation integral runs over the
fluid nodes only (trapezoidal rule on [0, H]; u = 0 on the wall nodes), so an envelope
that crosses a wall is truncated at it.

Parallelism: the weights and the interpolation loop over particles (prange, read-only
on the grid). Spreading loops over x planes of the grid (prange): each thread writes
only its own plane and visits the particles whose stencil covers it (a counting sort by
x cell), so there is no write race and no per-thread copy of the grid.
"""

from __future__ import annotations

import numba as nb
import numpy as np

SQRT_PI = np.sqrt(np.pi)
MONOPOLE_WIDTH = 1.0 / SQRT_PI                  # s / a
DIPOLE_WIDTH = 1.0 / (6.0 * SQRT_PI) ** (1.0 / 3.0)  # s' / a


@nb.njit(parallel=True, cache=True)
def envelope_weights(pos, sig_m, sig_d, radius, spacing, nodes, half, idx, gm, gd, dgd, cells):
    """1-D envelope factors on each particle's stencil of 2 half + 1 nodes per direction.

    idx[n, d, w]: grid index (periodically wrapped) of stencil node w in direction d;
    gm, gd: monopole and dipole Gaussians; dgd: d/dx_d of the dipole Gaussian; all zero
    beyond the truncation radius, each normalised on the grid (sum h gm = sum h gd = 1,
    -sum h (x - Y) dgd = 1). cells[n]: the x index of the node nearest particle n.
    """
    n_part = pos.shape[0]
    width = 2 * half + 1
    for n in nb.prange(n_part):
        sm2 = sig_m[n] * sig_m[n]
        sd2 = sig_d[n] * sig_d[n]
        cm = 1.0 / np.sqrt(2.0 * np.pi * sm2)
        cd = 1.0 / np.sqrt(2.0 * np.pi * sd2)
        r = radius[n]
        for d in range(3):
            h = spacing[d]
            c = int(np.floor(pos[n, d] / h + 0.5))
            if d == 0:
                cells[n] = c % nodes[0]
            sum_m = 0.0
            sum_d = 0.0
            moment = 0.0
            for w in range(width):
                j = c - half + w
                dist = j * h - pos[n, d]
                idx[n, d, w] = j % nodes[d]
                if abs(dist) > r:
                    gm[n, d, w] = 0.0
                    gd[n, d, w] = 0.0
                    dgd[n, d, w] = 0.0
                else:
                    gm[n, d, w] = cm * np.exp(-0.5 * dist * dist / sm2)
                    e = cd * np.exp(-0.5 * dist * dist / sd2)
                    gd[n, d, w] = e
                    dgd[n, d, w] = -dist / sd2 * e
                    sum_m += gm[n, d, w]
                    sum_d += e
                    moment -= dist * dgd[n, d, w]
            # discrete normalisation: unit mass of both envelopes, unit first moment of the
            # derivative (the spread force and force dipole are exactly F and G)
            fm = 1.0 / (h * sum_m)
            fd = 1.0 / (h * sum_d)
            f1 = 1.0 / (h * moment)
            for w in range(width):
                gm[n, d, w] *= fm
                dgd[n, d, w] *= f1
                gd[n, d, w] *= fd


@nb.njit(cache=True)
def sort_by_cell(cells, ncell, order, start):
    """Counting sort of particles by x cell: particles of cell c are order[start[c]:start[c+1]]."""
    start[:] = 0
    for n in range(cells.shape[0]):
        start[cells[n] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    for n in range(cells.shape[0]):
        c = cells[n]
        order[fill[c]] = n
        fill[c] += 1


@nb.njit(parallel=True, cache=True)
def spread_monopoles(force, order, start, idx, gm, forces, half):
    """force[:, x, y, z] += sum_n F_n Delta_n(x, y, z)."""
    nx = force.shape[1]
    width = 2 * half + 1
    for i in nb.prange(nx):
        for w in range(width):
            cell = (i + half - w) % nx
            for p in range(start[cell], start[cell + 1]):
                n = order[p]
                wx = gm[n, 0, w]
                if wx == 0.0:
                    continue
                f0 = forces[n, 0] * wx
                f1 = forces[n, 1] * wx
                f2 = forces[n, 2] * wx
                for b in range(width):
                    wy = gm[n, 1, b]
                    if wy == 0.0:
                        continue
                    jy = idx[n, 1, b]
                    for c in range(width):
                        wz = gm[n, 2, c] * wy
                        jz = idx[n, 2, c]
                        force[0, i, jy, jz] += f0 * wz
                        force[1, i, jy, jz] += f1 * wz
                        force[2, i, jy, jz] += f2 * wz


@nb.njit(parallel=True, cache=True)
def spread_multipoles(force, order, start, idx, gm, gd, dgd, forces, dipoles, half):
    """force[:, x] += sum_n F_n Delta_n(x) + G_n . grad Delta'_n(x)  (f_i += G_ij d_j Delta')."""
    nx = force.shape[1]
    width = 2 * half + 1
    for i in nb.prange(nx):
        for w in range(width):
            cell = (i + half - w) % nx
            for p in range(start[cell], start[cell + 1]):
                n = order[p]
                mx = gm[n, 0, w]
                dx0 = gd[n, 0, w]
                dx1 = dgd[n, 0, w]
                if mx == 0.0 and dx0 == 0.0:
                    continue
                f0 = forces[n, 0]
                f1 = forces[n, 1]
                f2 = forces[n, 2]
                g00 = dipoles[n, 0, 0]
                g01 = dipoles[n, 0, 1]
                g02 = dipoles[n, 0, 2]
                g10 = dipoles[n, 1, 0]
                g11 = dipoles[n, 1, 1]
                g12 = dipoles[n, 1, 2]
                g20 = dipoles[n, 2, 0]
                g21 = dipoles[n, 2, 1]
                g22 = dipoles[n, 2, 2]
                for b in range(width):
                    jy = idx[n, 1, b]
                    mxy = mx * gm[n, 1, b]
                    t0 = dx1 * gd[n, 1, b]      # d_x Delta' / (z factor)
                    t1 = dx0 * dgd[n, 1, b]     # d_y Delta'
                    t2 = dx0 * gd[n, 1, b]      # Delta' (x, y factors), z derivative below
                    if mxy == 0.0 and t2 == 0.0 and t1 == 0.0:
                        continue
                    for c in range(width):
                        jz = idx[n, 2, c]
                        wm = mxy * gm[n, 2, c]
                        ez = gd[n, 2, c]
                        w0 = t0 * ez
                        w1 = t1 * ez
                        w2 = t2 * dgd[n, 2, c]
                        force[0, i, jy, jz] += f0 * wm + g00 * w0 + g01 * w1 + g02 * w2
                        force[1, i, jy, jz] += f1 * wm + g10 * w0 + g11 * w1 + g12 * w2
                        force[2, i, jy, jz] += f2 * wm + g20 * w0 + g21 * w1 + g22 * w2


@nb.njit(parallel=True, cache=True)
def interpolate_velocity(vel, idx, gm, quad_y, dvol, half, out):
    """out[n, i] = int u_i Delta_n dV over the fluid (quad_y: weights in y, zero outside the fluid)."""
    width = 2 * half + 1
    for n in nb.prange(idx.shape[0]):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for a in range(width):
            wx = gm[n, 0, a]
            if wx == 0.0:
                continue
            ix = idx[n, 0, a]
            for b in range(width):
                jy = idx[n, 1, b]
                wxy = wx * gm[n, 1, b] * quad_y[jy]
                if wxy == 0.0:
                    continue
                for c in range(width):
                    jz = idx[n, 2, c]
                    w = wxy * gm[n, 2, c]
                    s0 += vel[0, ix, jy, jz] * w
                    s1 += vel[1, ix, jy, jz] * w
                    s2 += vel[2, ix, jy, jz] * w
        out[n, 0] = s0 * dvol
        out[n, 1] = s1 * dvol
        out[n, 2] = s2 * dvol


@nb.njit(parallel=True, cache=True)
def interpolate_velocity_gradient(vel, idx, gm, gd, dgd, quad_y, dvol, half, out_v, out_g):
    """out_v[n, i] = int u_i Delta_n dV;  out_g[n, i, m] = int (d_m u_i) Delta'_n dV."""
    width = 2 * half + 1
    for n in nb.prange(idx.shape[0]):
        v = np.zeros(3)
        g = np.zeros((3, 3))
        for a in range(width):
            mx = gm[n, 0, a]
            ex = gd[n, 0, a]
            dx = dgd[n, 0, a]
            if mx == 0.0 and ex == 0.0:
                continue
            ix = idx[n, 0, a]
            for b in range(width):
                jy = idx[n, 1, b]
                q = quad_y[jy]
                if q == 0.0:
                    continue
                mxy = mx * gm[n, 1, b] * q
                t0 = dx * gd[n, 1, b] * q
                t1 = ex * dgd[n, 1, b] * q
                t2 = ex * gd[n, 1, b] * q
                for c in range(width):
                    jz = idx[n, 2, c]
                    wm = mxy * gm[n, 2, c]
                    ez = gd[n, 2, c]
                    w0 = t0 * ez
                    w1 = t1 * ez
                    w2 = t2 * dgd[n, 2, c]
                    for comp in range(3):
                        u = vel[comp, ix, jy, jz]
                        v[comp] += u * wm
                        g[comp, 0] -= u * w0
                        g[comp, 1] -= u * w1
                        g[comp, 2] -= u * w2
        for comp in range(3):
            out_v[n, comp] = v[comp] * dvol
            for m in range(3):
                out_g[n, comp, m] = g[comp, m] * dvol
