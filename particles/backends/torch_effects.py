"""The force effects and the IMEX Newton step on torch: the contact side of a ``backend="torch"`` step.

With the torch backend the whole per-step work runs on the backend's device (docs/backends.md):
the FCM solve (particles.backends.torch_fcm) and, here, the contact forces of Eq. 1 and their stress, the
normal stiffness, the step guard, the closest approaches and the IMEX Newton step with its
block-Jacobi preconditioned, inexact CG. The arithmetic is that of the Numba effects
(particles.motion.effects, particles.motion.newton): the same law (particles.motion.contact.contact_law, applied here to
tensors) and minimum image (particles.Box.minimum_image), written as whole-array operations over the pair list:
per-pair quantities in one pass, the forces on the particles by ``index_add_`` (atomic on
CUDA, so the last bits may change from run to run there; deterministic on the CPU).

What stays on the host: the neighbour list (a build is O(N) and comes every several steps; the
pairs are uploaded once per build) and the step bookkeeping (State, AB2/SBDF2 coefficients,
subdivision). Per step the host and the device exchange only (N, 3) arrays: positions, forces,
displacements. Contacts always run in float64, also with ``precision = "float32"``: the Newton
tolerance is 1e-8 a, out of float32's reach.

Each effect of particles.motion.effects has its device counterpart here (``effect.on_device``,
:func:`device_effects`; :class:`TorchOneBody` for every one-body law), with the same three duties on tensors: ``__call__(pos, forces, stress) -> active``,
``linearise(y, stiff)``, ``guard(pos, disp, h, mobility) -> ratio``, and ``min_gap(pos)``.
"""

from __future__ import annotations

import math

import numpy as np

from ..motion.contact import R_REF_FACTOR, contact_law
from ..motion.newton import newton_loop

__all__ = ["TorchStiffness", "TorchPairContact", "TorchWallContact", "TorchOneBody", "device_effects",
           "to_device", "device_effect_forces", "imex_newton_torch"]


def _torch():
    import torch

    return torch


class TorchStiffness:
    """Forces and the linearised normal stiffness of the effects at one set of positions (tensors)."""

    def __init__(self, n, npairs, device):
        torch = _torch()
        f64 = torch.float64
        self.forces = torch.zeros((n, 3), dtype=f64, device=device)
        self.unit = torch.zeros((max(npairs, 1), 3), dtype=f64, device=device)
        self.kn = torch.zeros(max(npairs, 1), dtype=f64, device=device)
        self.kw = torch.zeros(n, dtype=f64, device=device)

    def reset(self):
        self.forces.zero_()
        self.kn.zero_()
        self.kw.zero_()


class _DeviceEffect:
    """The parts every device effect shares: its host effect, the device and the radii there."""

    def __init__(self, effect, device):
        self.effect, self.device = effect, device
        self.radii = _torch().as_tensor(np.asarray(effect.radii, np.float64), device=device)
        self.f_ref, self.guard_fraction = float(effect.f_ref), float(effect.guard_fraction)


class TorchPairContact(_DeviceEffect):
    """particles.motion.effects.PairContact on torch: Eq. 1 between the pairs of the (host) neighbour list."""

    name = "contact"

    def __init__(self, effect, device):
        super().__init__(effect, device)
        self.box = effect.box
        self._build = None

    def _pairs(self):
        """(i, j, abar) of the listed pairs, uploaded once per neighbour-list build."""
        nl = self.effect.nlist
        key = (nl.builds, nl.npairs, id(nl.pairs))
        if self._build != key:
            torch = _torch()
            pairs = torch.as_tensor(np.ascontiguousarray(nl.pairs[:nl.npairs]), device=self.device)
            self._i, self._j = pairs[:, 0].contiguous(), pairs[:, 1].contiguous()
            self._abar = 0.5 * (self.radii[self._i] + self.radii[self._j])
            self._build = key
        return self._i, self._j, self._abar

    def _separation(self, a, i, j):
        """a[i] - a[j], minimum image along the periodic axes (particles.Box.minimum_image)."""
        return self.box.minimum_image(a[i] - a[j], copy=False)

    def __call__(self, pos, forces, stress):
        i, j, abar = self._pairs()
        d = self._separation(pos, i, j)
        r = d.square().sum(1).sqrt()
        fmag, _ = contact_law(r, abar, self.f_ref, R_REF_FACTOR)
        active = fmag > 0
        if not bool(active.any()):
            return 0
        i, j, d, r, fmag = i[active], j[active], d[active], r[active], fmag[active]
        fk = (fmag / r)[:, None] * d                                   # force on i
        forces.index_add_(0, i, fk)
        forces.index_add_(0, j, -fk)
        s = (-0.5 * d[:, :, None] * fk[:, None, :]).reshape(-1, 9)    # stress[., m, k] += -d_m f_k / 2
        flat = stress.view(-1, 9)
        flat.index_add_(0, i, s)
        flat.index_add_(0, j, s)
        return int(i.shape[0])

    def linearise(self, y, stiff):
        i, j, abar = self._pairs()
        if i.shape[0] == 0:
            return
        d = self._separation(y, i, j)
        r = d.square().sum(1).sqrt()
        f, kn = contact_law(r, abar, self.f_ref, R_REF_FACTOR)
        unit = d / r[:, None]           # used only where kn > 0 (the Newton CG skips the others)
        stiff.unit[: i.shape[0]] = unit
        stiff.kn[: i.shape[0]] = kn
        fk = f[:, None] * unit
        stiff.forces.index_add_(0, i, fk)
        stiff.forces.index_add_(0, j, -fk)

    def guard(self, pos, disp, h, mobility):
        torch = _torch()
        i, j, abar = self._pairs()
        if i.shape[0] == 0:
            return 0.0
        width = R_REF_FACTOR - 2.0
        d = self._separation(pos, i, j)
        dn = d + disp[i] - disp[j]
        r2, rn2 = d.square().sum(1), dn.square().sum(1)
        r_ref2 = ((2.0 + width) * abar) ** 2
        approach = (r2.sqrt() - rn2.sqrt()) / (self.guard_fraction * width * abar)
        worst = torch.where(rn2 < r_ref2, approach, torch.zeros_like(approach)).max()
        rmin2 = torch.minimum(r2, rn2)
        _, dfdr = contact_law(rmin2.sqrt(), abar, self.f_ref, 2.0 + width)
        k_rel = dfdr * (1.0 / self.radii[i] + 1.0 / self.radii[j]) / (6.0 * math.pi)
        worst = torch.maximum(worst, (h * mobility * k_rel).max())
        return max(float(worst), 0.0)

    def min_gap(self, pos):
        """min over the listed pairs of r / (a_i + a_j) (inf without pairs)."""
        i, j, _ = self._pairs()
        if i.shape[0] == 0:
            return math.inf
        r = self._separation(pos, i, j).square().sum(1).sqrt()
        return float((r / (self.radii[i] + self.radii[j])).min())


class TorchWallContact(_DeviceEffect):
    """particles.motion.effects.WallContact on torch: the mirror image in the walls y = 0 and y = H_y."""

    name = "wall_contact"

    def __init__(self, effect, device):
        super().__init__(effect, device)
        self.ly = float(effect.ly)

    def _wall(self, dist):
        f, k = contact_law(2.0 * dist, self.radii, self.f_ref, R_REF_FACTOR)
        return f, 2.0 * k

    def __call__(self, pos, forces, stress):
        y = pos[:, 1]
        f_lo, _ = self._wall(y)
        f_hi, _ = self._wall(self.ly - y)
        forces[:, 1] += f_lo - f_hi
        stress[:, 1, 1] -= y * f_lo + (self.ly - y) * f_hi
        return int((f_lo > 0).sum()) + int((f_hi > 0).sum())

    def linearise(self, y, stiff):
        f_lo, k_lo = self._wall(y[:, 1])
        f_hi, k_hi = self._wall(self.ly - y[:, 1])
        stiff.forces[:, 1] += f_lo - f_hi
        stiff.kw.copy_(k_lo + k_hi)

    def guard(self, pos, disp, h, mobility):
        torch = _torch()
        a = self.radii
        width_wall = 0.5 * (R_REF_FACTOR - 2.0)
        zone = (1.0 + width_wall) * a
        allow = self.guard_fraction * width_wall * a
        y, dy = pos[:, 1], disp[:, 1]
        y_new = y + dy
        zero = torch.zeros_like(y)
        worst = torch.where((y_new < zone) & (dy < 0), -dy / allow, zero).max()
        worst = torch.maximum(worst, torch.where((self.ly - y_new < zone) & (dy > 0), dy / allow, zero).max())
        d = torch.minimum(torch.minimum(y, self.ly - y), torch.minimum(y_new, self.ly - y_new))
        _, dfdd = self._wall(d)
        worst = torch.maximum(worst, torch.where(d < zone, h * dfdd / (6.0 * math.pi * a) * mobility, zero).max())
        return max(float(worst), 0.0)

    def min_gap(self, pos):
        """min over particles of the centre-wall distance / a_i."""
        y = pos[:, 1]
        return float((_torch().minimum(y, self.ly - y) / self.radii).min())


class TorchOneBody:
    """particles.motion.effects.OneBodyEffect on torch: the effect's own ``law`` evaluated on tensors."""

    def __init__(self, effect, device):
        self.effect, self.device, self.name = effect, device, effect.name
        self.radii = _torch().as_tensor(np.asarray(effect.radii, np.float64), device=device)
        self.law, self.params = type(effect).law, effect.params

    def _law(self, pos):
        """(f_x, f_y, f_z, k_y) of the law at ``pos``, each an (N,) tensor."""
        out = self.law(pos[:, 0], pos[:, 1], pos[:, 2], self.radii, self.params)
        torch = _torch()
        return [v if torch.is_tensor(v) else torch.full_like(self.radii, float(v)) for v in out]

    def __call__(self, pos, forces, stress):
        fx, fy, fz, _ = self._law(pos)
        forces += _torch().stack((fx, fy, fz), 1)
        return 0

    def linearise(self, y, stiff):
        fx, fy, fz, k = self._law(y)
        stiff.forces += _torch().stack((fx, fy, fz), 1)
        stiff.kw += k

    def guard(self, pos, disp, h, mobility):
        torch = _torch()
        k = torch.maximum(self._law(pos)[3], self._law(pos + disp)[3])
        return max(float((h * k / (6.0 * math.pi * self.radii) * mobility).max()), 0.0)

    def min_gap(self, pos):
        return math.inf


def to_device(a, device):
    """float64 tensor of the array ``a`` on ``device``."""
    return _torch().as_tensor(np.ascontiguousarray(a, dtype=np.float64), device=device)


def device_effect_forces(effects, p, device):
    """(forces (N, 3), their stress (N, 3, 3) as NumPy arrays, active contacts) of the device
    ``effects`` at the positions ``p`` (a tensor on ``device``)."""
    torch = _torch()
    n = p.shape[0]
    forces = torch.zeros((n, 3), dtype=torch.float64, device=device)
    stress = torch.zeros((n, 3, 3), dtype=torch.float64, device=device)
    contacts = sum(effect(p, forces, stress) for effect in effects)
    return forces.cpu().numpy(), stress.cpu().numpy(), contacts


def device_effects(effects, device):
    """The torch counterparts of particles.motion.effects' effects (``effect.on_device``), in the same order.
    An effect without one is a one-line BackendError before work, naming the backend that runs it."""
    return [e.on_device(device) for e in effects]


def _newton_correction(d, rhs, alpha, h, drag, stiff, pairs, tol, cg_max, eta):
    """particles.motion.newton._newton_correction on tensors: one block-Jacobi preconditioned, inexact
    CG correction of  alpha d - h M0 F_c(pos + d) = rhs, added to d. Returns (largest |correction|,
    CG iterations)."""
    torch = _torch()
    diag_m = alpha * drag
    r = h * stiff.forces - drag[:, None] * (alpha * d - rhs)           # -g
    blk = torch.zeros((d.shape[0], 3, 3), dtype=d.dtype, device=d.device)
    idx = torch.arange(3, device=d.device)
    blk[:, idx, idx] = diag_m[:, None]
    blk[:, 1, 1] += h * stiff.kw
    ai = aj = au = akn = None
    if pairs is not None:
        i, j = pairs
        np_ = i.shape[0]
        act = stiff.kn[:np_] != 0
        ai, aj, au, akn = i[act], j[act], stiff.unit[:np_][act], stiff.kn[:np_][act]
        c = (h * akn)[:, None, None] * au[:, :, None] * au[:, None, :]
        flat = blk.view(-1, 9)
        flat.index_add_(0, ai, c.reshape(-1, 9))
        flat.index_add_(0, aj, c.reshape(-1, 9))
    pinv = torch.linalg.inv(blk)          # batched 3 x 3 (the Numba step writes out the adjugate)
    kw_h = h * stiff.kw
    hkn = None if akn is None else h * akn

    def apply(x):
        out = diag_m[:, None] * x
        out[:, 1] += kw_h * x[:, 1]
        if ai is not None and ai.shape[0]:
            s = hkn * (au * (x[ai] - x[aj])).sum(1)
            contrib = s[:, None] * au
            out.index_add_(0, ai, contrib)
            out.index_add_(0, aj, -contrib)
        return out

    def precondition(res):
        return torch.bmm(pinv, res[:, :, None])[:, :, 0]

    x = torch.zeros_like(d)
    z = precondition(r)
    q = z.clone()
    rr = float((r * r).sum())
    rz = (r * z).sum()
    target = max((1e-3 * tol * alpha * float(drag.min())) ** 2, eta * eta * rr)
    cg_total = 0
    for _ in range(cg_max):
        if rr <= target:
            break
        ap = apply(q)
        step = rz / (q * ap).sum()
        x += step * q
        r -= step * ap
        z = precondition(r)
        rr = float((r * r).sum())
        rz_new = (r * z).sum()
        q = z + (rz_new / rz) * q
        rz = rz_new
        cg_total += 1
    d += x
    return float(x.abs().max()), cg_total


def imex_newton_torch(effects, pos, rhs, alpha, h, radii, tol, newton_max, cg_max, eta=1e-2):
    """particles.motion.newton.imex_newton on the device effects: Newton for  alpha d - h M0 F_c(pos + d)
    = rhs. ``pos``, ``rhs``, ``radii``: float64 tensors on the effects' device. Returns (d, Newton
    iterations, CG iterations, converged)."""
    drag = 6.0 * math.pi * radii
    pair = next((e for e in effects if isinstance(e, TorchPairContact)), None)
    pairs = None
    npairs = 0
    if pair is not None:
        i, j, _ = pair._pairs()
        pairs, npairs = (i, j), int(i.shape[0])
    return newton_loop(
        effects, pos, TorchStiffness(pos.shape[0], npairs, pos.device),
        lambda stiff: (rhs + h * stiff.forces / drag[:, None]) / alpha,
        lambda d, stiff: _newton_correction(d, rhs, alpha, h, drag, stiff, pairs, tol, cg_max, eta),
        tol, newton_max)
