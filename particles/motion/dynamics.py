"""FCM dynamics of a suspension in a pressure-driven channel: effects, integrator, driver.

Recipe (paper Sec. 2): composition and random start (``initial``), then the
overdamped motion dY_n/dt = V_n with V_n from the FCM mobility problem driven by
the body force f^D e_z on the fluid and the particle forces of the scene's
effects. Only the effects a scene names are built:

- ``walls``      no-slip walls at y = 0, H_y (otherwise triply periodic) and, with
                 ``contact``, the mirror-image wall contact of Eq. 1;
- ``contact``    Eq. 1 pair forces on a Verlet list (``cells``);
- ``stresslets`` the rigid-particle stresslets of the mobility solve.

Each force effect is one object (``particles.motion.effects``) that supplies its forces and
contact stress (``effect(positions, forces, stress) -> active``), its linearised
stiffness for the IMEX Newton step (``linearise``) and its term of the step guard
(``guard``); the velocity function sums the effects it was given and calls
``mobility.solve`` once (``rotations=False``: the dynamics uses velocities and stresslets
only), and the guard and the Newton step sum the same effects.

Integrator: variable-step second-order Adams-Bashforth,

    Y^{n+1} = Y^n + h [ (1 + h/(2 h')) V^n - h/(2 h') V^{n-1} ],

(h' the previous step, Euler for the first), one mobility solve per step.
Step sizes grow by at most a factor 2 from one (sub)step to the next, which
keeps the variable-step coefficients bounded. Guard: a proposed displacement is refused if some pair would end inside the
contact range R_ref = 2.01 abar after approaching by more than ``guard_fraction``
of that range's width 0.01 abar (or a particle would end inside the wall range
1.005 a_i after approaching the wall by more than ``guard_fraction`` 0.005 a_i):
a step is also refused when h k m > 1 for some active contact, with k the
free-draining relative stiffness of Eq. 1 at its present separation and m =
``contact_mobility`` (0.35: the FCM relative mobility of two touching spheres
along their line of centres, monopoles only; stresslets lower it to 0.24), which
is the stability bound of AB2 for the stiff contact modes. A refused step is
subdivided by halves, up to 2^max_subdivisions pieces, and the
run stops with :class:`GuardError` if even that is not enough.

Stiff contacts (``contact_scheme = "imex"``, the default): the stiffness rule
above caps an explicit step at h < 1 / (k m), about 1e-3 for the pairs a dense
suspension keeps at contact, a quarter of the usual scene step. The IMEX scheme
splits the velocity into V = E + M0 F_c, with M0 = diag(1/(6 pi a_i)) the
free-draining mobility and E = V - M0 F_c the rest of the FCM response (the
hydrodynamic interactions, including those of the contact forces), and takes the
stiff local part implicitly: the variable-step second-order IMEX BDF2 (SBDF2),

    ((1 + 2w) / (1 + w)) d - (w^2 / (1 + w)) d' = h [(1 + w) E^n - w E^(n-1)] + h M0 F_c(Y^n + d),

d = Y^(n+1) - Y^n, d' the previous displacement, w = h / h'. The nonlinear
equation is solved by Newton's method (normal contact stiffness, block-Jacobi
preconditioned CG on the SPD Newton system, stopped at 1e-2 of the Newton residual:
inexact Newton; tolerance 1e-8 a on the correction); the first step is
implicit Euler. For a stiff relative mode whose FCM mobility is m times the free
draining one the scheme is stable for every h when m <= 1.5 (two touching spheres
have m = 0.35, 0.24 with stresslets), so the step is limited only by the approach
rules of the guard, which stay in force (a Newton failure is treated as a refused
step and subdivided). Without contacts it is AB2 as above.

Strain: gamma += (1/h) mean_n(dY_n,z) per (sub)step, the same quadrature as the
positions, i.e. gamma = (1/h) int U_z dt with U_z the bulk particle velocity and
h = H_y / 2 (docs/physics.md section 1).
"""

from __future__ import annotations

import collections.abc
import contextlib
import dataclasses
import types
import math
import pathlib
import shutil
import sys
import time as _time
from dataclasses import dataclass, field

import h5py
import numba
import numpy as np

from . import effects as effects_registry
from ..trajectory import h5md
from ..fcm import planning
from ..fcm.box import Box, min_image
from ..fcm.cells import NeighbourList, max_displacement
from .contact import F_REF, R_REF_FACTOR
from .initial import composition, random_start

CONTACT_SCHEMES = ("imex", "explicit")


class _EffectNames(collections.abc.Sequence):
    """The scene effects a run may name, read live from the registry: 'walls', the registered force
    effects (particles.motion.effects.FORCE_EFFECTS), 'stresslets' and 'lubrication'."""

    def _names(self):
        return ("walls", *effects_registry.FORCE_EFFECTS, "stresslets", "lubrication")

    def __getitem__(self, i):
        return self._names()[i]

    def __len__(self):
        return len(self._names())

    def __repr__(self):
        return repr(self._names())


#: The scene's allowed ``effects`` (the registry's, live; the SimConfig field's choices follow it).
EFFECTS = IMPLEMENTED_EFFECTS = _EffectNames()


from ..errors import BackendError, RunError  # noqa: E402
from ..backends import BACKENDS, FLOAT32_TOL_FLOOR, PRECISIONS, check_backend  # noqa: E402
from continuum.files import NoRoom, locked  # noqa: E402
from continuum.settings import REQUIRED, check_settings, setting, system_setting  # noqa: E402


class GuardError(RuntimeError):
    """A step would let particles skip the contact force even after subdivision."""


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a run (lengths in a_L, mu = 1). Each field carries its default,
    bounds, units and doc (continuum.settings); the [particles] scene keys are made from them.
    Names are the paper's: L_x, H_y, L_z, f_D, phi_B (checkpoints of earlier versions, which
    spelled them lx, ly, lz, f_d, phi_b, resume unchanged)."""

    L_x: float = system_setting("L_x")
    H_y: float = system_setting("H_y", default=REQUIRED, kind=float)
    L_z: float = system_setting("L_z")
    walls: bool = system_setting("walls")
    f_D: float = system_setting("f_D")
    kind: str = system_setting("kind")
    phi_B: float = system_setting("phi_B")
    lam: float = system_setting("lam", default=1.0)
    beta: float = system_setting("beta", default=0.0)
    effects: tuple = setting(("walls", "contact", "stresslets"),
                             "effects composed into the step; 'walls' must match [channel] walls",
                             item=str, choices=tuple(EFFECTS))
    dt: float = setting(2e-3, "time step (code units: mu = a_L = 1)", lo=0, lo_open=True)
    strain: float = setting(10.0, "accumulated strain to reach", lo=0, lo_open=True)
    grid_spacing: float = setting(1.0 / 3.0, "FCM grid spacing", lo=0, lo_open=True, hi=1.0, units="a_L")
    tol: float = setting(1e-2, "stresslet CG relative tolerance", lo=0, lo_open=True, hi=1.0)
    seed: int = setting(0, "seed of the random initial placement", lo=0)
    output_every: float = setting(0.5, "trajectory cadence in strain", lo=0, lo_open=True)
    checkpoint_every: float = setting(5.0, "checkpoint cadence in strain", lo=0, lo_open=True)
    inflation_steps: int = setting(1000, "steps over which radii grow from 0.85 a_i to a_i", lo=1)
    f_ref: float = setting(F_REF, "contact force scale F_ref of Eq. 1", lo=0, lo_open=True)
    guard_fraction: float = setting(1.0, "largest approach per step, as a fraction of the contact range 0.01 abar",
                                    lo=0, hi=1, lo_open=True)
    contact_mobility: float = setting(0.35, "relative mobility of touching spheres / free draining "
                                            "(stability bound)", lo=0, hi=1, lo_open=True)
    max_subdivisions: int = setting(8, "a step may be halved this many times", lo=0, hi=20)
    skin: float = setting(0.2, "neighbour-list skin", lo=0, lo_open=True, units="a_L")
    contact_scheme: str = setting("imex", "stiff contacts: 'imex' (second-order IMEX, contacts implicit, no "
                                          "stiffness cap on the step) or 'explicit' (AB2 with the stiffness rule "
                                          "h k m < 1)", choices=CONTACT_SCHEMES)
    planner: str = setting("wisdom", "FFTW plans: 'wisdom' (FFTW_MEASURE plans shared through this machine's "
                                     "wisdom files: separate runs bitwise identical), 'estimate' (FFTW_ESTIMATE: "
                                     "identical without any file, slower transforms) or 'measure' (FFTW_MEASURE "
                                     "planned by each run: separate runs differ in round-off)",
                           choices=planning.PLANNERS)
    backend: str = setting("numba", "FCM solve (spreading, Stokes solve, interpolation) and contact side (forces, "
                                    "guard, IMEX Newton): 'numba' (Numba kernels + FFTW, CPU, float64) or 'torch' "
                                    "(torch operations on `device`)", choices=BACKENDS)
    device: str = setting("cpu", "where the torch backend runs: 'cpu' or 'cuda' (torch's current CUDA device)",
                          choices=("cpu", "cuda"))
    precision: str = setting("float64", "grid arithmetic of the torch backend (float32: tol >= 1e-5)",
                             choices=PRECISIONS)

    def to_dict(self):
        d = dataclasses.asdict(self)
        d["effects"] = list(self.effects)
        return d

    @property
    def lengths(self):
        return np.array([self.L_x, self.H_y, self.L_z], dtype=np.float64)

    @property
    def box(self):
        """The run's particles.Box (its periodic flags and minimum image)."""
        return Box.from_lengths(self.lengths, self.walls)

    @property
    def half_height(self):
        return 0.5 * self.H_y


def _refresh_effect_choices():
    """The SimConfig ``effects`` field allows what the registry holds now (an effect registered after
    this module was imported, e.g. in a test, is then a valid SimConfig effect)."""
    f = SimConfig.__dataclass_fields__["effects"]
    f.metadata = types.MappingProxyType(dict(f.metadata, choices=tuple(EFFECTS)))


effects_registry._ON_REGISTER.append(_refresh_effect_choices)


def max_dt(config):
    """Largest time step the contact law allows (docs/physics.md section 8).

    Neighbours at contact (centres 2 a apart) in the particle-free wall shear rate
    gdot_w = f^D h / mu separate or approach at 2 a gdot_w; one step may move them by
    at most ``guard_fraction`` of the force range 0.01 a (the guard's allowance), so
    dt <= guard_fraction 0.01 / (2 gdot_w), with a the smallest radius cancelling.
    A triply periodic box without driving has no such bound (inf).
    """
    gdot_w = config.f_D * config.half_height if config.walls else 0.0
    if gdot_w <= 0.0:
        return math.inf
    return config.guard_fraction * (R_REF_FACTOR - 2.0) / (2.0 * gdot_w)


# --------------------------------------------------------------------------- effects

from .effects import PairContact, Stiffness, WallContact, build_force_effects  # noqa: E402,F401
from .newton import _newton_correction, imex_newton, newton_loop  # noqa: E402,F401


def default_mobility(config, radii, fftw_flag=None):
    """particles.Mobility in particles.Box, as the scene's effects ask; ``fftw_flag``
    defaults to the flag of ``config.planner`` (the plans are then those of the process's
    wisdom: :func:`simulate` plans through ``planning.plan``)."""
    import particles

    box = config.box
    flag = fftw_flag or planning.FFTW_FLAGS[config.planner]
    # the lubrication GMRES's default 1e-8 is out of float32's reach: ask it for the float32 floor
    kw = {"lubrication_tol": FLOAT32_TOL_FLOOR} if config.precision == "float32" else {}
    return particles.Mobility(box, radii, grid_spacing=config.grid_spacing,
                              stresslets="stresslets" in config.effects, tol=config.tol, planner=flag,
                              lubrication="lubrication" in config.effects, backend=config.backend,
                              device=config.device, precision=config.precision, **kw)


def check_run_backend(config, radii=None):
    """One-line BackendError, before anything is written, where the run's backend, device and
    precision cannot run it: combinations, a CUDA device that is absent or too small (the memory
    check needs ``radii``; default: the config's composition), a tolerance float32 cannot reach."""
    check_backend(config.backend, config.device, config.precision,
                  tols=[("tol", config.tol if "stresslets" in config.effects else None)])
    if config.backend == "torch":
        from ..backends.torch_preflight import preflight

        if radii is None:
            radii = composition(config.L_x, config.H_y, config.L_z, config.phi_B, config.kind, config.lam,
                                config.beta).radii
        preflight(config.box, radii,
                  config.grid_spacing, device=config.device, precision=config.precision,
                  lubrication="lubrication" in config.effects)


def backend_label(config):
    """'numba (cpu, float64)' or 'torch (cuda, float32)': what the progress line and summary name."""
    return f"{config.backend} ({config.device}, {config.precision})"


def mobility_plan_key(config, radii):
    """Name of the FFTW problems of :func:`default_mobility` (grid, walls, FFTW threads)."""
    import particles

    box = config.box
    return particles.Mobility.plan_key(box, radii, grid_spacing=config.grid_spacing)


# --------------------------------------------------------------------------- state and step

@dataclass
class State:
    positions: np.ndarray
    images: np.ndarray
    step: int = 0
    time: float = 0.0
    strain: float = 0.0
    dt_prev: float = 0.0
    v_prev: np.ndarray | None = None
    disp_prev: np.ndarray | None = None
    next_output: float = 0.0
    next_checkpoint: float = 0.0
    frames: int = 0
    substeps: int = 0
    level: int = 0


@dataclass
class Evaluation:
    velocities: np.ndarray
    stresslets: np.ndarray
    contact_stress: np.ndarray
    forces: np.ndarray
    contacts: int
    result: object = None


@numba.njit(cache=True)
def _min_gaps(pos, radii, lengths, periodic, pairs, npairs, walls):
    """(min r_ij / (2 abar_ij) over the listed pairs, min wall distance / a_i)."""
    best_pair = np.inf
    d = np.empty(3)
    for p in range(npairs):
        i = pairs[p, 0]
        j = pairs[p, 1]
        r2 = min_image(pos, i, pos, j, lengths, periodic, d)
        best_pair = min(best_pair, math.sqrt(r2) / (radii[i] + radii[j]))
    best_wall = np.inf
    if walls:
        for i in range(pos.shape[0]):
            best_wall = min(best_wall, min(pos[i, 1], lengths[1] - pos[i, 1]) / radii[i])
    return best_pair, best_wall


class Stepper:
    """The step function built from a scene: velocity evaluation plus AB2 (or the
    IMEX scheme for stiff contacts) with guard."""

    NEWTON_MAX = 25
    NEWTON_TOL = 1e-8
    #: forcing term of the inexact Newton CG (benchmarks/results/newton.md: 1e-2 took 0.26-0.48 of the
    #: tight solve's CG iterations at N = 1000 and 6875, at the same Newton count, within 2.3e-3 of
    #: NEWTON_TOL of the tight displacement)
    NEWTON_ETA = 1e-2
    CG_MAX = 2000

    def __init__(self, config, radii, mobility):
        self.config = config
        self.radii = np.ascontiguousarray(radii, dtype=np.float64)
        self.mobility = mobility
        self.lengths = config.lengths
        self.periodic = config.box.periodic
        self.nlist = NeighbourList(self.lengths, self.periodic,
                                   R_REF_FACTOR * self.radii.max(), config.skin,
                                   capacity=4 * len(radii) + 16)
        self.force_effects = build_force_effects(config, self.radii, self.nlist)
        self.body_force = (0.0, 0.0, config.f_D) if config.walls else (0.0, 0.0, 0.0)
        self.timers = {"contacts": 0.0, "mobility": 0.0, "guard": 0.0}
        self.mobility_timings = {}
        self.cg_iterations = 0
        self.lubrication_iterations = 0
        self.solves = 0
        self.min_pair = math.inf
        self.min_wall = math.inf
        self.warm_start = "stresslets" in config.effects
        self.guess = None
        self.guess_used = None
        self.imex = config.contact_scheme == "imex" and bool(self.force_effects)
        self.newton_iterations = 0
        self.newton_cg_iterations = 0
        # the torch backend runs the contact side of the step on its device too (particles.backends.torch_effects)
        self.device = getattr(getattr(mobility, "_torch", None), "device", None)
        self.device_effects = None
        if self.device is not None and self.force_effects:
            from ..backends.torch_effects import device_effects

            self.device_effects = device_effects(self.force_effects, self.device)
            self._radii_dev = self._dev(self.radii)

    def _dev(self, a):
        """float64 tensor of ``a`` on the backend's device."""
        from ..backends.torch_effects import to_device

        return to_device(a, self.device)

    def effect_forces(self, pos, p=None):
        """(forces (N, 3), their stress (N, 3, 3), active contacts) of the force effects at ``pos``
        (``p``: ``pos`` already on the backend's device)."""
        n = pos.shape[0]
        if self.device_effects is not None:
            from ..backends.torch_effects import device_effect_forces

            self.nlist.update(pos)
            return device_effect_forces(self.device_effects, self._dev(pos) if p is None else p, self.device)
        forces = np.zeros((n, 3))
        stress = np.zeros((n, 3, 3))
        contacts = 0
        if self.force_effects:
            self.nlist.update(pos)
            for effect in self.force_effects:
                contacts += effect(pos, forces, stress)
        return forces, stress, contacts

    def _min_gaps(self, pos, p=None):
        """(min r_ij / (2 abar_ij) over the listed pairs, min wall distance / a_i)."""
        if self.device_effects is not None:
            p = self._dev(pos) if p is None else p
            gaps = {e.name: e.min_gap(p) for e in self.device_effects}
            return gaps.get("contact", math.inf), gaps.get("wall_contact", math.inf)
        return _min_gaps(pos, self.radii, self.lengths, self.periodic, self.nlist.pairs, self.nlist.npairs,
                         self.config.walls)

    def evaluate(self, pos):
        """Velocities, stresslets and contact stresses at ``pos``."""
        t0 = _time.perf_counter()
        p_dev = self._dev(pos) if self.device_effects is not None else None    # one upload for both
        forces, stress, contacts = self.effect_forces(pos, p_dev)
        if self.force_effects:
            p, w = self._min_gaps(pos, p_dev)
            self.min_pair, self.min_wall = min(self.min_pair, p), min(self.min_wall, w)
        t1 = _time.perf_counter()
        if self.warm_start:
            self.guess_used = self.guess
            res = self.mobility.solve(pos, forces, torques=None, body_force=self.body_force,
                                      stresslet_guess=self.guess, rotations=False)
            self.guess = np.asarray(res.stresslets)
        else:
            res = self.mobility.solve(pos, forces, torques=None, body_force=self.body_force, rotations=False)
        t2 = _time.perf_counter()
        self.timers["contacts"] += t1 - t0
        self.timers["mobility"] += t2 - t1
        self.solves += 1
        self.cg_iterations += int(getattr(res, "cg_iterations", 0) or 0)
        for key, value in (getattr(res, "timings", None) or {}).items():
            self.mobility_timings[key] = self.mobility_timings.get(key, 0.0) + float(value)
        stresslets = getattr(res, "stresslets", None)
        if stresslets is None:                     # monopole FCM: no stresslet
            stresslets = np.zeros((len(pos), 3, 3))
        lub = getattr(res, "lubrication_stress", None)
        if lub is not None:
            # the hydrodynamic stresslet written with the frames: FCM's plus the lubrication's
            # (the warm start of the stresslet CG keeps FCM's own)
            stresslets = np.asarray(stresslets) + lub
            self.lubrication_iterations += int(res.lubrication_iterations)
        return Evaluation(np.asarray(res.velocities, dtype=np.float64), np.asarray(stresslets),
                          stress, forces, contacts, res)

    def _refresh(self, pos, disp):
        """Rebuild the neighbour list unless it still covers pos and pos + disp."""
        if self.force_effects:
            nl = self.nlist
            # minimum image: a particle that crossed a periodic face since the build has not moved far
            if nl.reference is None or max_displacement(pos + disp, nl.reference, nl.lengths,
                                                        nl.periodic) > 0.5 * self.config.skin:
                nl.build(pos)

    def _guard(self, pos, disp, h):
        """Largest guard term of the effects for displacement ``disp`` (> 1 refuses the step)."""
        self._refresh(pos, disp)
        m = 0.0 if self.imex else self.config.contact_mobility
        if self.device_effects is not None:
            p, dp = self._dev(pos), self._dev(disp)
            return max((e.guard(p, dp, h, m) for e in self.device_effects), default=0.0)
        return max((e.guard(pos, disp, h, m) for e in self.force_effects), default=0.0)

    def explicit_part(self, ev):
        """E = V - M0 F_c: the FCM velocity less the free-draining response to the
        contact forces (which the IMEX step takes implicitly)."""
        return ev.velocities - ev.forces / (6.0 * math.pi * self.radii[:, None])

    def _imex_solve(self, pos, rhs, alpha, h):
        """Newton for  alpha d - h M0 F_c(pos + d) = rhs;  None if it does not converge."""
        nl = self.nlist
        self._refresh(pos, rhs / alpha)
        tol = self.NEWTON_TOL * self.radii.min()
        if self.device_effects is not None:
            from ..backends.torch_effects import imex_newton_torch

            d, its, cgs, ok = imex_newton_torch(self.device_effects, self._dev(pos), self._dev(rhs), alpha, h,
                                                self._radii_dev, tol, self.NEWTON_MAX, self.CG_MAX, self.NEWTON_ETA)
            d = d.cpu().numpy()
        else:
            d, its, cgs, ok = imex_newton(self.force_effects, pos, np.ascontiguousarray(rhs), alpha, h, self.radii,
                                          nl.pairs, nl.npairs, tol, self.NEWTON_MAX, self.CG_MAX, self.NEWTON_ETA)
        self.newton_iterations += its
        self.newton_cg_iterations += cgs
        if not ok:
            return None
        self._refresh(pos, d)
        return d

    def advance(self, state, ev):
        """One step of length dt from ``state`` (with ``ev`` at its positions)."""
        cfg = self.config
        units = 1 << cfg.max_subdivisions
        done, level = 0, max(state.level - 1, 0)
        while done < units:
            piece = min(units >> level, units - done)
            h = cfg.dt * piece / units
            t0 = _time.perf_counter()
            if self.imex:
                e_now = self.explicit_part(ev)
                if state.v_prev is None or state.disp_prev is None:
                    alpha, rhs = 1.0, h * e_now          # first step: implicit Euler
                else:
                    w = h / state.dt_prev
                    alpha = (1.0 + 2.0 * w) / (1.0 + w)
                    rhs = (w * w / (1.0 + w)) * state.disp_prev \
                        + h * ((1.0 + w) * e_now - w * state.v_prev)
                disp = self._imex_solve(state.positions, rhs, alpha, h)
            elif state.v_prev is None:
                disp = h * ev.velocities
            else:
                c = h / (2.0 * state.dt_prev)
                disp = h * ((1.0 + c) * ev.velocities - c * state.v_prev)
            ratio = math.inf if disp is None else self._guard(state.positions, disp, h)
            self.timers["guard"] += _time.perf_counter() - t0
            if ratio > 1.0:
                level += 1
                if level > cfg.max_subdivisions:
                    why = ("the IMEX contact Newton iteration did not converge" if disp is None
                           else f"guard ratio {ratio:.2f} > 1 (contact skipped or unstable)")
                    raise GuardError(f"step {state.step}: {why} even at dt / 2^{cfg.max_subdivisions}")
                continue
            new = state.positions + disp
            shift = np.floor(new / self.lengths) * self.periodic
            state.positions = new - shift * self.lengths
            state.images = state.images + shift.astype(np.int64)
            state.strain += float(np.mean(disp[:, 2])) / cfg.half_height
            state.time += h
            state.v_prev = e_now if self.imex else ev.velocities
            state.disp_prev = disp
            state.dt_prev = h
            state.substeps += 1
            state.level = level
            done += piece
            level = max(level - 1, 0)
            ev = self.evaluate(state.positions)
        state.step += 1
        return ev


# --------------------------------------------------------------------------- driver

CHECKPOINT = "checkpoint.h5"
TRAJECTORY = "trajectory.h5"
WISDOM = "fftw_wisdom.pkl"
RESUME_FREE_KEYS = ("strain", "backend", "device", "precision")
#: Values of keys added after a run could have started: a checkpoint without the key
#: was written with this value (runs before the planner key measured their own plans).
LEGACY_DEFAULTS = {"planner": "measure"}
#: Field names of checkpoints written before the paper's spelling (lx, ly, lz, f_d, phi_b).
LEGACY_NAMES = {"lx": "L_x", "ly": "H_y", "lz": "L_z", "f_d": "f_D", "phi_b": "phi_B"}
#: Planners that resume identically: both import the run's own measured plans.
_RESUME_PLANS = {"wisdom": "measured", "measure": "measured", "estimate": "estimate"}


def _checkpoint(path, state, stepper, comp, config):
    nlist = stepper.nlist
    arrays = dict(positions=state.positions, images=state.images,
                  radii=comp.radii, species=comp.species)
    if state.v_prev is not None:
        arrays["v_prev"] = state.v_prev
    if state.disp_prev is not None:
        arrays["disp_prev"] = state.disp_prev
    if nlist.reference is not None:
        arrays["nlist_reference"] = nlist.reference
    if stepper.guess_used is not None:
        arrays["stresslet_guess"] = stepper.guess_used
    lub_guesses = getattr(stepper.mobility, "lubrication_guesses_used", None)
    if lub_guesses:                       # the coupled solve's warm starts (first solve, then GMRES's)
        arrays["lubrication_guess"] = np.stack(lub_guesses)
    lub_start = getattr(stepper.mobility, "lubrication_start_used", None)
    if lub_start is not None:             # the coupled solve's start (U, W) (particles.fcm.mobility.LUBRICATION_START_USEFUL)
        arrays["lubrication_start"] = lub_start
    refs = getattr(stepper.mobility, "warm_references_used", None)
    if refs:                              # the fused starts' strain rates (particles.fcm.fcm_mobility.FUSED_START_AGE)
        arrays["warm_reference_stresslets"] = np.stack([r[0] for r in refs])
        arrays["warm_reference_strain"] = np.stack([r[1] for r in refs])
        arrays["warm_reference_age"] = np.array([r[2] for r in refs], dtype=np.int64)
        arrays["warm_reference_positions"] = np.stack([r[3] for r in refs])
    scalars = dict(step=state.step, time=state.time, strain=state.strain,
                   dt_prev=state.dt_prev, next_output=state.next_output,
                   next_checkpoint=state.next_checkpoint, frames=state.frames,
                   substeps=state.substeps, level=state.level)
    h5md.write_checkpoint(path, arrays, scalars, config.to_dict())


def _warm_references(arrays, n, ckpt_path):
    """The mobility's ``warm_references`` from a checkpoint's arrays (shapes checked)."""
    x, strain = np.asarray(arrays["warm_reference_stresslets"]), arrays.get("warm_reference_strain")
    age, pos = arrays.get("warm_reference_age"), arrays.get("warm_reference_positions")
    k = x.shape[0] if x.ndim == 3 else -1
    if (x.shape != (k, n, 5) or strain is None or np.shape(strain) != (k, n, 5) or age is None
            or np.shape(age) != (k,) or not np.issubdtype(np.asarray(age).dtype, np.integer)
            or pos is None or np.shape(pos) != (k, n, 3) or not np.all(np.isfinite(pos))
            or not np.all(np.isfinite(x)) or not np.all(np.isfinite(strain))):
        raise RunError(f"{ckpt_path}: warm_reference_stresslets, _strain, _age, _positions of shapes {x.shape}, "
                       f"{np.shape(strain)}, {np.shape(age)}, {np.shape(pos)}; allowed: (k, {n}, 5), (k, {n}, 5), "
                       f"(k,) integers, (k, {n}, 3), finite, the checkpoint a run wrote here (remove the folder's "
                       "checkpoint.h5 to start afresh)")
    return [(np.ascontiguousarray(x[i], dtype=np.float64), np.ascontiguousarray(strain[i], dtype=np.float64),
             int(age[i]), np.ascontiguousarray(pos[i], dtype=np.float64)) for i in range(k)]


#: What every checkpoint refusal allows.
_AFRESH = "the checkpoint a run wrote here (remove the folder's checkpoint.h5 to start afresh)"
#: The checkpoint's attributes a resume reads: counters (integers) and real numbers.
_CKPT_INTS = ("step", "frames", "substeps", "level")
_CKPT_REALS = ("time", "strain", "dt_prev", "next_output", "next_checkpoint")


def _ckpt_array(arrays, key, shape, kind, ckpt_path, required=False, what=""):
    """Checkpoint array ``key`` (None where absent and not ``required``) of ``shape``, numpy kind
    ``kind`` ('f': real floating, finite; 'i': integer); a one-line RunError otherwise."""
    if key not in arrays:
        if required:
            raise RunError(f"{ckpt_path}: array {key} is missing; allowed: {_AFRESH}")
        return None
    a = np.asarray(arrays[key])
    want = "real floating-point" if kind == "f" else "integer"
    dims = "(" + ", ".join(map(str, shape)) + ("," if len(shape) == 1 else "") + ")"
    if a.dtype.kind != kind:
        raise RunError(f"{ckpt_path}: {key} of dtype {a.dtype}; allowed: {want} {dims}{what}, {_AFRESH}")
    if a.shape != tuple(shape):
        raise RunError(f"{ckpt_path}: {key} of shape {a.shape}; allowed: {dims}{what}, {_AFRESH}")
    if kind == "f" and not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise RunError(f"{ckpt_path}: {key} is not finite ({a[tuple(bad)]} at {tuple(int(i) for i in bad)}); "
                       f"allowed: finite {dims}{what}, {_AFRESH}")
    return a


def _check_in_box(a, key, config, ckpt_path):
    """Centres (N, 3) inside the box: 0 <= x <= L_x, 0 <= z <= L_z, 0 <= y <= H_y (between the walls)."""
    for k, name, edge in ((0, "x", "L_x"), (1, "y", "H_y"), (2, "z", "L_z")):
        length = float(config.lengths[k])
        out = np.flatnonzero((a[:, k] < 0.0) | (a[:, k] > length))
        if out.size:
            i = int(out[0])
            where = "outside the walls" if (k == 1 and config.walls) else "outside the box"
            raise RunError(f"{ckpt_path}: {key} has {name} = {a[i, k]:g} (particle {i}) {where}; allowed: "
                           f"0 <= {name} <= {edge} = {length:g} for every particle, {_AFRESH}")


def _check_distinct(a, key, config, ckpt_path):
    """No two centres coincide (periodic axes taken modulo the box: the contact law divides by r)."""
    w = np.array(a, dtype=np.float64)
    periodic = config.box.periodic
    for k in range(3):
        if periodic[k]:
            w[:, k] = np.mod(w[:, k], config.lengths[k])
    order = np.lexsort(w.T[::-1])
    same = np.flatnonzero(np.all(w[order[1:]] == w[order[:-1]], axis=1))
    if same.size:
        i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise RunError(f"{ckpt_path}: {key} has particles {i} and {j} at the same centre "
                       f"({', '.join(f'{v:g}' for v in a[i])}){' and more' if same.size > 1 else ''}; "
                       f"allowed: distinct centres, {_AFRESH}")


#: The smallest centre distance / (a_i + a_j), and centre-wall distance / a_i, a checkpoint may hold.
#: The contact force allows shallow overlaps (a run of cases/small_mono_fcm.toml keeps both above 1.002,
#: its checkpoint's closest pair at 1.0028, its closest wall at 1.0029); a deeper one is
#: not a state a run wrote, and with lubrication the contact Newton cannot recover from it.
MIN_SEPARATION = 0.9


def _check_apart(a, radii, config, ckpt_path):
    """No pair overlaps, no sphere sits inside another or in a wall, beyond MIN_SEPARATION."""
    from scipy.spatial import cKDTree

    lengths = np.asarray(config.lengths, dtype=np.float64)
    periodic = config.box.periodic
    w = np.array(a, dtype=np.float64)
    box = lengths.copy()
    for k in range(3):
        if periodic[k]:
            w[:, k] = np.mod(w[:, k], lengths[k])
            w[w[:, k] >= lengths[k], k] = 0.0   # round-off of mod at -0
        else:
            box[k] = 3.0 * lengths[k]           # no wrap across the walls
    radii = np.asarray(radii, dtype=np.float64)
    if config.walls:
        gap = np.minimum(w[:, 1], lengths[1] - w[:, 1]) / radii
        k = int(np.argmin(gap))
        if gap[k] < MIN_SEPARATION:
            wall = "lower" if w[k, 1] < 0.5 * lengths[1] else "upper"
            raise RunError(f"{ckpt_path}: positions: particle {k} (y = {w[k, 1]:g}, radius {radii[k]:g}) reaches "
                           f"{radii[k] * (1.0 - gap[k]):.4g} a_L into the {wall} wall; allowed: centre-wall distances "
                           f"of at least {MIN_SEPARATION:g} a_i, {_AFRESH}")
    pairs = cKDTree(w, boxsize=box).query_pairs(2.0 * MIN_SEPARATION * radii.max(), output_type="ndarray")
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        d = config.box.minimum_image(w[i] - w[j], copy=False)
        r = np.sqrt(np.sum(d * d, axis=1))
        ratio = r / (radii[i] + radii[j])
        worst = int(np.argmin(ratio))
        if ratio[worst] < MIN_SEPARATION:
            p, q, dist = int(i[worst]), int(j[worst]), float(r[worst])
            big, small = (p, q) if radii[p] >= radii[q] else (q, p)
            what = (f"particle {small} (radius {radii[small]:g}) lies inside particle {big} (radius {radii[big]:g})"
                    if dist <= radii[big] - radii[small] else
                    f"particles {p} and {q} overlap by {radii[p] + radii[q] - dist:.4g} a_L")
            raise RunError(f"{ckpt_path}: positions: {what} (centre distance {dist:.4g}); allowed: centre distances "
                           f"of at least {MIN_SEPARATION:g} (a_i + a_j), {_AFRESH}")


def _resume_state(arrays, scalars, comp, config, ckpt_path, traj_path):
    """Validate everything a resume reads from checkpoint ``arrays`` and ``scalars`` (and the
    trajectory's last counted frame, reading only) before anything is opened for writing; return
    (State, extras) with extras the validated warm starts (nlist_reference, stresslet_guess,
    lubrication_guess, lubrication_start, warm_references; absent keys absent). One-line
    RunErrors name the key, what is wrong and what is allowed."""
    vals = _checkpoint_counters(scalars, config, ckpt_path)
    pos, images, v_prev, disp_prev = _checkpoint_positions(arrays, comp, config, ckpt_path, float(vals["dt_prev"]))
    extras = _checkpoint_warm_starts(arrays, comp.n, config, ckpt_path)
    _check_against_trajectory(vals, config, ckpt_path, traj_path, comp.n)
    state = State(positions=pos, images=images, v_prev=v_prev, disp_prev=disp_prev,
                  **{k: vals[k] for k in _CKPT_INTS + _CKPT_REALS})
    return state, extras


def _checkpoint_counters(scalars, config, ckpt_path):
    """The checkpoint's attributes (_CKPT_INTS, _CKPT_REALS): present, of their type, in range."""
    vals = {}
    for key in _CKPT_INTS + _CKPT_REALS:
        if key not in scalars:
            raise RunError(f"{ckpt_path}: attribute {key} is missing; allowed: a checkpoint with the attributes "
                           f"{', '.join(_CKPT_INTS + _CKPT_REALS)}, {_AFRESH}")
        v = scalars[key]
        if key in _CKPT_INTS:
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise RunError(f"{ckpt_path}: attribute {key} = {v!r}; allowed: an integer >= 0, {_AFRESH}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise RunError(f"{ckpt_path}: attribute {key} = {v!r}; allowed: a finite real number, {_AFRESH}")
        vals[key] = v
    step, frames, level = vals["step"], vals["frames"], vals["level"]
    time = float(vals["time"])
    if level > config.max_subdivisions:
        raise RunError(f"{ckpt_path}: attribute level = {level}; allowed: an integer from 0 to max_subdivisions = "
                       f"{config.max_subdivisions}, {_AFRESH}")
    if time < 0.0 or (step == 0 and time != 0.0):
        raise RunError(f"{ckpt_path}: attribute time = {time!r} at step {step}; allowed: time >= 0, and 0 at step 0, "
                       f"{_AFRESH}")
    if frames > step + 1:
        raise RunError(f"{ckpt_path}: attribute frames = {frames} at step {step}; allowed: at most step + 1 = "
                       f"{step + 1} (one frame a step at most), {_AFRESH}")
    return vals


def _checkpoint_positions(arrays, comp, config, ckpt_path, dt_prev):
    """(positions, images, v_prev, disp_prev) of the checkpoint: present where needed, dtype, shape
    against the scene's composition, finite, in the box, apart; the radii and species the scene's."""
    n = comp.n
    rows = f", one row per particle of the scene ({n})"
    pos = _ckpt_array(arrays, "positions", (n, 3), "f", ckpt_path, required=True, what=rows)
    _check_in_box(pos, "positions", config, ckpt_path)
    _check_distinct(pos, "positions", config, ckpt_path)
    _check_apart(pos, comp.radii, config, ckpt_path)
    images = _ckpt_array(arrays, "images", (n, 3), "i", ckpt_path, required=True, what=rows)
    if config.walls and np.any(images[:, 1] != 0):
        raise RunError(f"{ckpt_path}: images has nonzero y image counts between walls; allowed: 0 in column y "
                       f"(walls are not periodic), {_AFRESH}")
    for key, ref, kind in (("radii", comp.radii, "f"), ("species", comp.species, "i")):
        a = _ckpt_array(arrays, key, (n,), kind, ckpt_path, what=rows)
        if a is not None and not np.allclose(a, ref, rtol=1e-12, atol=0.0):
            raise RunError(f"{ckpt_path}: {key} differ from the scene's composition ({comp.report()}); allowed: "
                           f"the scene's own {key}, {_AFRESH}")
    v_prev = _ckpt_array(arrays, "v_prev", (n, 3), "f", ckpt_path, what=rows)
    disp_prev = _ckpt_array(arrays, "disp_prev", (n, 3), "f", ckpt_path, what=rows)
    if (v_prev is None) != (disp_prev is None):
        raise RunError(f"{ckpt_path}: has {'v_prev' if disp_prev is None else 'disp_prev'} without "
                       f"{'disp_prev' if disp_prev is None else 'v_prev'}; allowed: both (the previous step's "
                       f"velocity and displacement) or neither, {_AFRESH}")
    if not (0.0 <= dt_prev <= config.dt * (1.0 + 1e-12)) or (v_prev is not None and dt_prev <= 0.0):
        raise RunError(f"{ckpt_path}: attribute dt_prev = {dt_prev!r}{' with v_prev' if v_prev is not None else ''}; "
                       f"allowed: a step length in {'(0' if v_prev is not None else '[0'}, dt = {config.dt:g}], "
                       f"{_AFRESH}")
    return pos, images, v_prev, disp_prev


def _checkpoint_warm_starts(arrays, n, config, ckpt_path):
    """The checkpoint's warm starts (``_resume_state``'s extras), each checked."""
    rows = f", one row per particle of the scene ({n})"
    extras = {}
    ref = _ckpt_array(arrays, "nlist_reference", (n, 3), "f", ckpt_path, what=rows)
    if ref is not None:
        _check_in_box(ref, "nlist_reference", config, ckpt_path)
        extras["nlist_reference"] = ref
    guess = _ckpt_array(arrays, "stresslet_guess", (n, 3, 3), "f", ckpt_path, what=rows)
    if guess is not None:
        extras["stresslet_guess"] = guess
    if "lubrication_guess" in arrays:
        lg = np.asarray(arrays["lubrication_guess"])
        finite = lg.dtype.kind == "f" and bool(np.all(np.isfinite(lg)))
        if lg.ndim != 4 or lg.shape[1:] != (n, 3, 3) or not finite:
            raise RunError(f"{ckpt_path}: lubrication_guess of shape {lg.shape}{'' if finite else ', not finite'}; "
                           f"allowed: (k, {n}, 3, 3) finite, {_AFRESH}")
        extras["lubrication_guess"] = list(lg)
    if "lubrication_start" in arrays:
        ls = np.asarray(arrays["lubrication_start"])
        finite = ls.dtype.kind == "f" and bool(np.all(np.isfinite(ls)))
        if ls.shape != (6 * n,) or not finite:
            raise RunError(f"{ckpt_path}: lubrication_start of shape {ls.shape}{'' if finite else ', not finite'}; "
                           f"allowed: ({6 * n},) finite, {_AFRESH}")
        extras["lubrication_start"] = ls.astype(np.float64)
    if "warm_reference_stresslets" in arrays:
        extras["warm_references"] = _warm_references(arrays, n, ckpt_path)
    return extras


def _check_against_trajectory(vals, config, ckpt_path, traj_path, n):
    """The checkpoint's counters against each other and against the trajectory's last counted frame."""
    step, frames = vals["step"], vals["frames"]
    time, strain = float(vals["time"]), float(vals["strain"])
    if not (traj_path.is_file() and h5py.is_hdf5(traj_path)):
        raise RunError(f"{traj_path}: missing or not HDF5, but {ckpt_path.name} expects its frames; allowed: the "
                       "trajectory the run wrote here (or remove the checkpoint to start afresh)")
    last = h5md.resume_frame(traj_path, frames, n)
    out_every, ckpt_every = config.output_every, config.checkpoint_every
    next_output, next_ckpt = float(vals["next_output"]), float(vals["next_checkpoint"])
    if last is not None:
        step_f, time_f, strain_f = last
        frame = f"{traj_path.name} frame {frames - 1} (the last the checkpoint counts: step {step_f}, strain {strain_f:.6g})"
        if step_f > step or time_f > time * (1.0 + 1e-12) + 1e-300:
            raise RunError(f"{ckpt_path}: attributes step = {step}, time = {time!r} precede {frame}; allowed: "
                           f"step >= {step_f} and time >= {time_f!r}, {_AFRESH}")
        if step_f == step and abs(strain - strain_f) > 1e-12 * (1.0 + abs(strain_f)):
            raise RunError(f"{ckpt_path}: attribute strain = {strain!r} at step {step}, but {frame}; allowed: the "
                           f"frame's strain {strain_f!r} at its own step, {_AFRESH}")
        if not strain_f < next_output <= strain_f + out_every * (1.0 + 1e-9) + 1e-12 * (1.0 + abs(strain_f)):
            raise RunError(f"{ckpt_path}: attribute next_output = {next_output!r} after {frame}; allowed: in "
                           f"({strain_f:.6g}, {strain_f + out_every:.6g}], that strain plus at most output_every = "
                           f"{out_every:g}, {_AFRESH}")
    elif abs(next_output - strain) > out_every * (1.0 + 1e-9):
        raise RunError(f"{ckpt_path}: attribute next_output = {next_output!r} at strain {strain:.6g}; allowed: "
                       f"within output_every = {out_every:g} of the strain, {_AFRESH}")
    if not strain < next_ckpt <= strain + 2.0 * ckpt_every:
        raise RunError(f"{ckpt_path}: attribute next_checkpoint = {next_ckpt!r} at strain {strain:.6g}; allowed: "
                       f"above the strain by at most checkpoint_every = {ckpt_every:g} (twice that at most), {_AFRESH}")


def _resume_view(params):
    d = {**LEGACY_DEFAULTS, **{LEGACY_NAMES.get(k, k): v for k, v in params.items()}}
    d = {k: v for k, v in d.items() if k not in RESUME_FREE_KEYS}
    d["planner"] = _RESUME_PLANS.get(d["planner"], d["planner"])
    return d


def _same_run(saved, params):
    """Whether a checkpoint's configuration and ``params`` are the same run (all keys
    equal except ``strain``; planners "wisdom" and "measure" both resume from the
    run's own plans)."""
    return _resume_view(saved) == _resume_view(params)


def simulate(config, out, steps=None, strain=None, progress=True, mobility_factory=None):
    """Run (or resume) the dynamics into directory ``out``; return summary lines.

    ``steps`` and ``strain`` are totals counted from the start of the run (a
    resumed run with the same arguments ends where an uninterrupted one ends);
    ``strain`` defaults to ``config.strain``. Writes ``trajectory.h5`` (H5MD 1.1)
    and ``checkpoint.h5``; an existing checkpoint in ``out`` is resumed.
    """
    check_settings(config, RunError, "SimConfig: ")
    try:
        check_run_backend(config)
    except BackendError as exc:
        raise RunError(str(exc)) from None
    if "lubrication" in config.effects:
        from ..near_field.lubrication import Correction

        try:
            # the table of these radii and grid (made now, before the run folder, if it is missing)
            Correction.for_radii(np.array([1.0] if config.kind == "monodisperse" else [1.0, config.lam]),
                                 config.grid_spacing)
        except ValueError as exc:
            raise RunError(f"effect {exc}") from None
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise RunError(f"{out}: exists and is not a folder; allowed: a new or existing run folder")
    made = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"{out}: cannot make the run folder ({exc.strerror}); allowed: a writable place") from None
    with hold_run_folder(out):
        try:
            return _simulate(config, out, steps, strain, progress, mobility_factory)
        except NoRoom:
            if not (out / CHECKPOINT).exists():    # nothing a resume could start from: leave no partial run
                if made:
                    shutil.rmtree(out, ignore_errors=True)
                else:
                    (out / TRAJECTORY).unlink(missing_ok=True)
            raise


@contextlib.contextmanager
def hold_run_folder(out):
    """Hold run folder ``out`` for this process: an exclusive flock on the folder itself (no file is
    made; the kernel releases it when the process ends, killed or not). A second run there is refused."""
    try:
        with locked(out):
            yield
    except BlockingIOError:
        raise RunError(f"{out}: another simulate is running in this folder; allowed: wait for it to end, "
                       "or another output folder") from None


def _simulate(config, out, steps, strain, progress, mobility_factory):
    """The run of :func:`simulate` in the held folder ``out``."""
    ckpt_path, traj_path = out / CHECKPOINT, out / TRAJECTORY
    strain_target = config.strain if strain is None else float(strain)
    steps_target = math.inf if steps is None else int(steps)
    comp = composition(config.L_x, config.H_y, config.L_z, config.phi_B, config.kind,
                       config.lam, config.beta)
    params = config.to_dict()
    t_start = _time.perf_counter()
    resumed = ckpt_path.exists()
    if resumed:
        # every check before anything is written (the plans' wisdom, the trajectory, the checkpoint)
        state, extras = _resume_checked(config, comp, params, ckpt_path, traj_path)
        init_seconds = 0.0
    else:
        pos = random_start(comp, config.lengths, config.walls, config.seed,
                           config.inflation_steps)
        state, extras = State(positions=pos, images=np.zeros(pos.shape, np.int64)), {}
        init_seconds = _time.perf_counter() - t_start
    mobility, plan_info = _run_mobility(config, comp, out, mobility_factory)
    provenance = planning.roundoff_provenance(mobility, plan_info)
    stepper = Stepper(config, comp.radii, mobility)
    _restore_warm_starts(stepper, mobility, extras)
    parameters = dict(config=params, composition=comp.report(),
                      n_large=comp.n_large, n_small=comp.n_small, phi=comp.phi)
    t_dyn = _time.perf_counter()
    # the first evaluation before the trajectory is opened: a state it cannot evaluate leaves the folder as it was
    ev = stepper.evaluate(state.positions)
    try:
        writer = h5md.TrajectoryWriter(traj_path, comp.radii, comp.species, config.lengths,
                                       config.walls, parameters,
                                       resume_frames=state.frames if resumed else None,
                                       provenance=dict(provenance, step=state.step))
    except NoRoom:
        raise
    except (OSError, KeyError) as exc:
        raise RunError(f"{traj_path}: cannot {'resume' if resumed else 'write'} the trajectory "
                       f"({type(exc).__name__}: {exc})") from None
    step0, sub0, strain0 = state.step, state.substeps, state.strain
    ev = _run_steps(config, state, stepper, writer, ev, comp, ckpt_path, strain_target, steps_target, progress,
                    t_dyn)
    wall = _time.perf_counter() - t_dyn
    start = (f"resumed at step {step0}, strain {strain0:.4f}" if resumed else
             f"random start, inflation over {config.inflation_steps} steps in {init_seconds:.1f} s")
    return _summary(config, comp, state, stepper, writer, ev, start, step0, sub0, wall, ckpt_path, traj_path)


def _resume_checked(config, comp, params, ckpt_path, traj_path):
    """(State, extras) of the run's checkpoint, read and checked against the run (``_resume_state``)."""
    try:
        arrays, scalars, saved = h5md.read_checkpoint(ckpt_path)
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise RunError(f"{ckpt_path}: not a readable checkpoint ({type(exc).__name__}: {exc}); allowed: the "
                       "checkpoint a run wrote here (remove the folder's checkpoint.h5 to start afresh)") from None
    if not isinstance(saved, dict):
        raise RunError(f"{ckpt_path}: its parameters are not a JSON object; allowed: {_AFRESH}")
    if not _same_run(saved, params):
        a, b = _resume_view(saved), _resume_view(params)
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        raise RunError(f"{ckpt_path} belongs to a different run (differs in {', '.join(diff)}); allowed: the "
                       "same scene, or a new output folder")
    return _resume_state(arrays, scalars, comp, config, ckpt_path, traj_path)


def _run_mobility(config, comp, out, mobility_factory):
    """(mobility, plan info) of the run: the factory's, the torch backend's, or planned through the
    run's wisdom (planning.plan)."""
    if mobility_factory is None and config.backend == "torch":
        try:
            return default_mobility(config, comp.radii), {"planner": None}
        except BackendError as exc:
            raise RunError(str(exc)) from None
    if mobility_factory is None:
        return planning.plan(config.planner, lambda flag: default_mobility(config, comp.radii, flag),
                             run_wisdom=out / WISDOM, key=mobility_plan_key(config, comp.radii))
    return mobility_factory(config, comp.radii), {"planner": None}


def _restore_warm_starts(stepper, mobility, extras):
    """A resumed run's warm starts (``_resume_state``'s extras) back into the stepper and the mobility."""
    if "nlist_reference" in extras:
        stepper.nlist.build(extras["nlist_reference"])
    if "stresslet_guess" in extras:
        stepper.guess = extras["stresslet_guess"]
    if "lubrication_guess" in extras and hasattr(mobility, "lubrication_guesses"):
        mobility.lubrication_guesses = extras["lubrication_guess"]
    if "lubrication_start" in extras and hasattr(mobility, "lubrication_start"):
        mobility.lubrication_start = extras["lubrication_start"]
    if "warm_references" in extras and hasattr(mobility, "warm_references"):
        mobility.warm_references = extras["warm_references"]


def _run_steps(config, state, stepper, writer, ev, comp, ckpt_path, strain_target, steps_target, progress, t_dyn):
    """Step until ``steps_target`` or ``strain_target``, writing frames and checkpoints at their
    cadences (and a last checkpoint); returns the last evaluation."""
    bar = None
    if progress:
        from continuum.progress import progress_bar

        bar = progress_bar(round(strain_target, 6), initial=round(state.strain, 6), unit="strain",
                           bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} strain [{elapsed}<{remaining}{postfix}]")
    step0 = state.step
    last_bar = t_dyn
    try:
        while True:
            if state.strain >= state.next_output:
                writer.write(state.step, state.time, state.positions, state.images,
                             ev.velocities, ev.stresslets, ev.contact_stress, state.strain,
                             float(np.mean(ev.velocities[:, 2])))
                while state.next_output <= state.strain:
                    state.next_output += config.output_every
                state.frames = writer.frames
            if state.strain >= state.next_checkpoint:
                while state.next_checkpoint <= state.strain:
                    state.next_checkpoint += config.checkpoint_every
                _checkpoint(ckpt_path, state, stepper, comp, config)
            if state.step >= steps_target or state.strain >= strain_target:
                break
            before = state.strain
            ev = stepper.advance(state, ev)
            if bar is not None:
                now = _time.perf_counter()
                if now - last_bar > 0.5:
                    rate = (state.step - step0) / max(now - t_dyn, 1e-9)
                    bar.set_postfix_str(f"step {state.step}, {rate:.1f} steps/s, {backend_label(config)}",
                                        refresh=False)
                    last_bar = now
                bar.update(min(state.strain, strain_target) - min(before, strain_target))
        _checkpoint(ckpt_path, state, stepper, comp, config)
    finally:
        writer.close()
        if bar is not None:
            bar.close()
    return ev


def _summary(config, comp, state, stepper, writer, ev, start, step0, sub0, wall, ckpt_path, traj_path):
    """The summary lines of a run (``start``: how it started)."""
    nsteps = state.step - step0
    rate = comp.n * nsteps / wall if wall > 0 else 0.0
    u_z = float(np.mean(ev.velocities[:, 2]))
    lines = [
        f"particles: {comp.report()}",
        start,
        f"steps: {state.step} (this run {nsteps}, substeps {state.substeps - sub0}), "
        f"time {state.time:.4f}, strain {state.strain:.4f}, U_z {u_z:.4f}",
        f"min pair distance / 2 abar: {stepper.min_pair:.5f}, "
        f"min wall distance / a_i: {stepper.min_wall:.5f} (this run)",
        f"CG iterations per solve: {stepper.cg_iterations / max(stepper.solves, 1):.2f}"
        + (f", lubrication GMRES iterations per step: {stepper.lubrication_iterations / max(stepper.solves, 1):.2f}"
           if "lubrication" in config.effects else ""),
        f"particle-steps/s: {rate:.1f} (backend {backend_label(config)})",
        f"wrote: {traj_path} ({writer.frames} frames), {ckpt_path}",
    ]
    if writer.roundoff_changes:
        lines.append(f"note: this run's {', '.join(writer.roundoff_changes)} differ from the previous "
                     "segment's (trajectory provenance): the continuation need not be bitwise that of "
                     "an uninterrupted run")
    return lines
