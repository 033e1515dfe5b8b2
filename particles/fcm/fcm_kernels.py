"""FCM grid operators (Numba): Gaussian envelopes, spreading and interpolation.

Envelopes (docs/physics.md section 2), separable Gaussians truncated at |x_d - Y_d| <= R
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
that crosses a wall is truncated at it; for such an envelope the Euler-Maclaurin end
term, built from du/dy on the wall, is added (:func:`wall_quadrature_correction`).

Vectorised z rows: the z factors are stored padded with zeros to a multiple of 8 nodes
(``gm.shape[2] >= 2 half + 1``), and a stencil whose padded z row lies inside the grid (no
periodic wrap) is visited as one contiguous row of that length, indexed with unsigned
integers (no negative-index wraparound in the address, so LLVM can vectorise the row with
run-time alias checks; signed indices left every kernel scalar). The padded nodes add
exact zeros. The other stencils take the scalar path through their wrapped indices.

Parallelism: the weights and the interpolation loop over particles (prange, read-only
on the grid). Spreading loops over x planes of the grid (prange): each thread writes
only its own plane and visits the particles whose stencil covers it (a counting sort by
x cell, and by y within a cell), so there is no write race and no per-thread copy of
the grid.
"""

from __future__ import annotations

import numba as nb
import numpy as np

SQRT_PI = np.sqrt(np.pi)
MONOPOLE_WIDTH = 1.0 / SQRT_PI                  # s / a
DIPOLE_WIDTH = 1.0 / (6.0 * SQRT_PI) ** (1.0 / 3.0)  # s' / a



def grid_setup(radii, grid_spacing, support):
    """(grid spacing, padding = largest envelope truncation radius support * s_max) of the Stokes grid
    for particles of ``radii`` (grid spacing None: a/3 of the smallest), units of a."""
    if grid_spacing is None:
        grid_spacing = radii.min() / 3.0 if radii.size else 1.0 / 3.0
    rmax = float(support * (radii * MONOPOLE_WIDTH).max()) if radii.size else 0.0
    return grid_spacing, rmax


@nb.njit(cache=True, inline="always")
def _gaussian_nodes(out, dc, h, s2, half):
    """out[w] = exp(-x_w^2 / (2 s2)) at x_w = dc + (w - half) h, w = 0 .. 2 half.

    Four exponentials instead of 2 half + 1: going out from the centre node, the ratio of
    neighbours is exp(-(2 x h + h^2) / (2 s2)) and itself changes by exp(-h^2 / s2) per node
    (a few units in the last place after half steps).
    """
    q = np.exp(-h * h / s2)
    e = np.exp(-0.5 * dc * dc / s2)
    out[half] = e
    ratio = np.exp(-(2.0 * dc * h + h * h) / (2.0 * s2))
    g = e
    for w in range(half + 1, 2 * half + 1):
        g *= ratio
        out[w] = g
        ratio *= q
    ratio = np.exp((2.0 * dc * h - h * h) / (2.0 * s2))
    g = e
    for w in range(half - 1, -1, -1):
        g *= ratio
        out[w] = g
        ratio *= q


@nb.njit(parallel=True, cache=True)
def envelope_weights(pos, sig_m, sig_d, radius, spacing, nodes, half, idx, gm, gd, dgd, cells, dipoles=True):
    """1-D envelope factors on each particle's stencil of 2 half + 1 nodes per direction.

    idx[n, d, w]: grid index (periodically wrapped) of stencil node w in direction d;
    gm, gd: monopole and dipole Gaussians; dgd: d/dx_d of the dipole Gaussian; all zero
    beyond the truncation radius, each normalised on the grid (sum h gm = sum h gd = 1,
    -sum h (x - Y) dgd = 1). cells[n]: the x index of the node nearest particle n.
    ``dipoles=False``: gd and dgd are left as they were (a solve that spreads monopoles and
    interpolates V only does not read them).
    """
    n_part = pos.shape[0]
    width = 2 * half + 1
    for n in nb.prange(n_part):
        sm2 = sig_m[n] * sig_m[n]
        sd2 = sig_d[n] * sig_d[n]
        r = radius[n]
        for d in range(3):
            h = spacing[d]
            c = int(np.floor(pos[n, d] / h + 0.5))
            if d == 0:
                cells[n] = c % nodes[0]
            dc = c * h - pos[n, d]
            _gaussian_nodes(gm[n, d], dc, h, sm2, half)
            sum_m = 0.0
            nd = nodes[d]
            j = (c - half) % nd            # one integer modulo per direction, not one per node
            for w in range(width):
                idx[n, d, w] = j
                j += 1
                if j == nd:
                    j = 0
                if abs(dc + (w - half) * h) > r:
                    gm[n, d, w] = 0.0
                else:
                    sum_m += gm[n, d, w]
            # discrete normalisation: unit mass of both envelopes, unit first moment of the
            # derivative (the spread force and force dipole are exactly F and G)
            fm = 1.0 / (h * sum_m)
            for w in range(width):
                gm[n, d, w] *= fm
            if not dipoles:
                continue
            _gaussian_nodes(gd[n, d], dc, h, sd2, half)
            sum_d = 0.0
            moment = 0.0
            for w in range(width):
                dist = dc + (w - half) * h
                if abs(dist) > r:
                    gd[n, d, w] = 0.0
                    dgd[n, d, w] = 0.0
                else:
                    e = gd[n, d, w]
                    dgd[n, d, w] = -dist / sd2 * e
                    sum_d += e
                    moment -= dist * dgd[n, d, w]
            fd = 1.0 / (h * sum_d)
            f1 = 1.0 / (h * moment)
            for w in range(width):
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


@nb.njit(cache=True)
def sort_by_cell_and_y(cells, idx, half, nyp, ncell, order, start):
    """:func:`sort_by_cell` with the particles of each cell sorted by the y node nearest their
    centre (idx[n, 1, half], ties in index order), so that spreading visits a plane's rows in order."""
    n_part = cells.shape[0]
    bounds = np.zeros(ncell * nyp + 1, np.int64)
    key = np.empty(n_part, np.int64)
    for n in range(n_part):
        key[n] = cells[n] * nyp + idx[n, 1, half]
        bounds[key[n] + 1] += 1
    for b in range(ncell * nyp):
        bounds[b + 1] += bounds[b]
    for c in range(ncell + 1):
        start[c] = bounds[c * nyp]
    for n in range(n_part):
        order[bounds[key[n]]] = n
        bounds[key[n]] += 1


@nb.njit(cache=True)
def sort_for_locality(idx, half, block, nodes, order):
    """Visiting order for interpolation: particles by block of ``block`` nodes in x, then in y,
    then by z node (of the node nearest the centre), ties in index order; the order of
    ``np.lexsort((z, y // block, x // block))``, by a counting sort."""
    nyb = (nodes[1] + block - 1) // block
    nz = nodes[2]
    nbin = ((nodes[0] + block - 1) // block) * nyb * nz
    count = np.zeros(nbin + 1, np.int64)
    key = np.empty(idx.shape[0], np.int64)
    for n in range(idx.shape[0]):
        key[n] = ((idx[n, 0, half] // block) * nyb + idx[n, 1, half] // block) * nz + idx[n, 2, half]
        count[key[n] + 1] += 1
    for b in range(nbin):
        count[b + 1] += count[b]
    for n in range(idx.shape[0]):
        order[count[key[n]]] = n
        count[key[n]] += 1


U64 = nb.uint64


def padded_width(width: int) -> int:
    """Length of the stored z rows of a stencil of ``width`` nodes: the next multiple of 8."""
    return -(-width // 8) * 8


@nb.njit(cache=True, inline="always")
def _z_first(z0, width, padw, nz):
    """How a stencil's z row starting at node z0 lies in the grid: ``padw`` if its padded row is
    contiguous; else, if the row wraps the periodic z faces once (width <= nz), the number of its
    nodes before the wrap (the rest start at node 0); else -1 (scalar path through the indices)."""
    if z0 + padw <= nz:
        return padw
    if width <= nz:
        return min(nz - z0, width)
    return -1


@nb.njit(cache=True, inline="always")
def _z_start(idx, n, length, nz):
    """First z index of particle n's stencil if ``length`` nodes from it lie inside the grid
    (a contiguous row, no wrap), else -1."""
    z0 = idx[n, 2, 0]
    return z0 if z0 + length <= nz else -1


@nb.njit(parallel=True, cache=True)
def spread_monopoles(force, order, start, idx, gm, forces, half, overwrite=False):
    """force[:, x, y, z] += sum_n F_n Delta_n(x, y, z)  (``overwrite``: force = the sum).

    Each thread owns x planes (zeroed first with ``overwrite``, while they are its own) and
    adds the particles of the 2 half + 1 x cells that reach its plane, in ``order``: with
    the particles of a cell sorted by y, the rows of the plane are visited in order.
    """
    nx, nz = force.shape[1], force.shape[3]
    width = 2 * half + 1
    padw = gm.shape[2]
    for i in nb.prange(nx):
        if overwrite:
            force[:, i] = 0.0
        for w in range(width):
            cell = (i + half - w) % nx
            for p in range(start[cell], start[cell + 1]):
                n = order[p]
                wx = gm[n, 0, w]
                if wx == 0.0:
                    continue
                z0 = _z_start(idx, n, padw, nz)
                zm = gm[n, 2]
                for b in range(width):
                    wy = gm[n, 1, b] * wx
                    if wy == 0.0:
                        continue
                    jy = idx[n, 1, b]
                    a0 = forces[n, 0] * wy
                    a1 = forces[n, 1] * wy
                    a2 = forces[n, 2] * wy
                    r0 = force[0, i, jy]
                    r1 = force[1, i, jy]
                    r2 = force[2, i, jy]
                    if z0 >= 0:
                        for c in range(padw):
                            u = U64(z0 + c)
                            wz = zm[U64(c)]
                            r0[u] += a0 * wz
                            r1[u] += a1 * wz
                            r2[u] += a2 * wz
                    else:
                        # wrapped rows (7 % of the stencils on the paper's grid): splitting them into two
                        # vector loops, as interpolation does, was not faster here
                        for c in range(width):
                            wz = zm[c]
                            jz = idx[n, 2, c]
                            r0[jz] += a0 * wz
                            r1[jz] += a1 * wz
                            r2[jz] += a2 * wz


@nb.njit(parallel=True, cache=True)
def spread_multipoles(force, order, start, idx, gm, gd, dgd, forces, dipoles, half, overwrite=False):
    """force[:, x] += sum_n F_n Delta_n(x) + G_n . grad Delta'_n(x)  (f_i += G_ij d_j Delta';
    ``overwrite``: force = the sum).

    Separable: along a z row of the stencil the contribution of component i is
    alpha_i gm_z + beta_i gd_z + gamma_i dgd_z with
    alpha_i = F_i gm_x gm_y, beta_i = G_i0 dgd_x gd_y + G_i1 gd_x dgd_y, gamma_i = G_i2 gd_x gd_y.
    Planes and order as in :func:`spread_monopoles`.
    """
    nx, nz = force.shape[1], force.shape[3]
    width = 2 * half + 1
    padw = gm.shape[2]
    for i in nb.prange(nx):
        if overwrite:
            force[:, i] = 0.0
        for w in range(width):
            cell = (i + half - w) % nx
            for p in range(start[cell], start[cell + 1]):
                n = order[p]
                mx = gm[n, 0, w]
                ex = gd[n, 0, w]
                dx = dgd[n, 0, w]
                if mx == 0.0 and ex == 0.0:
                    continue
                z0 = _z_start(idx, n, padw, nz)
                for b in range(width):
                    my = gm[n, 1, b] * mx
                    e_dy = dx * gd[n, 1, b]
                    dy_e = ex * dgd[n, 1, b]
                    ee = ex * gd[n, 1, b]
                    if my == 0.0 and ee == 0.0 and dy_e == 0.0:
                        continue
                    jy = idx[n, 1, b]
                    al0 = forces[n, 0] * my
                    al1 = forces[n, 1] * my
                    al2 = forces[n, 2] * my
                    be0 = dipoles[n, 0, 0] * e_dy + dipoles[n, 0, 1] * dy_e
                    be1 = dipoles[n, 1, 0] * e_dy + dipoles[n, 1, 1] * dy_e
                    be2 = dipoles[n, 2, 0] * e_dy + dipoles[n, 2, 1] * dy_e
                    ga0 = dipoles[n, 0, 2] * ee
                    ga1 = dipoles[n, 1, 2] * ee
                    ga2 = dipoles[n, 2, 2] * ee
                    r0 = force[0, i, jy]
                    r1 = force[1, i, jy]
                    r2 = force[2, i, jy]
                    zm = gm[n, 2]
                    ze = gd[n, 2]
                    zd = dgd[n, 2]
                    if z0 >= 0:
                        # one store stream per loop: few enough run-time alias checks to vectorise
                        for c in range(padw):
                            k = U64(c)
                            r0[U64(z0 + c)] += al0 * zm[k] + be0 * ze[k] + ga0 * zd[k]
                        for c in range(padw):
                            k = U64(c)
                            r1[U64(z0 + c)] += al1 * zm[k] + be1 * ze[k] + ga1 * zd[k]
                        for c in range(padw):
                            k = U64(c)
                            r2[U64(z0 + c)] += al2 * zm[k] + be2 * ze[k] + ga2 * zd[k]
                    else:
                        for c in range(width):
                            jz = idx[n, 2, c]
                            r0[jz] += al0 * zm[c] + be0 * ze[c] + ga0 * zd[c]
                            r1[jz] += al1 * zm[c] + be1 * ze[c] + ga1 * zd[c]
                            r2[jz] += al2 * zm[c] + be2 * ze[c] + ga2 * zd[c]


@nb.njit(parallel=True, cache=True, fastmath={"contract", "reassoc"})
def interpolate_velocity(vel, order, idx, gm, quad_y, dvol, half, out):
    """out[n, i] = int u_i Delta_n dV over the fluid (quad_y: weights in y, zero outside the fluid).

    Particles are visited in ``order`` (a spatial sort, so that neighbouring stencils share
    cache lines: in random order the gathers run at memory latency). fastmath "contract" and
    "reassoc" only (fused multiply-adds, and the z-row sums reassociated into vector lanes; no
    assumptions about NaN, infinities or signed zeros): the summation order is fixed by the
    compiled code, so the result is the same for any thread count and from run to run.
    """
    width = 2 * half + 1
    padw = gm.shape[2]
    nz = vel.shape[3]
    for p in nb.prange(idx.shape[0]):
        n = order[p]
        z0 = idx[n, 2, 0]
        first = _z_first(z0, width, padw, nz)
        zm = gm[n, 2]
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
                r0 = vel[0, ix, jy]
                r1 = vel[1, ix, jy]
                r2 = vel[2, ix, jy]
                t0 = 0.0
                t1 = 0.0
                t2 = 0.0
                if first >= 0:
                    for c in range(first):
                        u = U64(z0 + c)
                        wz = zm[U64(c)]
                        t0 += r0[u] * wz
                        t1 += r1[u] * wz
                        t2 += r2[u] * wz
                    if first < padw:
                        for c in range(width - first):
                            u = U64(c)
                            wz = zm[U64(first + c)]
                            t0 += r0[u] * wz
                            t1 += r1[u] * wz
                            t2 += r2[u] * wz
                else:
                    for c in range(width):
                        jz = idx[n, 2, c]
                        wz = zm[c]
                        t0 += r0[jz] * wz
                        t1 += r1[jz] * wz
                        t2 += r2[jz] * wz
                s0 += wxy * t0
                s1 += wxy * t1
                s2 += wxy * t2
        out[n, 0] = s0 * dvol
        out[n, 1] = s1 * dvol
        out[n, 2] = s2 * dvol


@nb.njit(parallel=True, cache=True, fastmath={"contract", "reassoc"})
def interpolate_velocity_gradient(vel, order, idx, gm, gd, dgd, quad_y, dvol, half, out_v, out_g):
    """out_v[n, i] = int u_i Delta_n dV;  out_g[n, i, m] = int (d_m u_i) Delta'_n dV.

    Separable contraction: each z row of u is reduced against gm_z, gd_z and dgd_z, then
    the rows are weighted by the x and y factors of the four integrands. Particles are
    visited in ``order``, the same fastmath flags as :func:`interpolate_velocity` (whose V
    it reproduces to round-off).
    """
    width = 2 * half + 1
    padw = gm.shape[2]
    nz = vel.shape[3]
    for p in nb.prange(idx.shape[0]):
        n = order[p]
        z0 = idx[n, 2, 0]
        first = _z_first(z0, width, padw, nz)
        acc = np.zeros((3, 4))       # [component, (monopole, d_x, d_y, d_z)]
        zm = gm[n, 2]
        ze = gd[n, 2]
        zd = dgd[n, 2]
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
                my = mx * gm[n, 1, b] * q
                e_dy = dx * gd[n, 1, b] * q
                dy_e = ex * dgd[n, 1, b] * q
                ee = ex * gd[n, 1, b] * q
                for comp in range(3):
                    row = vel[comp, ix, jy]
                    tm = 0.0
                    te = 0.0
                    td = 0.0
                    if first >= 0:
                        for c in range(first):
                            u = row[U64(z0 + c)]
                            k = U64(c)
                            tm += u * zm[k]
                            te += u * ze[k]
                            td += u * zd[k]
                        if first < padw:
                            for c in range(width - first):
                                u = row[U64(c)]
                                k = U64(first + c)
                                tm += u * zm[k]
                                te += u * ze[k]
                                td += u * zd[k]
                    else:
                        for c in range(width):
                            u = row[idx[n, 2, c]]
                            tm += u * zm[c]
                            te += u * ze[c]
                            td += u * zd[c]
                    acc[comp, 0] += my * tm
                    acc[comp, 1] += e_dy * te
                    acc[comp, 2] += dy_e * te
                    acc[comp, 3] += ee * td
        for comp in range(3):
            out_v[n, comp] = acc[comp, 0] * dvol
            for m in range(3):
                out_g[n, comp, m] = -acc[comp, m + 1] * dvol


@nb.njit(parallel=True, cache=True)
def wall_quadrature_correction(wall_gradient, idx, gm, gd, dgd, ny, dy, darea, half, gradient, out_v, out_g):
    """Euler-Maclaurin end terms of the y quadrature for envelopes that reach a wall.

    With u = 0 on the walls, the fluid-node sum of g(y) = int int u Delta dx dz is the
    trapezoidal rule, whose leading error is (dy^2/12)[g'(H) - g'(0)], and
    g'(wall) = int int (du/dy) Delta dx dz on the wall. Adding (dy^2/12)[g'(0) - g'(H)]
    makes the interpolation of a wall-crossing envelope fourth-order accurate (as its
    spreading already is spectrally), for V and, with ``gradient``, for
    Gamma_im = -int u_i d_m Delta'. ``wall_gradient`` (2, 3, nx, nz): du/dy on y = 0, H.
    Without ``gradient`` gd and dgd are not read.
    """
    width = 2 * half + 1
    c12 = dy * dy / 12.0 * darea
    for n in nb.prange(idx.shape[0]):
        for wall in range(2):
            node = 0 if wall == 0 else ny - 1
            sign = 1.0 if wall == 0 else -1.0
            w = -1
            for b in range(width):
                if idx[n, 1, b] == node and (gm[n, 1, b] != 0.0 or (gradient and gd[n, 1, b] != 0.0)):
                    w = b
            if w < 0:
                continue
            my = gm[n, 1, w]
            ey = gd[n, 1, w]
            dy_ = dgd[n, 1, w]
            for comp in range(3):
                sv = 0.0
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                for a in range(width):
                    ix = idx[n, 0, a]
                    mx = gm[n, 0, a]
                    ex = gd[n, 0, a] if gradient else 0.0
                    dx = dgd[n, 0, a] if gradient else 0.0
                    if mx == 0.0 and ex == 0.0:
                        continue
                    for c in range(width):
                        t = wall_gradient[wall, comp, ix, idx[n, 2, c]]
                        sv += t * mx * gm[n, 2, c]
                        if gradient:
                            s0 += t * dx * gd[n, 2, c]
                            s1 += t * ex * gd[n, 2, c]
                            s2 += t * ex * dgd[n, 2, c]
                out_v[n, comp] += sign * c12 * sv * my
                if gradient:
                    out_g[n, comp, 0] -= sign * c12 * s0 * ey
                    out_g[n, comp, 1] -= sign * c12 * s1 * dy_
                    out_g[n, comp, 2] -= sign * c12 * s2 * ey
