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


@nb.njit(parallel=True, cache=True, fastmath=False)
def _apply_periodic_green(fk, kx, ky, kz, scale, mu):
    """fk <- scale (I - k k / k^2) fk / (mu k^2); the k = 0 and Nyquist modes are zeroed."""
    nx, nyp, nzr = fk.shape[1], fk.shape[2], fk.shape[3]
    for i in nb.prange(nx):
        for j in range(nyp):
            for m in range(nzr):
                k2 = kx[i] * kx[i] + ky[j] * ky[j] + kz[m] * kz[m]
                if k2 == 0.0 or kx[i] != kx[i] or ky[j] != ky[j] or kz[m] != kz[m]:
                    fk[0, i, j, m] = 0.0
                    fk[1, i, j, m] = 0.0
                    fk[2, i, j, m] = 0.0
                    continue
                f0 = fk[0, i, j, m]
                f1 = fk[1, i, j, m]
                f2 = fk[2, i, j, m]
                kf = (kx[i] * f0 + ky[j] * f1 + kz[m] * f2) / k2
                c = scale / (mu * k2)
                fk[0, i, j, m] = c * (f0 - kx[i] * kf)
                fk[1, i, j, m] = c * (f1 - ky[j] * kf)
                fk[2, i, j, m] = c * (f2 - kz[m] * kf)


@nb.njit(parallel=True, cache=True, fastmath=False)
def _add_wall_correction(gk, kx, kz, minv, ny, dy, height, dwall):
    """Add to the mixed (kx, y, kz) field the homogeneous Stokes flow cancelling it on the walls.

    gk[c, i, j, m] is the coefficient of exp(i kx x + i kz z) at y = j dy; the wall
    nodes are j = 0 and j = ny - 1. ``minv[i, m]`` is the inverse of the 4 x 4 system
    for (A, B, C, D) of the v basis; NaN wavenumbers mark Nyquist modes, which are zeroed.
    """
    nx, nyp, nzr = gk.shape[1], gk.shape[2], gk.shape[3]
    top = ny - 1
    for i in nb.prange(nx):
        a = kx[i]
        coef = np.zeros((6, nzr), dtype=np.complex128)
        kk = np.zeros(nzr)
        active = np.zeros(nzr, dtype=np.bool_)
        decay = np.zeros((ny, nzr))
        for m in range(nzr):
            b = kz[m]
            if a != a or b != b:
                for j in range(nyp):
                    gk[0, i, j, m] = 0.0
                    gk[1, i, j, m] = 0.0
                    gk[2, i, j, m] = 0.0
                for c in range(3):
                    dwall[0, c, i, m] = 0.0
                    dwall[1, c, i, m] = 0.0
                continue
            k2 = a * a + b * b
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
            for q in range(4):
                coef[q, m] = minv[i, m, q, 0] * r0 + minv[i, m, q, 1] * r1 + minv[i, m, q, 2] * r2 \
                    + minv[i, m, q, 3] * r3
            eta0 = -1j * (b * u0 - a * w0)
            etah = -1j * (b * uh - a * wh)
            den = 1.0 - e * e
            coef[4, m] = (eta0 - e * etah) / den
            coef[5, m] = (etah - e * eta0) / den
            kk[m] = k
            active[m] = True
            # d/dy on the walls: D2v = [-2kB + k^2 (A + B y)] e1 + [-2kD + k^2 (C + D zeta)] e2,
            # D eta = -k P e1 + k Q e2; u_x' = (i kx D2v - i kz D eta)/k^2, u_z' likewise, u_y' = Dv
            for wall in range(2):
                y = 0.0 if wall == 0 else height
                e1 = 1.0 if wall == 0 else e
                e2 = e if wall == 0 else 1.0
                zeta = height - y
                ca = coef[0, m]
                cb = coef[1, m]
                cc = coef[2, m]
                cd = coef[3, m]
                dv = (cb - k * (ca + cb * y)) * e1 + (-cd + k * (cc + cd * zeta)) * e2
                d2v = (-2.0 * k * cb + k2 * (ca + cb * y)) * e1 + (-2.0 * k * cd + k2 * (cc + cd * zeta)) * e2
                deta = -k * coef[4, m] * e1 + k * coef[5, m] * e2
                dwall[wall, 0, i, m] += (1j * a * d2v - 1j * b * deta) / k2
                dwall[wall, 1, i, m] += dv
                dwall[wall, 2, i, m] += (1j * b * d2v + 1j * a * deta) / k2
            step = np.exp(-k * dy)
            decay[0, m] = 1.0
            for j in range(1, ny):
                decay[j, m] = decay[j - 1, m] * step
        for j in range(ny):
            y = j * dy
            zeta = height - y
            for m in range(nzr):
                if not active[m]:
                    continue
                k = kk[m]
                e1 = decay[j, m]           # exp(-k y)
                e2 = decay[top - j, m]     # exp(-k (H - y))
                ca = coef[0, m]
                cb = coef[1, m]
                cc = coef[2, m]
                cd = coef[3, m]
                v = (ca + cb * y) * e1 + (cc + cd * zeta) * e2
                dv = (cb - k * (ca + cb * y)) * e1 + (-cd + k * (cc + cd * zeta)) * e2
                eta = coef[4, m] * e1 + coef[5, m] * e2
                ia = 1j * a / (k * k)
                ib = 1j * kz[m] / (k * k)
                gk[0, i, j, m] += ia * dv - ib * eta
                gk[1, i, j, m] += v
                gk[2, i, j, m] += ib * dv + ia * eta


@nb.njit(parallel=True, cache=True, fastmath=False)
def _periodic_wall_derivative(fk, iky, phase_top, dwall):
    """dwall[b, c, i, m] = d/dy of the periodic solution's mode (kx_i, kz_m) on wall b (y = 0, H)."""
    nx, nyp, nzr = fk.shape[1], fk.shape[2], fk.shape[3]
    for i in nb.prange(nx):
        for c in range(3):
            for m in range(nzr):
                dwall[0, c, i, m] = 0.0
                dwall[1, c, i, m] = 0.0
            for j in range(nyp):
                d0 = iky[j]
                dh = iky[j] * phase_top[j]
                for m in range(nzr):
                    f = fk[c, i, j, m]
                    dwall[0, c, i, m] += d0 * f
                    dwall[1, c, i, m] += dh * f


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
    ``particles.planning``).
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
            self._iky = 1j * np.nan_to_num(self._ky)
            self._phase_top = np.exp(self._iky * box.H_y)
            self._dwall = np.zeros((2, 3, g.nx, nzr), dtype=np.complex128)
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
        _apply_periodic_green(self._fk, self._kx, self._ky, self._kz, self._scale, self.mu)
        if not self.box.walls:
            t = self._tick("green", t)
            self._fft_back.execute()
            self._tick("fft", t)
            return self.velocity
        # wall-normal derivative of the periodic part on both walls, every (kx, kz)
        _periodic_wall_derivative(self._fk, self._iky, self._phase_top, self._dwall)
        dp0 = self._dwall[0, :, 0, 0].real.copy()
        dph = self._dwall[1, :, 0, 0].real.copy()
        t = self._tick("green", t)
        self._fft_y.execute()
        t = self._tick("fft", t)
        _add_wall_correction(self._gk, self._kx, self._kz, self._minv, g.ny, g.dy, self.box.H_y, self._dwall)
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
