"""Force effects of the FCM dynamics: each one registered class with everything the step needs of it.

An effect supplies, for the positions it is given,

- ``__call__(pos, forces, stress) -> active``: its forces (added into ``forces``) and their
  stress (into ``stress``) for the velocity evaluation;
- ``linearise(y, stiff)``: its forces at ``y`` into ``stiff.forces`` and its normal stiffness
  B = -dF/dY into ``stiff`` (``Stiffness``: per listed pair a unit vector and a stiffness, per
  particle a wall-normal stiffness), which the IMEX Newton step of ``particles.motion.newton`` solves
  with;
- ``guard(pos, disp, h, mobility) -> ratio``: its term of the step guard (> 1 refuses the step):
  how far a displacement moves particles into its force range against what the step may, and
  h k m against the AB2 stability bound (m = ``mobility``; 0 with the IMEX scheme);
- ``on_device(device)``: its torch counterpart (the same three duties on tensors), for
  ``backend = "torch"``.

The registry: a class decorated with :func:`register` names the scene ``effects = [...]`` key it
answers to (``name``) and the SimConfig fields it reads (``parameters``), and builds its objects
for a run (``build``). The scene's list of allowed effects (particles.motion.dynamics.EFFECTS) and the
step's sum come from the registry, in the order of registration (pair contact, then wall contact,
then the rest), so a new effect is one class, not an edit of the guard, the Newton step, the
evaluation or the validation.

:class:`OneBodyEffect` is the base of a force on each particle alone (a body force, a soft wall):
one plain-arithmetic law ``law(x, y, z, a, p) -> (f_x, f_y, f_z, k_y)`` (k_y = -dF_y/dy), compiled
by Numba for the CPU kernels and evaluated on tensors by particles.backends.torch_effects, as
particles.motion.contact.contact_law is for the contacts.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..fcm.box import Box, image_component, min_image
from .contact import R_REF_FACTOR, contact_force_stiffness, pair_contact_forces, wall_contact_forces
from ..errors import BackendError
from .newton import Stiffness

__all__ = ["Stiffness", "ForceEffect", "OneBodyEffect", "PairContact", "WallContact", "FORCE_EFFECTS", "register",
           "unregister", "build_force_effects"]

#: Scene effect name -> its registered ForceEffect class, in the order the step sums them.
FORCE_EFFECTS = {}
#: Scene effects that are no force effect (the walls of the box, the FCM solve's stresslets and lubrication).
STRUCTURAL_EFFECTS = ("walls", "stresslets", "lubrication")
#: Called after each registration (particles.motion.dynamics refreshes the allowed scene effects).
_ON_REGISTER = []


def register(cls):
    """Class decorator: add a ForceEffect subclass to the registry under its scene name ``cls.name``."""
    name = getattr(cls, "name", None)
    if not (isinstance(name, str) and name.isidentifier()):
        raise ValueError(f"effect class {cls.__name__}: name {name!r}; allowed: an identifier (the scene key)")
    if name in STRUCTURAL_EFFECTS:
        raise ValueError(f"effect {name!r} is a scene effect of the solve, not a force effect; allowed: another name")
    if name in FORCE_EFFECTS and FORCE_EFFECTS[name] is not cls:
        raise ValueError(f"effect {name!r} is registered already ({FORCE_EFFECTS[name].__name__})")
    FORCE_EFFECTS[name] = cls
    for hook in _ON_REGISTER:
        hook()
    return cls


def unregister(name):
    """Take effect ``name`` out of the registry again (a test's own effect)."""
    FORCE_EFFECTS.pop(name, None)
    for hook in _ON_REGISTER:
        hook()


def parameter_values(cls, config):
    """{name: value} of the class's ``parameters``: the config's field of that name, else the class default."""
    return {k: getattr(config, k, default) for k, default in cls.parameters.items()}


class ForceEffect:
    """Base of a registered force effect (see the module docstring): ``name`` (the scene key),
    ``parameters`` ({SimConfig field: default}) and ``build``; instances do ``__call__``, ``linearise``,
    ``guard`` and ``on_device``."""

    name = None
    parameters = {}

    @classmethod
    def build(cls, config, radii, nlist):
        """The effect's objects for a run of ``config`` (default: one, made from its parameters)."""
        return [cls(radii, **parameter_values(cls, config))]

    def on_device(self, device):
        raise BackendError(f"effect {self.name!r} has no torch implementation (allowed with backend 'torch': "
                           f"{', '.join(torch_effect_names())}; or backend 'numba')")


def torch_effect_names():
    """The registered effects that run on the torch backend."""
    return [n for n, c in FORCE_EFFECTS.items() if c.on_device is not ForceEffect.on_device]


@numba.njit(cache=True)
def wall_force_stiffness(d, a, f_ref, r_ref_factor):
    """Mirror-image wall law at centre-wall distance d: (|F| = f(2 d), |d f(2 d) / dd|)."""
    f, k = contact_force_stiffness(2.0 * d, a, f_ref, r_ref_factor)
    return f, 2.0 * k


@numba.njit(cache=True)
def _linearise_pairs(y, radii, lengths, periodic, pairs, npairs, f_ref, r_ref_factor, forces, unit, kn):
    """Eq. 1 pair forces at ``y`` and the normal stiffness kn (unit vector unit) of every listed
    pair; the tangential part f / r of the stiffness is dropped."""
    d = np.empty(3)
    for p in range(npairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        r2 = min_image(y, i, y, j, lengths, periodic, d)
        abar = 0.5 * (radii[i] + radii[j])
        kn[p] = 0.0
        if r2 >= (r_ref_factor * abar) ** 2:
            continue
        r = math.sqrt(r2)
        f, kn[p] = contact_force_stiffness(r, abar, f_ref, r_ref_factor)
        for k in range(3):
            unit[p, k] = d[k] / r
            forces[i, k] += f * d[k] / r
            forces[j, k] -= f * d[k] / r


@numba.njit(cache=True)
def _linearise_walls(y, radii, ly, f_ref, r_ref_factor, forces, kw):
    """Mirror-image wall forces at ``y`` and their wall-normal stiffness kw."""
    for i in range(y.shape[0]):
        a = radii[i]
        f_lo, k_lo = wall_force_stiffness(y[i, 1], a, f_ref, r_ref_factor)
        f_hi, k_hi = wall_force_stiffness(ly - y[i, 1], a, f_ref, r_ref_factor)
        forces[i, 1] += f_lo - f_hi
        kw[i] = k_lo + k_hi


@numba.njit(cache=True)
def _guard_pairs(pos, disp, radii, lengths, periodic, pairs, npairs, width_pair, frac, h, f_ref, mobility):
    """Largest of (approach / allowed) over pairs that end inside the force range, and of h k m
    over active contacts (k the free-draining relative stiffness of Eq. 1)."""
    worst = 0.0
    r_ref_factor = 2.0 + width_pair
    for p in range(npairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        r2 = 0.0
        rn2 = 0.0
        for k in range(3):
            dk = image_component(pos[i, k] - pos[j, k], lengths[k], periodic[k])
            dn = dk + disp[i, k] - disp[j, k]
            r2 += dk * dk
            rn2 += dn * dn
        abar = 0.5 * (radii[i] + radii[j])
        r_ref = r_ref_factor * abar
        if rn2 < r_ref * r_ref:
            approach = math.sqrt(r2) - math.sqrt(rn2)
            worst = max(worst, approach / (frac * width_pair * abar))
        r2 = min(r2, rn2)
        if r2 < r_ref * r_ref:
            dfdr = contact_force_stiffness(math.sqrt(r2), abar, f_ref, r_ref_factor)[1]
            k_rel = dfdr * (1.0 / radii[i] + 1.0 / radii[j]) / (6.0 * math.pi)
            worst = max(worst, h * k_rel * mobility)
    return worst


@numba.njit(cache=True)
def _guard_walls(pos, disp, radii, ly, width_pair, frac, h, f_ref, mobility):
    """The same for the walls (force range 1.005 a_i, allowance ``frac`` x 0.005 a_i)."""
    worst = 0.0
    width_wall = 0.5 * width_pair
    r_ref_factor = 2.0 + width_pair
    for i in range(pos.shape[0]):
        a = radii[i]
        zone = (1.0 + width_wall) * a
        y_new = pos[i, 1] + disp[i, 1]
        if y_new < zone and disp[i, 1] < 0.0:
            worst = max(worst, -disp[i, 1] / (frac * width_wall * a))
        if ly - y_new < zone and disp[i, 1] > 0.0:
            worst = max(worst, disp[i, 1] / (frac * width_wall * a))
        d = min(pos[i, 1], ly - pos[i, 1], y_new, ly - y_new)
        if d < zone:
            dfdd = wall_force_stiffness(d, a, f_ref, r_ref_factor)[1]
            worst = max(worst, h * dfdd / (6.0 * math.pi * a) * mobility)
    return worst


@register
class PairContact(ForceEffect):
    """Eq. 1 between all pairs of the neighbour list (``nlist``, shared with the step); with walls, the
    scene's ``contact`` also makes the mirror-image :class:`WallContact`."""

    name = "contact"
    parameters = {"f_ref": None, "guard_fraction": 1.0}

    @classmethod
    def build(cls, config, radii, nlist):
        gf = getattr(config, "guard_fraction", 1.0)
        out = [cls(radii, config.lengths, config.box.periodic, nlist, config.f_ref, gf)]
        if config.walls:
            out.append(WallContact(radii, config.H_y, config.f_ref, gf))
        return out

    def __init__(self, radii, lengths, periodic, nlist, f_ref, guard_fraction=1.0):
        self.box = Box.from_lengths(lengths, walls=not periodic[1])
        self.radii, self.lengths, self.periodic = radii, lengths, self.box.periodic
        self.nlist, self.f_ref, self.guard_fraction = nlist, f_ref, guard_fraction

    def __call__(self, pos, forces, stress):
        nl = self.nlist
        return pair_contact_forces(pos, self.radii, self.lengths, self.periodic, nl.pairs, nl.npairs,
                                   self.f_ref, R_REF_FACTOR, forces, stress)

    def linearise(self, y, stiff):
        nl = self.nlist
        _linearise_pairs(y, self.radii, self.lengths, self.periodic, nl.pairs, nl.npairs, self.f_ref,
                         R_REF_FACTOR, stiff.forces, stiff.unit, stiff.kn)

    def guard(self, pos, disp, h, mobility):
        nl = self.nlist
        return _guard_pairs(pos, disp, self.radii, self.lengths, self.periodic, nl.pairs, nl.npairs,
                            R_REF_FACTOR - 2.0, self.guard_fraction, h, self.f_ref, mobility)

    def on_device(self, device):
        from ..backends.torch_effects import TorchPairContact

        return TorchPairContact(self, device)


class WallContact(ForceEffect):
    """Eq. 1 with the mirror image in the walls y = 0 and y = H_y (made by the scene's ``contact``)."""

    name = "wall_contact"

    def __init__(self, radii, ly, f_ref, guard_fraction=1.0):
        self.radii, self.ly, self.f_ref, self.guard_fraction = radii, float(ly), f_ref, guard_fraction

    def __call__(self, pos, forces, stress):
        return wall_contact_forces(pos, self.radii, self.ly, self.f_ref, R_REF_FACTOR, forces, stress)

    def linearise(self, y, stiff):
        _linearise_walls(y, self.radii, self.ly, self.f_ref, R_REF_FACTOR, stiff.forces, stiff.kw)

    def guard(self, pos, disp, h, mobility):
        return _guard_walls(pos, disp, self.radii, self.ly, R_REF_FACTOR - 2.0, self.guard_fraction, h,
                            self.f_ref, mobility)

    def on_device(self, device):
        from ..backends.torch_effects import TorchWallContact

        return TorchWallContact(self, device)


_ONE_BODY_KERNELS = {}


def _one_body_kernels(law_py):
    """(forces, linearise, guard) Numba kernels of a one-body law (compiled once per law and process)."""
    if law_py in _ONE_BODY_KERNELS:
        return _ONE_BODY_KERNELS[law_py]
    law = numba.njit(inline="always")(law_py)

    @numba.njit
    def forces_kernel(pos, radii, p, forces):
        for i in range(pos.shape[0]):
            fx, fy, fz, _ = law(pos[i, 0], pos[i, 1], pos[i, 2], radii[i], p)
            forces[i, 0] += fx
            forces[i, 1] += fy
            forces[i, 2] += fz

    @numba.njit
    def linearise_kernel(y, radii, p, forces, kw):
        for i in range(y.shape[0]):
            fx, fy, fz, k = law(y[i, 0], y[i, 1], y[i, 2], radii[i], p)
            forces[i, 0] += fx
            forces[i, 1] += fy
            forces[i, 2] += fz
            kw[i] += k

    @numba.njit
    def guard_kernel(pos, disp, radii, p, h, mobility):
        worst = 0.0
        for i in range(pos.shape[0]):
            k0 = law(pos[i, 0], pos[i, 1], pos[i, 2], radii[i], p)[3]
            k1 = law(pos[i, 0] + disp[i, 0], pos[i, 1] + disp[i, 1], pos[i, 2] + disp[i, 2], radii[i], p)[3]
            worst = max(worst, h * max(k0, k1) / (6.0 * math.pi * radii[i]) * mobility)
        return worst

    _ONE_BODY_KERNELS[law_py] = out = (forces_kernel, linearise_kernel, guard_kernel)
    return out


class OneBodyEffect(ForceEffect):
    """A force on each particle alone, from one law: subclasses set ``name``, ``parameters`` (in the
    order of the law's ``p``) and the static method ``law(x, y, z, a, p) -> (f_x, f_y, f_z, k_y)``:
    the force on a particle of radius a centred at (x, y, z) and its wall-normal stiffness
    k_y = -dF_y/dy (>= 0 for a restoring force; the IMEX Newton step takes it implicitly, the
    explicit scheme's guard bounds h k_y m / (6 pi a) by 1). Plain arithmetic (no branches, no math
    module: write a cut-off as (g + |g|) / 2), so that the same source runs on Numba scalars (the
    CPU kernels) and on torch tensors (particles.backends.torch_effects.TorchOneBody). No contact stress, no
    contacts counted."""

    @staticmethod
    def law(x, y, z, a, p):
        """(f_x, f_y, f_z, k_y); every registered OneBodyEffect defines it (this base has no law)."""
        raise NotImplementedError("a OneBodyEffect subclass must define its law(x, y, z, a, p)")

    def __init__(self, radii, **params):
        self.radii = np.ascontiguousarray(radii, dtype=np.float64)
        self.params = tuple(float(params[k]) for k in self.parameters)
        self._kernels = _one_body_kernels(type(self).law)

    def __call__(self, pos, forces, stress):
        self._kernels[0](pos, self.radii, self.params, forces)
        return 0

    def linearise(self, y, stiff):
        self._kernels[1](y, self.radii, self.params, stiff.forces, stiff.kw)

    def guard(self, pos, disp, h, mobility):
        return self._kernels[2](pos, disp, self.radii, self.params, h, mobility)

    def on_device(self, device):
        from ..backends.torch_effects import TorchOneBody

        return TorchOneBody(self, device)


def build_force_effects(config, radii, nlist):
    """The force effects a scene names, in the registry's order."""
    effects = []
    for name, cls in FORCE_EFFECTS.items():
        if name in config.effects:
            effects.extend(cls.build(config, radii, nlist))
    return effects
