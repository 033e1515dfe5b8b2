"""Spectral Stokes solver for a body-force field in a walled channel or a triply periodic box.

    grad p - mu lap u = f,   div u = 0,   u = 0 at y = 0 and y = H (walls) or periodic in y.

Method (docs/fcm_core.md section 2): the force lives on a uniform grid. With walls the
grid in y is the channel [0, H] plus a padding layer outside it, and the whole grid is
treated as periodic with period Lyp = nyp dy > H + (envelope support). Step 1 is the
triply periodic Stokes solution u_p (FFT, exact Green's function (I - k k / k^2)/(mu k^2)).
Step 2 adds, for every wavevector (kx, kz) of the walls, the homogeneous Stokes solution
that cancels u_p on y = 0 and y = H, written in closed form with the v-eta variables of
Kim, Moin & Moser (docs/physics.md section 8):

    v   = (A + B y) e^{-k y} + (C + D (H - y)) e^{-k (H - y)},     eta = P e^{-k y} + Q e^{-k (H - y)}
    u_x = (i kx Dv - i kz eta) / k^2,   u_z = (i kz Dv + i kx eta) / k^2,   u_y = v.

The mean mode kx = kz = 0 is integrated exactly: the grid-mean force is a quadratic,
the uniform driving force a Poiseuille profile, and a linear profile restores no slip.
Force that the periodic extension places outside [0, H] produces, inside the channel,
a homogeneous Stokes flow that step 2 removes exactly, so spreading an envelope that
crosses the wall is equivalent to truncating it at the wall, while the grid force stays
smooth (spectral accuracy is kept).
"""

from __future__ import annotations

import contextlib
import os
import time

import numba as nb
import numpy as np
import pyfftw

from .box import Box
from .planning import isolated_wisdom

__all__ = ["StokesGrid", "StokesSolver", "smooth_size"]


#: Grids with fewer nodes than this run their FFTs on one thread.
SMALL_GRID = 1 << 17
#: e^{-k y} below which the wall correction of a mode is not added at a node.
NEGLIGIBLE_DECAY = 1e-18


def fft_threads(grid, threads: int) -> int:
    """FFTW threads of a solver on ``grid`` with ``threads`` threads: FFTW threads only pay
    on large grids (thread start-up dominates small transforms)."""
    return int(threads) if grid.points >= SMALL_GRID else 1


def smooth_size(n: int) -> int:
    """Smallest integer >= n whose prime factors are 2, 3, 5 and 7 (fast FFT sizes)."""
    n = max(int(n), 1)
    while True:
        m = n
        for p in (2, 3, 5, 7):
            while m % p == 0:
                m //= p
        if m == 1:
            return n
        n += 1


class StokesGrid:
    """Uniform grid of a box: nodes x_i = i dx, y_j = j dy, z_k = k dz.

    With walls, j = 0 .. ny-1 (ny = n + 1) are the fluid nodes from y = 0 to y = H, and
    j = ny .. nyp-1 the padding nodes (they stand for y > H and, wrapped, for y < 0).
    ``quad_y`` is the quadrature weight in y: 1 on the fluid nodes, 0 in the padding
    (the velocity vanishes on the wall nodes, so this is the trapezoidal rule on [0, H]);
    multiplied by dx dy dz it integrates over the fluid.
    """

    def __init__(self, box: Box, grid_spacing: float, pad: float = 0.0):
        if grid_spacing <= 0:
            raise ValueError("grid_spacing must be positive")
        self.box = box
        self.nx = smooth_size(int(np.ceil(box.L_x / grid_spacing - 1e-9)))
        self.nz = smooth_size(int(np.ceil(box.L_z / grid_spacing - 1e-9)))
        self.dx = box.L_x / self.nx
        self.dz = box.L_z / self.nz
        if box.walls:
            n = int(np.ceil(box.H_y / grid_spacing - 1e-9))
            self.dy = box.H_y / n
            self.ny = n + 1
            pad_points = int(np.ceil(pad / self.dy - 1e-9))
            self.nyp = smooth_size(self.ny + pad_points)
            q = (np.arange(self.nyp) < self.ny).astype(np.float64)
        else:
            self.nyp = self.ny = smooth_size(int(np.ceil(box.H_y / grid_spacing - 1e-9)))
            self.dy = box.H_y / self.ny
            q = np.ones(self.nyp)
        self.quad_y = q
        self.spacing = np.array([self.dx, self.dy, self.dz])
        self.shape = (self.nx, self.nyp, self.nz)
        self.cell_volume = self.dx * self.dy * self.dz

    @property
    def points(self) -> int:
        return self.nx * self.nyp * self.nz

    def coordinates(self):
        """Node coordinates (x, y, z) of the fluid part of the grid."""
        return (np.arange(self.nx) * self.dx, np.arange(self.ny) * self.dy,
                np.arange(self.nz) * self.dz)


# ----------------------------------------------------------------------------- kernels


@nb.njit(cache=True, inline="always")
def _green_row(f, i, j, a, b, kz, mz, c0):
    """Row (i, j) of the modes f (real view: re, im of mode m at 2m, 2m + 1) <- c0 (I - k k / k^2) f / k^2
    (c0 = scale / mu) for m < mz; zero beyond (the Nyquist kz) and at k = 0."""
    ab2 = a * a + b * b
    m0 = 0
    if ab2 == 0.0:
        m0 = 1
        for c in range(3):
            f[c, i, j, 0] = 0.0
            f[c, i, j, 1] = 0.0
    r0 = f[0, i, j]
    r1 = f[1, i, j]
    r2 = f[2, i, j]
    for m in range(m0, mz):
        g = kz[m]
        inv = 1.0 / (ab2 + g * g)
        s = c0 * inv
        for part in range(2):
            q = 2 * m + part
            f0 = r0[q]
            f1 = r1[q]
            f2 = r2[q]
            kf = (a * f0 + b * f1 + g * f2) * inv
            r0[q] = s * (f0 - a * kf)
            r1[q] = s * (f1 - b * kf)
            r2[q] = s * (f2 - g * kf)
    for q in range(2 * mz, r0.shape[0]):
        r0[q] = 0.0
        r1[q] = 0.0
        r2[q] = 0.0


@nb.njit(parallel=True, cache=True, fastmath=False)
def _apply_periodic_green(fk, kx, ky, kz, scale, mu):
    """fk <- scale (I - k k / k^2) fk / (mu k^2); the k = 0 and Nyquist modes are zeroed.

    ``fk``: the modes as real numbers (``complex_modes.view(np.float64)``: re, im of kz_m at
    2m, 2m + 1). NaN wavenumbers mark Nyquist modes (in z only the last, see
    :func:`_wavenumbers`); one division per mode.
    """
    nx, nyp, nzr = fk.shape[1], fk.shape[2], fk.shape[3] // 2
    mz = nzr - 1 if kz[nzr - 1] != kz[nzr - 1] else nzr
    c0 = scale / mu
    for i in nb.prange(nx):
        a = kx[i]
        for j in range(nyp):
            b = ky[j]
            if a != a or b != b:
                fk[:, i, j, :] = 0.0
            else:
                _green_row(fk, i, j, a, b, kz, mz, c0)


@nb.njit(parallel=True, cache=True, fastmath=False)
def _apply_green_wall_derivative(fk, kx, ky, kz, scale, mu, iky_top, dwall):
    """:func:`_apply_periodic_green`, and in the same pass the wall-normal derivative of the
    periodic solution on both walls for every (kx, kz): dwall[0, c, i, m] = sum_j i ky_j fk,
    dwall[1, c, i, m] = sum_j i ky_j e^{i ky_j H} fk (``iky_top`` = i ky e^{i ky H}).
    ``fk`` and ``dwall`` as real views (re, im at 2m, 2m + 1)."""
    nx, nyp, nzr = fk.shape[1], fk.shape[2], fk.shape[3] // 2
    mz = nzr - 1 if kz[nzr - 1] != kz[nzr - 1] else nzr
    c0 = scale / mu
    for i in nb.prange(nx):
        a = kx[i]
        # real sums over j of ky_j f, Re(i ky_j e^{i ky_j H}) f and Im(...) f, per component
        sums = np.zeros((3, 3, 2 * nzr))
        for j in range(nyp):
            b = ky[j]
            if a != a or b != b:
                fk[:, i, j, :] = 0.0
                continue
            _green_row(fk, i, j, a, b, kz, mz, c0)
            tr = iky_top[j].real
            ti = iky_top[j].imag
            for c in range(3):
                row = fk[c, i, j]
                s_b = sums[c, 0]
                s_r = sums[c, 1]
                s_i = sums[c, 2]
                for q in range(2 * nzr):
                    s_b[q] += b * row[q]
                    s_r[q] += tr * row[q]
                    s_i[q] += ti * row[q]
        for c in range(3):
            s_b = sums[c, 0]
            s_r = sums[c, 1]
            s_i = sums[c, 2]
            for m in range(nzr):
                dwall[0, c, i, 2 * m] = -s_b[2 * m + 1]
                dwall[0, c, i, 2 * m + 1] = s_b[2 * m]
                dwall[1, c, i, 2 * m] = s_r[2 * m] - s_i[2 * m + 1]
                dwall[1, c, i, 2 * m + 1] = s_r[2 * m + 1] + s_i[2 * m]


@nb.njit(parallel=True, cache=True, fastmath=False)
def _add_wall_correction(gk, gkf, kx, kz, minv, ny, dy, height, dwall):
    """Add to the mixed (kx, y, kz) field the homogeneous Stokes flow cancelling it on the walls.

    gk[c, i, j, m] is the coefficient of exp(i kx x + i kz z) at y = j dy (``gkf``: the same
    array as real numbers, re and im at 2m, 2m + 1); the wall nodes are j = 0 and j = ny - 1.
    ``minv[i, m]`` is the inverse of the 4 x 4 system for (A, B, C, D) of the v basis; NaN
    wavenumbers mark Nyquist modes, which are zeroed. Per mode the flow is written as
    u_c = (p_c + q_c y) e^{-k y} + (r_c + s_c (H - y)) e^{-k (H - y)} (u_x, u_z of the v-eta
    form expanded), so the node loop is four multiply-adds per component and part. Nodes where
    both exponentials are below NEGLIGIBLE_DECAY (1e-18) get nothing: the term would be below
    1e-18 H of the mode's wall coefficients, far under the round-off of the field (on the
    paper's grid two thirds of the (mode, node) pairs).

    Long because: one parallel loop over kx whose thread computes a row's
    per-mode coefficients (``lin``, ``decay``: small work arrays it keeps in cache) and then adds
    them to that row's nodes. Split into two kernels, the coefficients of all rows would be held
    in memory between two parallel passes; split into helper functions, the helpers would return
    the arrays that are now filled in place (an allocation per row and mode).
    """
    nx, nyp, nzr = gk.shape[1], gk.shape[2], gk.shape[3]
    top = ny - 1
    for i in nb.prange(nx):
        a = kx[i]
        # per mode and component: real and imaginary parts of p, q, r, s
        lin = np.zeros((3, 8, nzr))
        decay = np.zeros((ny, nzr))
        for m in range(nzr):
            b = kz[m]
            if a != a or b != b:
                gk[:, i, :, m] = 0.0
                for c in range(3):
                    dwall[0, c, i, m] = 0.0
                    dwall[1, c, i, m] = 0.0
                decay[:, m] = 1.0
                continue
            k2 = a * a + b * b
            decay[:, m] = 1.0
            if k2 == 0.0:
                continue
            k = np.sqrt(k2)
            e = np.exp(-k * height)
            u0 = gk[0, i, 0, m]
            w0 = gk[2, i, 0, m]
            uh = gk[0, i, top, m]
            wh = gk[2, i, top, m]
            # targets: minus the periodic solution's v, Dv = -i(kx u + kz w), eta = i(kz u - kx w)
            r0 = -gk[1, i, 0, m]
            r1 = 1j * (a * u0 + b * w0)
            r2 = -gk[1, i, top, m]
            r3 = 1j * (a * uh + b * wh)
            mi = minv[i, m]
            ca = mi[0, 0] * r0 + mi[0, 1] * r1 + mi[0, 2] * r2 + mi[0, 3] * r3
            cb = mi[1, 0] * r0 + mi[1, 1] * r1 + mi[1, 2] * r2 + mi[1, 3] * r3
            cc = mi[2, 0] * r0 + mi[2, 1] * r1 + mi[2, 2] * r2 + mi[2, 3] * r3
            cd = mi[3, 0] * r0 + mi[3, 1] * r1 + mi[3, 2] * r2 + mi[3, 3] * r3
            eta0 = -1j * (b * u0 - a * w0)
            etah = -1j * (b * uh - a * wh)
            den = 1.0 - e * e
            cp = (eta0 - e * etah) / den
            cq = (etah - e * eta0) / den
            # d/dy on the walls: D2v = [-2kB + k^2 (A + B y)] e1 + [-2kD + k^2 (C + D zeta)] e2,
            # D eta = -k P e1 + k Q e2; u_x' = (i kx D2v - i kz D eta)/k^2, u_z' likewise, u_y' = Dv
            for wall in range(2):
                y = 0.0 if wall == 0 else height
                e1 = 1.0 if wall == 0 else e
                e2 = e if wall == 0 else 1.0
                zeta = height - y
                dv = (cb - k * (ca + cb * y)) * e1 + (-cd + k * (cc + cd * zeta)) * e2
                d2v = (-2.0 * k * cb + k2 * (ca + cb * y)) * e1 + (-2.0 * k * cd + k2 * (cc + cd * zeta)) * e2
                deta = -k * cp * e1 + k * cq * e2
                dwall[wall, 0, i, m] += (1j * a * d2v - 1j * b * deta) / k2
                dwall[wall, 1, i, m] += dv
                dwall[wall, 2, i, m] += (1j * b * d2v + 1j * a * deta) / k2
            # v = (A + B y) e1 + (C + D zeta) e2, Dv = (B - kA - kB y) e1 + (kC - D + kD zeta) e2,
            # eta = P e1 + Q e2; u_x = i (kx Dv - kz eta) / k^2, u_z = i (kz Dv + kx eta) / k^2
            ia = 1j * a / k2
            ib = 1j * b / k2
            dv1 = cb - k * ca          # Dv: e1 constant, e1 slope -k B; e2 constant, e2 slope k D
            dv2 = k * cc - cd
            coef = ((ia * dv1 - ib * cp, -ia * k * cb, ia * dv2 - ib * cq, ia * k * cd),
                    (ca, cb, cc, cd),
                    (ib * dv1 + ia * cp, -ib * k * cb, ib * dv2 + ia * cq, ib * k * cd))
            for c in range(3):
                for t in range(4):
                    lin[c, 2 * t, m] = coef[c][t].real
                    lin[c, 2 * t + 1, m] = coef[c][t].imag
            step = np.exp(-k * dy)
            for j in range(1, ny):
                decay[j, m] = decay[j - 1, m] * step
        mz = nzr - 1 if kz[nzr - 1] != kz[nzr - 1] else nzr
        for j in range(ny):
            y = j * dy
            zeta = height - y
            e1 = decay[j]              # exp(-k y)
            e2 = decay[top - j]        # exp(-k (H - y))
            # k grows with m: beyond the first modes both exponentials are below NEGLIGIBLE_DECAY
            near = decay[min(j, top - j)]
            mlim = mz
            while mlim > 0 and near[mlim - 1] <= NEGLIGIBLE_DECAY:
                mlim -= 1
            for c in range(3):
                lc = lin[c]
                row = gkf[c, i, j]
                for m in range(mlim):
                    row[2 * m] += (lc[0, m] + lc[2, m] * y) * e1[m] + (lc[4, m] + lc[6, m] * zeta) * e2[m]
                    row[2 * m + 1] += (lc[1, m] + lc[3, m] * y) * e1[m] + (lc[5, m] + lc[7, m] * zeta) * e2[m]


# ----------------------------------------------------------------------------- solver


def _wavenumbers(n: int, length: float, real: bool = False) -> np.ndarray:
    """Angular wavenumbers of an FFT axis; NaN marks the Nyquist mode of an even n."""
    if real:
        k = np.arange(n // 2 + 1, dtype=np.float64)
    else:
        k = np.fft.fftfreq(n, d=1.0 / n)
    k = k * (2.0 * np.pi / length)
    if n % 2 == 0:
        if real:
            k[-1] = np.nan
        else:
            k[n // 2] = np.nan
    return k


def _wall_system_inverse(kx: np.ndarray, kz: np.ndarray, height: float) -> np.ndarray:
    """Inverse of the 4 x 4 boundary system (v, Dv at y = 0 and y = H) for every (kx, kz)."""
    kk = np.sqrt(np.nan_to_num(kx)[:, None] ** 2 + np.nan_to_num(kz)[None, :] ** 2)
    k = np.where(kk > 0, kk, 1.0)
    e = np.exp(-k * height)
    m = np.zeros(k.shape + (4, 4))
    m[..., 0, 0] = 1.0
    m[..., 0, 2] = e
    m[..., 0, 3] = height * e
    m[..., 1, 0] = -k
    m[..., 1, 1] = 1.0
    m[..., 1, 2] = k * e
    m[..., 1, 3] = (k * height - 1.0) * e
    m[..., 2, 0] = e
    m[..., 2, 1] = height * e
    m[..., 2, 2] = 1.0
    m[..., 3, 0] = -k * e
    m[..., 3, 1] = (1.0 - k * height) * e
    m[..., 3, 2] = k
    m[..., 3, 3] = -1.0
    inv = np.linalg.inv(m)
    inv[kk == 0] = 0.0
    return np.ascontiguousarray(inv)


class StokesSolver:
    """Stokes flow of a grid force field in a :class:`Box`; plans and work arrays built once.

    Fill ``solver.force`` (shape (3, nx, nyp, nz), force per unit volume), call
    :meth:`solve`, read ``solver.velocity`` (same shape; with walls only the fluid nodes
    j < ny are meaningful). ``body_force`` is a uniform force density driving the flow
    (the mean pressure gradient): with walls it adds the exact Poiseuille profile
    f y (H - y) / (2 mu); in a periodic box it is balanced by the mean pressure gradient,
    and the mean fluid velocity is zero.

    ``planner``: FFTW planner flag. ``"FFTW_ESTIMATE"`` plans are made on an empty
    process wisdom, so they are the same in every process; ``"FFTW_MEASURE"`` plans
    use the process's wisdom (import a wisdom file first to reproduce a plan; see
    ``particles.fcm.planning``).
    """

    def __init__(self, box: Box, grid_spacing: float, mu: float = 1.0, pad: float = 0.0,
                 threads: int | None = None, planner: str = "FFTW_MEASURE"):
        self.box = box
        self.mu = float(mu)
        self.grid = g = StokesGrid(box, grid_spacing, pad)
        self.threads = int(threads or nb.config.NUMBA_NUM_THREADS or os.cpu_count() or 1)
        self.fft_threads = fft_threads(g, self.threads)
        nzr = g.nz // 2 + 1
        self.force = pyfftw.zeros_aligned((3, g.nx, g.nyp, g.nz), dtype=np.float64)
        self.velocity = pyfftw.zeros_aligned((3, g.nx, g.nyp, g.nz), dtype=np.float64)
        self._fk = pyfftw.zeros_aligned((3, g.nx, g.nyp, nzr), dtype=np.complex128)
        self._gk = pyfftw.zeros_aligned((3, g.nx, g.nyp, nzr), dtype=np.complex128)
        self._fkf = self._fk.view(np.float64)
        self._gkf = self._gk.view(np.float64)
        flags = (planner, "FFTW_DESTROY_INPUT")
        self.planner = planner
        t0 = time.perf_counter()
        # FFTW_ESTIMATE plans are deterministic only if planned without the process's
        # wisdom: FFTW would otherwise reuse an earlier FFTW_MEASURE plan of the same problem
        with isolated_wisdom() if planner == "FFTW_ESTIMATE" else contextlib.nullcontext():
            self._plan(box, flags)
        self.planning_time = time.perf_counter() - t0
        self.force[...] = 0.0
        self.velocity[...] = 0.0
        lyp = g.nyp * g.dy
        self._kx = _wavenumbers(g.nx, box.L_x)
        self._ky = _wavenumbers(g.nyp, lyp)
        self._kz = _wavenumbers(g.nz, box.L_z, real=True)
        self._scale = 1.0 / (g.nx * g.nyp * g.nz)
        if box.walls:
            self._minv = _wall_system_inverse(self._kx, self._kz, box.H_y)
            self._yw = np.arange(g.ny) * g.dy
            iky = 1j * np.nan_to_num(self._ky)
            self._iky_top = iky * np.exp(iky * box.H_y)
            self._dwall = np.zeros((2, 3, g.nx, nzr), dtype=np.complex128)
            self._dwallf = self._dwall.view(np.float64)
        #: d u / d y on the wall nodes, shape (2, 3, nx, nz): [y = 0 | y = ly, component, x, z]
        self.wall_gradient = np.zeros((2, 3, g.nx, g.nz))
        self.wall_stress = np.zeros((2, 3))
        self.timings = {}

    def _plan(self, box, flags):
        self._fft_forward = pyfftw.FFTW(self.force, self._fk, axes=(1, 2, 3), direction="FFTW_FORWARD",
                                        flags=flags, threads=self.fft_threads)
        if box.walls:
            self._fft_y = pyfftw.FFTW(self._fk, self._gk, axes=(2,), direction="FFTW_BACKWARD",
                                      flags=flags, threads=self.fft_threads)
            self._fft_xz = pyfftw.FFTW(self._gk, self.velocity, axes=(1, 3), direction="FFTW_BACKWARD",
                                       flags=flags, threads=self.fft_threads)
        else:
            self._fft_back = pyfftw.FFTW(self._fk, self.velocity, axes=(1, 2, 3), direction="FFTW_BACKWARD",
                                         flags=flags, threads=self.fft_threads)

    # -- the pieces, timed separately so that the cost split can be reported --------
    def _tick(self, key, t0):
        t1 = time.perf_counter()
        self.timings[key] = self.timings.get(key, 0.0) + (t1 - t0)
        return t1

    def solve(self, body_force=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Velocity on the grid for the force in ``self.force`` (destroyed) plus ``body_force``."""
        g = self.grid
        t = time.perf_counter()
        self._fft_forward.execute()
        t = self._tick("fft", t)
        mean_force = self._fk[:, 0, 0, 0].real * self._scale
        if not self.box.walls:
            _apply_periodic_green(self._fkf, self._kx, self._ky, self._kz, self._scale, self.mu)
            t = self._tick("green", t)
            self._fft_back.execute()
            self._tick("fft", t)
            return self.velocity
        # with the wall-normal derivative of the periodic part on both walls, every (kx, kz)
        _apply_green_wall_derivative(self._fkf, self._kx, self._ky, self._kz, self._scale, self.mu,
                                     self._iky_top, self._dwallf)
        dp0 = self._dwall[0, :, 0, 0].real.copy()
        dph = self._dwall[1, :, 0, 0].real.copy()
        t = self._tick("green", t)
        self._fft_y.execute()
        t = self._tick("fft", t)
        _add_wall_correction(self._gk, self._gkf, self._kx, self._kz, self._minv, g.ny, g.dy, self.box.H_y,
                             self._dwall)
        self._mean_mode(mean_force, np.asarray(body_force, dtype=np.float64), dp0, dph)
        self.wall_gradient[...] = np.fft.irfft2(self._dwall, s=(g.nx, g.nz), axes=(2, 3)) * (g.nx * g.nz)
        t = self._tick("wall_correction", t)
        self._fft_xz.execute()
        self._tick("fft", t)
        return self.velocity

    def _mean_mode(self, fbar, body, dp0, dph):
        """Exact kx = kz = 0 profile: periodic part + quadratic (grid mean) + Poiseuille + linear."""
        h, mu, y = self.box.H_y, self.mu, self._yw
        col = self._gk[:, 0, : self.grid.ny, 0]
        for c in (0, 2):
            p = col[c].real
            a = -p[0]
            b = (fbar[c] * h * h / (2 * mu) - p[-1] - a) / h
            col[c] = p - fbar[c] * y * y / (2 * mu) + body[c] * y * (h - y) / (2 * mu) + a + b * y
            du0 = dp0[c] + body[c] * h / (2 * mu) + b
            duh = dph[c] - fbar[c] * h / mu - body[c] * h / (2 * mu) + b
            self.wall_stress[0, c] = mu * du0
            self.wall_stress[1, c] = -mu * duh
            self._dwall[0, c, 0, 0] = du0
            self._dwall[1, c, 0, 0] = duh
        col[1] = 0.0
        self._dwall[:, 1, 0, 0] = 0.0

    def transforms_only(self) -> None:
        """The bare FFTs of one solve (forward and inverse, three components), for benchmarks."""
        self._fft_forward.execute()
        if self.box.walls:
            self._fft_y.execute()
            self._fft_xz.execute()
        else:
            self._fft_back.execute()
