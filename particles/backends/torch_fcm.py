"""FCM spread-solve-interpolate on torch: the ``backend="torch"`` path of particles.Mobility.

The same discretisation as the Numba kernels and the FFTW solver (particles.fcm.fcm_kernels,
particles.fcm.stokes; docs/fcm_core.md), written as whole-array torch operations so that one
code runs on the CPU and, through cuFFT and CUDA scatter/gather, on a GPU:

- envelope weights: the 1-D factors gm, gd, dgd of every particle's stencil, (N, 3, w),
  computed in float64 whatever the precision (the stencil centre is a floor of the
  position: float32 positions would move it) and then cast;
- spreading: the separable products of each stencil, (3, n, w, w, w) per chunk of n
  particles, added to the flattened grid with ``index_add_`` (atomic adds on CUDA:
  summation order, hence the last bits, vary from run to run there; deterministic on
  the CPU for a fixed thread count);
- the Stokes solve: ``torch.fft.rfftn`` / ``ifft`` / ``irfft2`` in the unnormalised
  convention of FFTW, the periodic Green's function as one broadcast expression, and
  the per-mode wall correction of particles.fcm.stokes vectorised over all (kx, kz) at once
  (closed-form exponentials instead of the Numba kernel's running products: equal to
  round-off);
- interpolation: gather of the stencil values, contracted with the z, then the x and y
  factors; the wall quadrature correction likewise.

These operators, and the contact side of a step (particles.backends.torch_effects: contact forces,
stiffness, guard and the IMEX Newton step), run on the device; the stresslet conjugate
gradients and the lubrication GMRES stay in the caller (float64 on the host: vector
operations on (N, 5) and (N, 6) arrays between two device solves), which receives the
particle velocities, gradients and wall stress of each solve. ``precision="float32"``
runs the grid in float32 / complex64; the solves' true residual then stalls near 4e-7,
which is why tolerances below FLOAT32_TOL_FLOOR are refused before work.
"""

from __future__ import annotations

import math

import numpy as np

from ..backends import BACKENDS, DEVICES, FLOAT32_TOL_FLOOR, PRECISIONS, check_backend  # noqa: F401
from ..errors import BackendError
from ..fcm.stokes import _wall_system_inverse, _wavenumbers

__all__ = ["BACKENDS", "DEVICES", "PRECISIONS", "FLOAT32_TOL_FLOOR", "TorchFCM", "check_backend", "resolve_device"]

#: Stencil entries (particles x w^3) handled at once by spreading and interpolation.
CHUNK = {"cpu": 1 << 21, "cuda": 1 << 24}
#: Up to this many stencil entries, the flat grid indices (int64) are kept from set_positions
#: to the next (every CG iteration reuses them) instead of being rebuilt per chunk and solve.
INDEX_CACHE = {"cpu": 1 << 25, "cuda": 1 << 28}
#: Fraction of the free device memory a problem may plan to use.
MEMORY_FRACTION = 0.9


def _torch():
    import torch

    return torch


def resolve_device(device):
    """torch.device for ``device``; a one-line BackendError when CUDA is asked for but absent."""
    torch = _torch()
    if device == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}, no device visible"
        raise BackendError(f"device {device!r}: torch {torch.__version__} sees no CUDA device ({build}); "
                           "allowed: device 'cpu'")
    index = int(device[5:]) if ":" in device else torch.cuda.current_device()
    count = torch.cuda.device_count()
    if index >= count:
        raise BackendError(f"device {device!r}: only {count} CUDA device(s) visible; allowed: cuda:0 .. "
                           f"cuda:{count - 1}, or 'cpu'")
    return torch.device("cuda", index)


def memory_estimate(grid, n, width, precision, device_type="cpu", chunk=None):
    """Bytes the torch backend holds at once for a grid, n particles of stencil width w."""
    chunk = int(chunk or CHUNK[device_type])
    s = 8 if precision == "float64" else 4
    points = grid.nx * grid.nyp * grid.nz
    # grid: force, velocity, 2 spectral fields, 4 spectral temporaries of the Green's
    # function, the FFT work area (about one field), the Green's factor and the wall
    # exponentials (about one field each)
    grid_bytes = (3 + 3 + 2 * 3 + 4 * 3 + 3) * points * s + 2 * points * s
    entries = max(n, 1) * width ** 3
    m = min(chunk, entries)
    # values / gathers of a chunk with the multipole temporaries, and their flat indices; the index
    # cache when it is kept (measured on the CPU, N = 6875 at a/3: peak 678 MiB, this 816 MiB)
    stencil_bytes = 14 * m * s + 2 * m * 8
    cache_bytes = 8 * entries if entries <= INDEX_CACHE[device_type] else 0
    particle_bytes = n * (3 * width * (3 * s + 8) + 40 * 8)
    return int(grid_bytes + stencil_bytes + cache_bytes + particle_bytes)


def device_free_bytes(device):
    """Free memory of a CUDA device (None for the CPU: the host check is the caller's)."""
    torch = _torch()
    if device.type != "cuda":
        return None
    free, _total = torch.cuda.mem_get_info(device)
    return int(free)


def check_memory(need, free, device):
    if free is not None and need > MEMORY_FRACTION * free:
        raise BackendError(f"device {device}: this FCM problem needs about {need / 2**30:.2f} GiB, "
                           f"{free / 2**30:.2f} GiB are free; allowed: a coarser grid_spacing, a smaller box, "
                           "precision 'float32', or device 'cpu'")


class TorchFCM:
    """Spreading, Stokes solve and interpolation of one Mobility on a torch device.

    Built by Mobility(backend="torch"); ``set_positions`` then ``stokes`` mirror the
    Numba path's ``_set_positions`` / ``_stokes`` and return float64 NumPy arrays.
    """

    def __init__(self, box, grid, sigma_m, sigma_d, trunc, half, mu, device="cpu", precision="float64",
                 chunk=None):
        torch = _torch()
        self.torch = torch
        self.box = box
        self.grid = g = grid
        self.mu = float(mu)
        self.half = int(half)
        self.width = w = 2 * self.half + 1
        self.device_name = device
        self.device = resolve_device(device)
        self.precision = precision
        self.rdtype = torch.float64 if precision == "float64" else torch.float32
        self.cdtype = torch.complex128 if precision == "float64" else torch.complex64
        self.n = int(len(sigma_m))
        self.chunk = int(chunk or CHUNK[self.device.type])
        check_memory(memory_estimate(g, self.n, w, precision, self.device.type, self.chunk),
                     device_free_bytes(self.device), self.device)
        dev, f64 = self.device, torch.float64
        self._sig_m = torch.as_tensor(sigma_m, dtype=f64, device=dev)
        self._sig_d = torch.as_tensor(sigma_d, dtype=f64, device=dev)
        self._trunc = torch.as_tensor(trunc, dtype=f64, device=dev)
        self._offsets = torch.arange(-self.half, self.half + 1, device=dev, dtype=torch.int64)
        self._spacing = [float(h) for h in g.spacing]
        self._nodes = [g.nx, g.nyp, g.nz]
        self._strides = [g.nyp * g.nz, g.nz, 1]
        self._quad_y = torch.as_tensor(g.quad_y, dtype=self.rdtype, device=dev)
        self.dvol = float(g.cell_volume)
        self._spectral_constants()
        self.velocity = None
        self.wall_gradient = None
        self._flat_cache = None

    # ------------------------------------------------------------------ set-up
    def _t(self, a, dtype=None):
        return self.torch.as_tensor(np.asarray(a), dtype=dtype or self.rdtype, device=self.device)

    def _spectral_constants(self):
        g, box = self.grid, self.box
        nzr = g.nz // 2 + 1
        self.nzr = nzr
        kx = _wavenumbers(g.nx, box.L_x)
        ky = _wavenumbers(g.nyp, g.nyp * g.dy)
        kz = _wavenumbers(g.nz, box.L_z, real=True)
        fx, fy, fz = np.isfinite(kx), np.isfinite(ky), np.isfinite(kz)
        kx0, ky0, kz0 = np.nan_to_num(kx), np.nan_to_num(ky), np.nan_to_num(kz)
        self.scale = 1.0 / (g.nx * g.nyp * g.nz)
        self._kx = self._t(kx0)[:, None, None]
        self._ky = self._t(ky0)[None, :, None]
        self._kz = self._t(kz0)[None, None, :]
        k2 = kx0[:, None, None] ** 2 + ky0[None, :, None] ** 2 + kz0[None, None, :] ** 2
        valid = fx[:, None, None] & fy[None, :, None] & fz[None, None, :] & (k2 > 0)
        k2s = np.where(valid, k2, 1.0)
        self._inv_k2 = self._t(np.where(valid, 1.0 / k2s, 0.0))
        self._green = self._t(np.where(valid, self.scale / (self.mu * k2s), 0.0))
        if not box.walls:
            return
        h, ny = box.H_y, g.ny
        fxz = fx[:, None] & fz[None, :]
        kk = np.sqrt(kx0[:, None] ** 2 + kz0[None, :] ** 2)
        active = fxz & (kk > 0)
        ks = np.where(active, kk, 1.0)
        e = np.exp(-ks * h)
        self._keep = self._t(fxz.astype(np.float64))                          # (nx, nzr): zero at Nyquist
        self._active = self._t(active.astype(np.float64))
        self._K = self._t(np.where(active, kk, 0.0))
        self._e = self._t(np.where(active, e, 0.0))
        self._den = self._t(np.where(active, 1.0 - e * e, 1.0))
        self._a = self._t(kx0)[:, None]
        self._b = self._t(kz0)[None, :]
        self._inv_kk2 = self._t(np.where(active, 1.0 / ks ** 2, 0.0))
        self._minv = self._t(_wall_system_inverse(kx, kz, h), self.cdtype)    # (nx, nzr, 4, 4)
        y = np.arange(ny) * g.dy
        self._yw = self._t(y)
        self._y = self._t(y)[None, :, None]
        self._zeta = self._t(h - y)[None, :, None]
        kkw = np.where(active, kk, 0.0)
        self._e1 = self._t(np.exp(-kkw[:, None, :] * y[None, :, None]) * active[:, None, :])
        self._e2 = self._t(np.exp(-kkw[:, None, :] * (h - y)[None, :, None]) * active[:, None, :])
        iky = 1j * ky0
        self._iky = self._t(iky, self.cdtype)
        self._iky_top = self._t(iky * np.exp(iky * h), self.cdtype)

    # ------------------------------------------------------------------ weights
    def set_positions(self, pos):
        """Envelope factors of every stencil (positions already wrapped and checked).

        The particles are held in a spatial order (blocks of about a stencil in x and y, then
        z, as the Numba interpolation visits them): gathers and scatters of neighbouring
        stencils then share cache lines (measured on the CPU at N = 6875: 2x faster).
        """
        torch = self.torch
        p = torch.as_tensor(pos, dtype=torch.float64, device=self.device)
        centre = [torch.floor(p[:, d] / self._spacing[d] + 0.5).to(torch.int64) for d in range(3)]
        block = max(self.half, 1)
        key = ((torch.remainder(centre[0], self._nodes[0]) // block) * (self._nodes[1] + 1)
               + torch.remainder(centre[1], self._nodes[1]) // block) * (self._nodes[2] + 1) \
            + torch.remainder(centre[2], self._nodes[2])
        self._perm = perm = torch.argsort(key, stable=True)
        self._inv_perm = torch.empty_like(perm)
        self._inv_perm[perm] = torch.arange(self.n, device=self.device)
        p = p[perm]
        sm2 = (self._sig_m[perm] ** 2)[:, None]
        sd2 = (self._sig_d[perm] ** 2)[:, None]
        cm = 1.0 / torch.sqrt(2.0 * math.pi * sm2)
        cd = 1.0 / torch.sqrt(2.0 * math.pi * sd2)
        r = self._trunc[perm][:, None]
        idx, gm, gd, dgd = [], [], [], []
        for d in range(3):
            h = self._spacing[d]
            c = torch.floor(p[:, d] / h + 0.5).to(torch.int64)
            j = c[:, None] + self._offsets[None, :]
            dist = j.to(torch.float64) * h - p[:, d, None]
            inside = (dist.abs() <= r).to(torch.float64)
            m = cm * torch.exp(-0.5 * dist * dist / sm2) * inside
            e = cd * torch.exp(-0.5 * dist * dist / sd2) * inside
            de = -dist / sd2 * e
            moment = -(dist * de).sum(1, keepdim=True)
            gm.append(m / (h * m.sum(1, keepdim=True)))
            gd.append(e / (h * e.sum(1, keepdim=True)))
            dgd.append(de / (h * moment))
            idx.append(torch.remainder(j, self._nodes[d]))
        cast = lambda a: torch.stack(a, 1).to(self.rdtype)  # noqa: E731
        self._gm, self._gd, self._dgd = cast(gm), cast(gd), cast(dgd)     # (N, 3, w)
        self._idx = torch.stack(idx, 1)                                     # (N, 3, w)
        self._flat_cache = None
        if self.n * self.width ** 3 <= INDEX_CACHE[self.device.type]:
            self._flat_cache = self._flat(slice(0, self.n))
        qy = self._quad_y[self._idx[:, 1]]
        self._gm_yq = self._gm[:, 1] * qy
        self._gd_yq = self._gd[:, 1] * qy
        self._dgd_yq = self._dgd[:, 1] * qy

    def _flat(self, sl):
        """Flat grid indices of the stencils of particles ``sl``, (n * w^3,); int64 (index_add_ with
        int32 indices ran 13x slower on the CPU)."""
        if self._flat_cache is not None:
            return self._flat_cache[sl.start * self.width ** 3: sl.stop * self.width ** 3]
        i = self._idx[sl]
        return (i[:, 0, :, None, None] * self._strides[0] + i[:, 1, None, :, None] * self._strides[1]
                + i[:, 2, None, None, :]).reshape(-1)

    def _chunks(self):
        step = max(1, self.chunk // self.width ** 3)
        for s in range(0, self.n, step):
            yield slice(s, min(s + step, self.n))

    # ------------------------------------------------------------------ spreading
    def _spread(self, forces, dipoles):
        torch = self.torch
        g = self.grid
        force = torch.zeros((3, g.nx * g.nyp * g.nz), dtype=self.rdtype, device=self.device)
        f = torch.as_tensor(forces, dtype=self.rdtype, device=self.device)[self._perm]
        dp = None if dipoles is None else torch.as_tensor(dipoles, dtype=self.rdtype, device=self.device)[self._perm]
        for sl in self._chunks():
            gm, gd, dgd = self._gm[sl], self._gd[sl], self._dgd[sl]
            # separable products built outward (x, then y, then z): cheaper than one einsum
            alpha = (f[sl].T[:, :, None] * gm[None, :, 0, :])[..., None] * gm[None, :, 1, None, :]
            vals = alpha[..., None] * gm[None, :, 2, None, None, :]
            if dp is not None:
                d = dp[sl].permute(1, 2, 0)                                      # (3, 3, n)
                beta = (d[:, 0, :, None] * dgd[None, :, 0, :])[..., None] * gd[None, :, 1, None, :] \
                    + (d[:, 1, :, None] * gd[None, :, 0, :])[..., None] * dgd[None, :, 1, None, :]
                gamma = (d[:, 2, :, None] * gd[None, :, 0, :])[..., None] * gd[None, :, 1, None, :]
                vals += beta[..., None] * gd[None, :, 2, None, None, :]
                vals += gamma[..., None] * dgd[None, :, 2, None, None, :]
            force.index_add_(1, self._flat(sl), vals.reshape(3, -1))
        return force.reshape(3, g.nx, g.nyp, g.nz)

    # ------------------------------------------------------------------ Stokes
    def _fft_forward(self, force):
        return self.torch.fft.rfftn(force, dim=(1, 2, 3))

    def solve_grid(self, force, body_force, timings=None):
        """Velocity (3, nx, nyp, nz) of the grid force and the wall stress (2, 3) (None without
        walls); sets ``wall_gradient``. Phases timed into ``timings`` as the FFTW solver's."""
        import time

        torch = self.torch
        g = self.grid
        t = time.perf_counter()
        fk = self._fft_forward(force)
        t = self._tick(timings, "fft", t)
        mean_force = fk[:, 0, 0, 0].real * self.scale
        kf = (self._kx * fk[0] + self._ky * fk[1] + self._kz * fk[2]) * self._inv_k2
        fk = torch.stack([self._green * (fk[0] - self._kx * kf), self._green * (fk[1] - self._ky * kf),
                          self._green * (fk[2] - self._kz * kf)])
        del kf
        if not self.box.walls:
            t = self._tick(timings, "green", t)
            self.wall_gradient = None
            vel = torch.fft.irfftn(fk, s=(g.nx, g.nyp, g.nz), dim=(1, 2, 3), norm="forward")
            self._tick(timings, "fft", t)
            return vel, None
        # wall-normal derivative of the periodic part on both walls, every (kx, kz)
        dwall = torch.stack([torch.einsum("cijm,j->cim", fk, self._iky),
                             torch.einsum("cijm,j->cim", fk, self._iky_top)])
        t = self._tick(timings, "green", t)
        gk = torch.fft.ifft(fk, dim=2, norm="forward")
        del fk
        t = self._tick(timings, "fft", t)
        wall_stress = self._wall_correction(gk, dwall, mean_force, body_force)
        self.wall_gradient = torch.fft.irfft2(dwall, s=(g.nx, g.nz), dim=(2, 3), norm="forward")
        t = self._tick(timings, "wall_correction", t)
        vel = torch.fft.irfft2(gk, s=(g.nx, g.nz), dim=(1, 3), norm="forward")
        self._tick(timings, "fft", t)
        return vel, wall_stress

    def _wall_correction(self, gk, dwall, fbar, body):
        """Homogeneous Stokes flow cancelling the periodic solution on both walls (all modes at once)."""
        torch = self.torch
        top = self.grid.ny - 1
        a, b, K, e = self._a, self._b, self._K, self._e
        u0, w0 = gk[0, :, 0, :], gk[2, :, 0, :]
        uh, wh = gk[0, :, top, :], gk[2, :, top, :]
        r = torch.stack([-gk[1, :, 0, :], 1j * (a * u0 + b * w0), -gk[1, :, top, :], 1j * (a * uh + b * wh)], -1)
        coef = torch.einsum("imqp,imp->qim", self._minv, r)          # A, B, C, D: (nx, nzr) each
        A, B, C, D = coef[0], coef[1], coef[2], coef[3]
        eta0 = -1j * (b * u0 - a * w0)
        etah = -1j * (b * uh - a * wh)
        P = (eta0 - e * etah) / self._den * self._active
        Q = (etah - e * eta0) / self._den * self._active
        # dwall (periodic part) gains the correction's derivative on each wall
        h = self.box.H_y
        K2 = K * K
        for wall, (y, e1, e2, zeta) in enumerate(((0.0, 1.0, e, h), (h, e, 1.0, 0.0))):
            dv = (B - K * (A + B * y)) * e1 + (-D + K * (C + D * zeta)) * e2
            d2v = (-2.0 * K * B + K2 * (A + B * y)) * e1 + (-2.0 * K * D + K2 * (C + D * zeta)) * e2
            deta = -K * P * e1 + K * Q * e2
            dwall[wall, 0] += (1j * a * d2v - 1j * b * deta) * self._inv_kk2 * self._active
            dwall[wall, 1] += dv * self._active
            dwall[wall, 2] += (1j * b * d2v + 1j * a * deta) * self._inv_kk2 * self._active
        dwall *= self._keep
        y, zeta, e1, e2 = self._y, self._zeta, self._e1, self._e2
        A, B, C, D, P, Q, Kb = (t[:, None, :] for t in (A, B, C, D, P, Q, K))
        v = (A + B * y) * e1 + (C + D * zeta) * e2
        dv = (B - Kb * (A + B * y)) * e1 + (-D + Kb * (C + D * zeta)) * e2
        eta = P * e1 + Q * e2
        ia = (1j * a * self._inv_kk2)[:, None, :]
        ib = (1j * b * self._inv_kk2)[:, None, :]
        ny = self.grid.ny
        gk[0, :, :ny, :] += ia * dv - ib * eta
        gk[1, :, :ny, :] += v
        gk[2, :, :ny, :] += ib * dv + ia * eta
        gk *= self._keep[None, :, None, :]
        return self._mean_mode(gk, dwall, fbar, body)

    def _mean_mode(self, gk, dwall, fbar, body):
        """Exact kx = kz = 0 profile (as StokesSolver._mean_mode); returns the wall stress (2, 3)."""
        torch = self.torch
        h, mu, y = self.box.H_y, self.mu, self._yw
        ny = self.grid.ny
        body = torch.as_tensor(np.asarray(body, dtype=np.float64), dtype=self.rdtype, device=self.device)
        stress = torch.zeros((2, 3), dtype=self.rdtype, device=self.device)
        dp0 = dwall[0, :, 0, 0].real.clone()
        dph = dwall[1, :, 0, 0].real.clone()
        for c in (0, 2):
            p = gk[c, 0, :ny, 0].real
            a = -p[0]
            b = (fbar[c] * h * h / (2 * mu) - p[-1] - a) / h
            gk[c, 0, :ny, 0] = (p - fbar[c] * y * y / (2 * mu) + body[c] * y * (h - y) / (2 * mu) + a + b * y).to(
                self.cdtype)
            du0 = dp0[c] + body[c] * h / (2 * mu) + b
            duh = dph[c] - fbar[c] * h / mu - body[c] * h / (2 * mu) + b
            stress[0, c] = mu * du0
            stress[1, c] = -mu * duh
            dwall[0, c, 0, 0] = du0
            dwall[1, c, 0, 0] = duh
        gk[1, 0, :ny, 0] = 0.0
        dwall[:, 1, 0, 0] = 0.0
        return stress

    def transforms_only(self, force=None):
        """The bare FFTs of one solve (forward and inverse, three components), for benchmarks."""
        torch = self.torch
        g = self.grid
        if force is None:
            force = torch.zeros((3, g.nx, g.nyp, g.nz), dtype=self.rdtype, device=self.device)
        fk = self._fft_forward(force)
        if self.box.walls:
            gk = torch.fft.ifft(fk, dim=2, norm="forward")
            out = torch.fft.irfft2(gk, s=(g.nx, g.nz), dim=(1, 3), norm="forward")
        else:
            out = torch.fft.irfftn(fk, s=(g.nx, g.nyp, g.nz), dim=(1, 2, 3), norm="forward")
        self.synchronize()
        return out

    def synchronize(self):
        if self.device.type == "cuda":
            self.torch.cuda.synchronize(self.device)

    # ------------------------------------------------------------------ interpolation
    def _interpolate(self, vel, gradient):
        torch = self.torch
        ein = torch.einsum
        flatvel = vel.reshape(3, -1)
        v = torch.empty((self.n, 3), dtype=self.rdtype, device=self.device)
        grad = torch.empty((self.n, 3, 3), dtype=self.rdtype, device=self.device) if gradient else None
        for sl in self._chunks():
            m = sl.stop - sl.start
            u = flatvel.index_select(1, self._flat(sl)).reshape(3, m, self.width, self.width, self.width)
            gm, gd, dgd = self._gm[sl], self._gd[sl], self._dgd[sl]
            tm = (u @ gm[None, :, 2, None, :, None])[..., 0]          # z contracted first
            v[sl] = ein("cnab,na,nb->nc", tm, gm[:, 0], self._gm_yq[sl]) * self.dvol
            if gradient:
                te = (u @ gd[None, :, 2, None, :, None])[..., 0]
                td = (u @ dgd[None, :, 2, None, :, None])[..., 0]
                grad[sl, :, 0] = -ein("cnab,na,nb->nc", te, dgd[:, 0], self._gd_yq[sl]) * self.dvol
                grad[sl, :, 1] = -ein("cnab,na,nb->nc", te, gd[:, 0], self._dgd_yq[sl]) * self.dvol
                grad[sl, :, 2] = -ein("cnab,na,nb->nc", td, gd[:, 0], self._gd_yq[sl]) * self.dvol
        if self.box.walls and self.n:
            self._wall_quadrature(v, grad)
        return v[self._inv_perm], (None if grad is None else grad[self._inv_perm])

    def _wall_quadrature(self, v, grad):
        """Euler-Maclaurin end terms for envelopes that reach a wall (fcm_kernels.wall_quadrature_correction)."""
        torch = self.torch
        g = self.grid
        ein = torch.einsum
        c12 = g.dy * g.dy / 12.0 * g.dx * g.dz
        iy = self._idx[:, 1]
        gmy, gdy, dgdy = self._gm[:, 1], self._gd[:, 1], self._dgd[:, 1]
        reach = (gmy != 0) | (gdy != 0)
        for wall, node, sign in ((0, 0, 1.0), (1, g.ny - 1, -1.0)):
            hit = ((iy == node) & reach).to(self.rdtype)                   # (N, w): at most one node per row
            rows = torch.nonzero(hit.sum(1) > 0).flatten()
            if rows.numel() == 0:
                continue
            my = (gmy[rows] * hit[rows]).sum(1)
            ey = (gdy[rows] * hit[rows]).sum(1)
            dy_ = (dgdy[rows] * hit[rows]).sum(1)
            ix, iz = self._idx[rows, 0], self._idx[rows, 2]
            wg = self.wall_gradient[wall][:, ix[:, :, None], iz[:, None, :]]       # (3, r, w, w)
            gm, gd, dgd = self._gm[rows], self._gd[rows], self._dgd[rows]
            sv = ein("cnae,na,ne->nc", wg, gm[:, 0], gm[:, 2])
            v[rows] += sign * c12 * sv * my[:, None]
            if grad is not None:
                s0 = ein("cnae,na,ne->nc", wg, dgd[:, 0], gd[:, 2])
                s1 = ein("cnae,na,ne->nc", wg, gd[:, 0], gd[:, 2])
                s2 = ein("cnae,na,ne->nc", wg, gd[:, 0], dgd[:, 2])
                grad[rows, :, 0] -= sign * c12 * s0 * ey[:, None]
                grad[rows, :, 1] -= sign * c12 * s1 * dy_[:, None]
                grad[rows, :, 2] -= sign * c12 * s2 * ey[:, None]

    # ------------------------------------------------------------------ one solve
    def stokes(self, forces, dipoles, body_force, gradient=True, timings=None):
        """One spread-solve-interpolate: (velocities (N, 3), gradients (N, 3, 3) or None,
        wall stress (2, 3)) as float64 NumPy arrays; phases timed into ``timings``."""
        import time

        torch = self.torch
        try:
            t = time.perf_counter()
            force = self._spread(forces, dipoles)
            self._tick(timings, "spread", t)
            vel, wall = self.solve_grid(force, body_force, timings)
            del force
            t = time.perf_counter()
            self.velocity = vel
            v, grad = self._interpolate(vel, gradient)
            out_v = v.to(torch.float64).cpu().numpy()
            out_g = None if grad is None else grad.to(torch.float64).cpu().numpy()
            out_w = np.zeros((2, 3)) if wall is None else wall.to(torch.float64).cpu().numpy()
            self._tick(timings, "interpolate", t)
        except torch.cuda.OutOfMemoryError:
            free = device_free_bytes(self.device)
            raise BackendError(f"device {self.device}: out of memory in the FCM solve ({free / 2**30:.2f} GiB free "
                               "now); allowed: a coarser grid_spacing, a smaller box, precision 'float32', or "
                               "device 'cpu'") from None
        return out_v, out_g, out_w

    def _tick(self, timings, key, t0):
        import time

        if timings is None:
            return t0
        self.synchronize()
        t1 = time.perf_counter()
        timings[key] = timings.get(key, 0.0) + (t1 - t0)
        return t1

    def fluid_velocity(self):
        """Velocity of the last solve on the fluid nodes, (3, nx, ny, nz) float64 NumPy."""
        return self.velocity[:, :, : self.grid.ny, :].to(self.torch.float64).cpu().numpy()

    def wall_gradient_numpy(self):
        if self.wall_gradient is None:
            return np.zeros((2, 3, self.grid.nx, self.grid.nz))
        return self.wall_gradient.to(self.torch.float64).cpu().numpy()
