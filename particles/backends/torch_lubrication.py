"""The lubrication operator assembled on the torch device: the lubrication side of a ``backend="torch"`` solve.

particles.near_field.lubrication.LubricationOperator builds R_lub, the near-field model R~ and the Chebyshev
preconditioner's scaled matrix on the host (NumPy, scipy sparse). Here the same matrices are built
on the backend's device, with the same arithmetic as whole-array torch operations, so that a
lubricated step on a GPU does not wait for the host's assembly (1.3 s per step at N = 6875 from a
dense start, more than the preconditioner itself):

- the candidate pairs come from the host's k-d tree (particles.near_field.lubrication.candidate_pairs, 27 ms
  at N = 6875) and are uploaded as one (P, 2) index array; everything after it runs on the device:
  gaps, the table look-ups (the scipy CubicSplines' piecewise polynomials, evaluated by
  searchsorted and Horner as scipy does), the positive semi-definite parts of the 2 x 2 tangential
  blocks (in closed form), the 3 x 3 blocks and their sparse assembly, the diagonal scaling and
  Gershgorin bound of the Chebyshev preconditioner, and the lubrication stress;
- R_lub, R~ and R~ + R_lub share one block pattern (pair, wall and diagonal blocks, summed per
  (row, column) by ``index_add_``), held as float64 CSR tensors (torch's CSR matrix-vector product
  runs on the CPU and on CUDA).

On CUDA ``index_add_`` is atomic, so the last bits of a block summed from several pairs may change
from run to run there (deterministic on the CPU, as the contact side). The matrices agree with the
host operator's to round-off (tests/particles/test_torch_lubrication.py). The "multigrid"
preconditioner has no device form: it downloads R~ and R~ + R_lub and runs pyamg on the host.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from . import torch_fcm
from ..fcm.box import Box
from ..errors import BackendError
from ..near_field.lubrication import (GAP_CUT, GAP_MIN, GAP_TAPER, PRECONDITION_ACCURACY, TANGENTIAL_CUT, candidate_pairs,
                          chebyshev_degree, chebyshev_solve, gcb_entries, multigrid_preconditioner,
                          preconditioner_kind, species_of)

__all__ = ["DeviceSplines", "DeviceCorrection", "TorchLubrication", "psd2", "lubrication_bytes"]

#: Device bytes the operator holds at its peak per lubricated pair: the pair blocks of R_lub and R~
#: with their temporaries, the CSR values of R_lub, R~, R~ + R_lub and the scaled matrix, and the
#: pattern's index arrays (measured: 10.9 KiB peak per pair on the CPU at N = 6875 from a dense
#: start; the rest is margin for CUDA's caching allocator).
BYTES_PER_PAIR = 16 * 1024
#: Pairs per sphere a run plans for before it starts (the dense random start at phi_B = 0.4 has
#: 5.1 per sphere within the candidate range; twice that covers denser plugs).
PLANNED_PAIRS_PER_SPHERE = 10


def _torch():
    import torch

    return torch


class DeviceSplines:
    """scipy CubicSplines on common knots, evaluated on the device as scipy's PPoly does: the knot
    interval of each point by searchsorted (points outside the knots use the end intervals), then
    the interval's cubic in the local coordinate. ``splines(x, which)`` gives spline ``which[p]`` at
    ``x[p]``: (P,) + the splines' value shape."""

    def __init__(self, splines, device):
        torch = _torch()
        knots = splines[0].x
        if any(not np.array_equal(s.x, knots) for s in splines):
            raise ValueError("DeviceSplines: the splines must share their knots")
        self.x = torch.as_tensor(knots, dtype=torch.float64, device=device)
        self.c = torch.as_tensor(np.stack([s.c for s in splines]), dtype=torch.float64, device=device)

    def __call__(self, x, which):
        torch = _torch()
        k = (torch.searchsorted(self.x, x.contiguous(), right=True) - 1).clamp(0, self.c.shape[2] - 1)
        c = self.c[which, :, k]                                    # (P, 4, *value shape)
        t = (x - self.x[k]).reshape((-1,) + (1,) * (c.dim() - 2))
        out = c[:, 0]
        for m in range(1, c.shape[1]):
            out = out * t + c[:, m]
        return out


def psd2(m):
    """Positive semi-definite part of symmetric 2 x 2 matrices (..., 2, 2) (read from the lower
    triangle, as numpy.linalg.eigh), in closed form: eigenvalues mean +- rad; both >= 0: the matrix;
    both <= 0: zero; else l1 (m - l2 I) / (l1 - l2)."""
    torch = _torch()
    a, b, c = m[..., 0, 0], m[..., 1, 0], m[..., 1, 1]
    sym = torch.stack([torch.stack([a, b], -1), torch.stack([b, c], -1)], -2)
    mean, rad = 0.5 * (a + c), torch.sqrt((0.5 * (a - c)) ** 2 + b * b)
    l1, l2 = mean + rad, mean - rad
    eye = torch.eye(2, dtype=m.dtype, device=m.device)
    proj = (sym - l2[..., None, None] * eye) / torch.where(rad > 0, 2.0 * rad, 1.0)[..., None, None]
    out = torch.where((l1 <= 0)[..., None, None], torch.zeros_like(sym), l1[..., None, None] * proj)
    return torch.where((l2 >= 0)[..., None, None], sym, out)


def lubrication_bytes(n, pairs):
    """Peak device bytes of the operator of ``n`` spheres and ``pairs`` candidate pairs."""
    return int(pairs * BYTES_PER_PAIR + n * 6 * 9 * 8 * 8)


def check_lubrication_memory(n, pairs, device, free=None):
    """One-line BackendError when the operator of ``n`` spheres and ``pairs`` pairs would not fit in
    the free memory of a CUDA device (nothing is checked on the CPU, as for the FCM solve)."""
    free = torch_fcm.device_free_bytes(device) if free is None else free
    need = lubrication_bytes(n, pairs)
    if free is not None and need > torch_fcm.MEMORY_FRACTION * free:
        raise BackendError(f"device {device}: the lubrication operator of {n} spheres and {pairs} close pairs needs "
                           f"about {need / 2**30:.2f} GiB, {free / 2**30:.2f} GiB are free; allowed: a smaller "
                           "box, backend 'numba', or device 'cpu'")


def _taper(g):
    s = ((GAP_CUT - g) / (GAP_CUT - GAP_TAPER)).clamp(0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


class DeviceCorrection:
    """particles.near_field.lubrication.Correction's modes on the device (the same tables, the same cut-offs,
    tapers and positive semi-definite parts), on gap tensors; ``kind`` and ``species`` are index
    tensors like the gaps. Made once per mobility and device."""

    def __init__(self, correction, device):
        self.correction, self.device = correction, device
        c = correction
        self._pair, self._pair_fcm = DeviceSplines(c._pair, device), DeviceSplines(c._pair_fcm, device)
        self._wall, self._wall_fcm = DeviceSplines(c._wall, device), DeviceSplines(c._wall_fcm, device)
        self._tan, self._tan_fcm = DeviceSplines(c._tan, device), DeviceSplines(c._tan_fcm, device)
        self._wall_tan_fcm = DeviceSplines(c._wall_tan_fcm, device)
        torch = _torch()
        self._free_wall = torch.diag(torch.tensor([6 * math.pi, 8 * math.pi], dtype=torch.float64, device=device))

    def _tapered(self, splines, gap, which):
        torch = _torch()
        g = gap.clamp(min=GAP_MIN)
        val = splines(torch.log(g.clamp(max=GAP_CUT)), which) * _taper(g)
        return torch.where(g < GAP_CUT, val, torch.zeros_like(val))

    def pair(self, gap, kind):
        return self._tapered(self._pair, gap, kind)

    def wall(self, gap, species):
        return self._tapered(self._wall, gap, species)

    def pair_fcm(self, gap, kind):
        return self._pair_fcm(_torch().log(gap.clamp(GAP_MIN, GAP_CUT)), kind)

    def wall_fcm(self, gap, species):
        return self._wall_fcm(_torch().log(gap.clamp(GAP_MIN, GAP_CUT)), species)

    def pair_tangential(self, gap, kind):
        torch = _torch()
        g = gap.clamp(min=GAP_MIN)
        val = psd2(self._tan(torch.log(g.clamp(max=GAP_CUT)), kind)) * _taper(g)[:, None, None]
        return torch.where((g < GAP_CUT)[:, None, None], val, torch.zeros_like(val))

    def pair_tangential_fcm(self, gap, kind):
        return psd2(self._tan_fcm(_torch().log(gap.clamp(GAP_MIN, GAP_CUT)), kind))

    def wall_tangential(self, gap, species):
        torch = _torch()
        g = gap.clamp(min=GAP_MIN)
        gl = g.clamp(max=TANGENTIAL_CUT)
        tt, off, rr = gcb_entries(torch.log(1.0 / gl))   # Goldman, Cox & Brenner (lubrication.wall_tangential_gcb)
        gcb = torch.stack([torch.stack([tt, off], -1), torch.stack([off, rr], -1)], -2)
        val = psd2(gcb - self._wall_tan_fcm(torch.log(gl), species))
        return torch.where((g < TANGENTIAL_CUT)[:, None, None], val, torch.zeros_like(val))

    def wall_tangential_fcm(self, gap, species):
        torch = _torch()
        g = gap.clamp(min=GAP_MIN)
        val = psd2(self._wall_tan_fcm(torch.log(g.clamp(max=GAP_CUT)), species) - self._free_wall)
        return torch.where((g < GAP_CUT)[:, None, None], val, torch.zeros_like(val))


def _cross(n):
    """[n]_x (P, 3, 3) of unit vectors n (P, 3)."""
    torch = _torch()
    z = torch.zeros_like(n[:, 0])
    return torch.stack([torch.stack([z, -n[:, 2], n[:, 1]], -1), torch.stack([n[:, 2], z, -n[:, 0]], -1),
                        torch.stack([-n[:, 1], n[:, 0], z], -1)], -2)


def _tangential_blocks(d, n, length, mu):
    """particles.near_field.lubrication._add_tangential_blocks on tensors: the (P, k, k, 3, 3) resistance blocks of
    tangential matrices d (P, k, k) about directions n (P, 3), lever arms ``length`` (P,)."""
    torch = _torch()
    k = d.shape[1]
    perp = torch.eye(3, dtype=n.dtype, device=n.device)[None] - n[:, :, None] * n[:, None, :]
    lc = length[:, None, None] * _cross(n)
    prod = torch.stack([torch.stack([perp, -lc], 1), torch.stack([lc, (length ** 2)[:, None, None] * perp], 1)], 1)
    kind = torch.arange(k, device=n.device) // (k // 2)
    prod = prod[:, kind][:, :, kind]
    return (mu * length)[:, None, None, None, None] * d[:, :, :, None, None] * prod


def _csr(crow, col, values, n):
    torch = _torch()
    with warnings.catch_warnings():        # torch's "sparse CSR support is in beta" notice
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, col, values, size=(n, n))


class TorchLubrication:
    """The lubrication operator of particles.near_field.lubrication.LubricationOperator, assembled and applied
    on a torch device (see the module docstring): ``resistance(x)`` = R_lub x, ``precondition(y)`` =
    P y with P = (R~ + R_lub)^-1 R~ (``kind`` "chebyshev": the polynomial on the device; "multigrid":
    pyamg on the host; "none"), ``stresslets(u, w)`` the lubrication stress, ``active`` whether any
    pair or wall is lubricated. The coupled solve's GMRES keeps its Krylov vectors on the host: the
    callables take and return flat float64 NumPy vectors (one (6N,) vector each way per iteration).
    Float64 on the device also with ``precision = "float32"``, as the GMRES tolerance asks."""

    def __init__(self, positions, radii, lengths, walls, mu, correction, device, kind="chebyshev",
                 accuracy=PRECONDITION_ACCURACY):
        torch = _torch()
        device = torch.device(device)
        dc = correction if isinstance(correction, DeviceCorrection) else DeviceCorrection(correction, device)
        self.device, self.mu = device, float(mu)
        radii_np = np.asarray(radii, dtype=float)
        n = self.n = radii_np.size
        a_max, species_np = species_of(radii_np, dc.correction)
        pos_np = np.asarray(positions, dtype=float).reshape(n, 3)
        lengths = np.asarray(lengths, dtype=float)
        pairs_np = candidate_pairs(pos_np, a_max, lengths, walls)
        check_lubrication_memory(n, len(pairs_np), device)
        try:
            self._build(pos_np, radii_np, species_np, pairs_np, lengths, walls, dc, kind, accuracy)
        except torch.cuda.OutOfMemoryError:
            free = torch_fcm.device_free_bytes(device)
            raise BackendError(f"device {device}: out of memory in the lubrication operator ({free / 2**30:.2f} GiB "
                               "free now); allowed: a smaller box, backend 'numba', or device 'cpu'") from None

    def _build(self, pos_np, radii_np, species_np, pairs_np, lengths, walls, dc, kind, accuracy):
        torch = _torch()
        device, n, mu = self.device, self.n, self.mu
        f64 = dict(dtype=torch.float64, device=device)
        pos, radii = torch.as_tensor(pos_np, **f64), torch.as_tensor(radii_np, **f64)
        species = torch.as_tensor(species_np, device=device)
        blocks, fcm_blocks = self._pair_blocks(pos, radii, species, pairs_np, lengths, walls, dc)
        self.pair_blocks = blocks
        widx, wall_fcm = self._wall_blocks(pos, radii, species, lengths, walls, dc)
        self._pattern(widx)
        self._free = torch.cat([(6 * math.pi * mu * radii).repeat_interleave(3),
                                (8 * math.pi * mu * radii ** 3).repeat_interleave(3)])
        lub = self._values(blocks, self.wall_blocks)
        self._active = bool(lub.abs().max() > 0) if lub.numel() else False
        self._matrix = _csr(self._crow, self._col, lub, 6 * n)
        self._model_values = self._values(fcm_blocks, wall_fcm, self._free)
        self._full_values = self._model_values + lub
        self.kind = preconditioner_kind(kind)
        if self.kind == "chebyshev" and self._active:
            self._chebyshev_parts(accuracy)
            self.precondition = self._chebyshev
        elif self.kind == "multigrid" and self._active:
            self.precondition = multigrid_preconditioner(*self.near_field())
        else:
            self.precondition = lambda y: y

    def _pair_blocks(self, pos, radii, species, pairs_np, lengths, walls, dc):
        """(P, 4, 4, 3, 3) blocks of the pairs within GAP_CUT, slots (U_i, U_j, W_i, W_j): the
        lubrication's and FCM's own above free draining (the preconditioner's model)."""
        torch = _torch()
        device = self.device
        f64 = dict(dtype=torch.float64, device=device)
        pairs = torch.as_tensor(pairs_np, device=device)
        i, j = pairs[:, 0], pairs[:, 1]
        d = Box.from_lengths(lengths, walls).minimum_image(pos[i] - pos[j], copy=False)
        r = d.square().sum(1).sqrt()
        ai, aj = radii[i], radii[j]
        abar = 0.5 * (ai + aj)
        gap = (r - ai - aj) / abar
        keep = torch.nonzero(gap < GAP_CUT).squeeze(1)
        i, j, d, r, ai, aj, abar, gap = (v[keep] for v in (i, j, d, r, ai, aj, abar, gap))
        kinds = species[i] + species[j]
        self.i, self.j, self.dpair = i, j, d
        nvec = d / r[:, None]
        mu = self.mu
        cpair = 6 * math.pi * mu * abar * 0.5 * dc.pair(gap, kinds)
        c_fcm = (6 * math.pi * mu * abar * 0.5 * dc.pair_fcm(gap, kinds)
                 - 6 * math.pi * mu / (1.0 / ai + 1.0 / aj)).clamp(min=0.0)
        nn = nvec[:, :, None] * nvec[:, None, :]
        sign = torch.tensor([[1.0, -1.0], [-1.0, 1.0]], **f64)
        pad = torch.zeros((len(gap), 4, 4, 3, 3), **f64)
        blocks, fcm_blocks = pad.clone(), pad
        blocks[:, :2, :2] = sign[None, :, :, None, None] * (cpair[:, None, None] * nn)[:, None, None]
        fcm_blocks[:, :2, :2] = sign[None, :, :, None, None] * (c_fcm[:, None, None] * nn)[:, None, None]
        # the table's sphere 1 is the large one: n from sphere 1 to sphere 2 (lubrication.py)
        swap = species[i] > species[j]
        n12 = torch.where(swap[:, None], nvec, -nvec)
        r_ = 2.0 + gap                                               # lubrication.tangential_modes
        q = torch.zeros((len(gap), 4, 2), **f64)
        q[:, 2, 0], q[:, 3, 0] = 1 / math.sqrt(2.0), -1 / math.sqrt(2.0)
        norm = torch.sqrt(2.0 + 0.5 * r_ * r_)
        q[:, 0, 1], q[:, 1, 1] = 1.0 / norm, -1.0 / norm
        q[:, 2, 1] = q[:, 3, 1] = 0.5 * r_ / norm
        perm = torch.where(swap[:, None], torch.tensor([[1, 0, 3, 2]], device=device),
                           torch.tensor([[0, 1, 2, 3]], device=device))
        p = torch.arange(len(gap), device=device)[:, None, None]
        for target, core in ((blocks, dc.pair_tangential(gap, kinds)), (fcm_blocks, dc.pair_tangential_fcm(gap, kinds))):
            tb = _tangential_blocks(torch.einsum("pki,pij,plj->pkl", q, core, q), n12, abar, mu)
            target += tb[p, perm[:, :, None], perm[:, None, :]]
        return blocks, fcm_blocks

    def _wall_blocks(self, pos, radii, species, lengths, walls, dc):
        """The spheres within GAP_CUT of a wall (``wall_idx``, distances ``dwall``) and their blocks
        (2 sides, M, 2, 2, 3, 3) on slots (U, W): ``wall_blocks`` the lubrication's; returns (wall_idx,
        FCM's own above free draining)."""
        torch = _torch()
        device, n, mu = self.device, self.n, self.mu
        f64 = dict(dtype=torch.float64, device=device)
        # walls: the spheres within GAP_CUT of one, blocks (2 sides, M, 2, 2, 3, 3) on slots (U, W)
        if walls and n:
            dist = torch.stack([pos[:, 1], lengths[1] - pos[:, 1]])
            widx = torch.nonzero((dist / radii - 1.0).amin(0) < GAP_CUT).squeeze(1)
        else:
            dist, widx = torch.zeros((2, n), **f64), torch.zeros(0, dtype=torch.int64, device=device)
        m = len(widx)
        self.wall_idx, self.dwall = widx, dist[:, widx]
        self.wall_blocks = torch.zeros((2, m, 2, 2, 3, 3), **f64)
        wall_fcm = torch.zeros((2, m, 2, 2, 3, 3), **f64)
        if m:
            a, sp_ = radii[widx], species[widx]
            drag = 6 * math.pi * mu * a
            ey = torch.zeros((m, 3), **f64)
            ey[:, 1] = 1.0
            eyy = ey[:, :, None] * ey[:, None, :]
            for side, sgn in ((0, -1.0), (1, 1.0)):                # n towards the wall
                g = self.dwall[side] / a - 1.0
                self.wall_blocks[side, :, 0, 0] = (drag * dc.wall(g, sp_))[:, None, None] * eyy
                self.wall_blocks[side] += _tangential_blocks(dc.wall_tangential(g, sp_), sgn * ey, a, mu)
                near = torch.where(g < GAP_CUT, (dc.wall_fcm(g, sp_) - 1.0).clamp(min=0.0), torch.zeros_like(g))
                wall_fcm[side, :, 0, 0] = (drag * near)[:, None, None] * eyy
                wall_fcm[side] += _tangential_blocks(dc.wall_tangential_fcm(g, sp_), sgn * ey, a, mu)
        return widx, wall_fcm

    # -------------------------------------------------------------- assembly
    def _pattern(self, widx):
        """The shared pattern: block keys (row, column) of the pair blocks (16 each), wall blocks (4)
        and all 2N diagonal blocks, each block's place among the sorted distinct keys, and the CSR
        layout of those 3 x 3 blocks (rows in order, columns sorted within a row, as scipy's BSR to
        CSR)."""
        torch = _torch()
        n, nb_, dev = self.n, 2 * self.n, self.device
        base = torch.stack([self.i, self.j, n + self.i, n + self.j], 1)
        wall = torch.stack([widx, n + widx], 1)
        diag = torch.arange(nb_, device=dev)
        rows = torch.cat([base.repeat_interleave(4, 1).reshape(-1), wall.repeat_interleave(2, 1).reshape(-1), diag])
        cols = torch.cat([base.repeat(1, 4).reshape(-1), wall.repeat(1, 2).reshape(-1), diag])
        uniq, self._slot = torch.unique(rows * nb_ + cols, sorted=True, return_inverse=True)
        self._nblocks = nblk = len(uniq)
        brow, bcol = uniq // nb_, uniq % nb_
        bptr = torch.searchsorted(brow, torch.arange(nb_ + 1, device=dev))
        count = (bptr[1:] - bptr[:-1])[brow]                          # blocks in each block's row
        local = torch.arange(nblk, device=dev) - bptr[brow]
        a = torch.arange(3, device=dev)
        # entry (block k, a, b) -> 9 bptr[row] + a 3 count + 3 local + b
        self._place = (9 * bptr[brow][:, None, None] + 3 * a[None, :, None] * count[:, None, None]
                       + 3 * local[:, None, None] + a[None, None, :]).reshape(-1)
        self._col = torch.empty(9 * nblk, dtype=torch.int64, device=dev)
        self._col[self._place] = (3 * bcol[:, None, None] + a[None, None, :]).expand(nblk, 3, 3).reshape(-1)
        rowcount = bptr[1:] - bptr[:-1]
        self._crow = torch.cat([(9 * bptr[:-1, None] + 3 * a[None, :] * rowcount[:, None]).reshape(-1),
                                9 * bptr[-1:]])
        self._row = torch.repeat_interleave(torch.arange(6 * n, device=dev), self._crow[1:] - self._crow[:-1])

    def _values(self, pair_blocks, wall_blocks, diagonal=None):
        """CSR values (in the pattern's layout) of pair blocks (P, 4, 4, 3, 3), wall blocks
        (2, M, 2, 2, 3, 3) and, if given, the diagonal (6N,)."""
        torch = _torch()
        nb_ = 2 * self.n
        diag = torch.zeros((nb_, 3, 3), dtype=torch.float64, device=self.device)
        if diagonal is not None:
            a = torch.arange(3, device=self.device)
            diag[:, a, a] = diagonal.reshape(nb_, 3)
        vals = torch.cat([pair_blocks.reshape(-1, 9), wall_blocks.sum(0).reshape(-1, 9), diag.reshape(-1, 9)])
        summed = torch.zeros((self._nblocks, 9), dtype=torch.float64, device=self.device).index_add_(0, self._slot, vals)
        out = torch.empty(9 * self._nblocks, dtype=torch.float64, device=self.device)
        out[self._place] = summed.reshape(-1)
        return out

    def _chebyshev_parts(self, accuracy):
        """d = diag(R~ + R_lub)^-1/2, A = D (R~ + R_lub) D and its interval [lo, hi] (Gershgorin
        above, min free_i d_i^2 below), as LubricationOperator.chebyshev_parts."""
        torch = _torch()
        full, row, col = self._full_values, self._row, self._col
        on = col == row
        diag = torch.zeros(6 * self.n, dtype=torch.float64, device=self.device)
        diag[row[on]] = full[on]
        self._d = 1.0 / diag.sqrt()
        scaled = full * self._d[row] * self._d[col]
        rowsum = torch.zeros_like(diag).index_add_(0, row, scaled.abs())
        self.lo, self.hi = float((self._free / diag).min()), float(rowsum.max())
        self.degree = chebyshev_degree(self.hi / self.lo, accuracy)
        self._model = _csr(self._crow, self._col, self._model_values, 6 * self.n)
        self._scaled = _csr(self._crow, self._col, scaled, 6 * self.n)

    def near_field(self):
        """(R~, R~ + R_lub) downloaded as scipy CSR matrices (the multigrid preconditioner's input)."""
        import scipy.sparse as sp

        crow, col = self._crow.cpu().numpy(), self._col.cpu().numpy()
        return tuple(sp.csr_matrix((v.cpu().numpy(), col, crow), shape=(6 * self.n, 6 * self.n))
                     for v in (self._model_values, self._full_values))

    def matrix(self):
        """R_lub as a scipy CSR matrix (downloaded; for checks)."""
        import scipy.sparse as sp

        return sp.csr_matrix((self._matrix.values().cpu().numpy(), self._col.cpu().numpy(),
                              self._crow.cpu().numpy()), shape=(6 * self.n, 6 * self.n))

    # -------------------------------------------------------------- use
    @property
    def active(self):
        return self._active

    def _up(self, x):
        return _torch().as_tensor(np.ascontiguousarray(x, dtype=np.float64), device=self.device)

    def resistance(self, x):
        """R_lub x (so F_lub, T_lub = -R_lub x)."""
        return (self._matrix @ self._up(x)).cpu().numpy()

    def _chebyshev(self, y):
        scaled = self._scaled
        b = self._d * (self._model @ self._up(y))
        x = chebyshev_solve(lambda v: scaled @ v, b, self.lo, self.hi, self.degree)
        return (self._d * x).cpu().numpy()

    def stresslets(self, velocities, rotations):
        """The lubrication stress (N, 3, 3) of these velocities and rotation rates (N, 3), as
        LubricationOperator.stresslets: -1/2 d (x) F_i on both spheres of a pair, -d (x) F at a wall."""
        torch = _torch()
        u, w = self._up(velocities).reshape(self.n, 3), self._up(rotations).reshape(self.n, 3)
        s = torch.zeros((self.n, 3, 3), dtype=torch.float64, device=self.device)
        i, j = self.i, self.j
        if len(i):
            v = torch.stack([u[i], u[j], w[i], w[j]], 1)
            fi = -torch.einsum("pbkm,pbm->pk", self.pair_blocks[:, 0], v)
            sp_ = -0.5 * self.dpair[:, :, None] * fi[:, None, :]
            s.index_add_(0, i, sp_)
            s.index_add_(0, j, sp_)
        k = self.wall_idx
        if len(k):
            v = torch.stack([u[k], w[k]], 1)
            f_lo, f_hi = (-torch.einsum("pbkm,pbm->pk", self.wall_blocks[side, :, 0], v) for side in range(2))
            s[k, 1, :] -= self.dwall[0][:, None] * f_lo - self.dwall[1][:, None] * f_hi
        return s.cpu().numpy()
