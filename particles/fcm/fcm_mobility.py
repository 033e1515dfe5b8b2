"""FCM mobility problem: particle velocities, rotation rates and rigidity stresslets (the FCM core,
without the lubrication correction: particles.fcm.mobility adds it on top).

Given positions Y_n, radii a_n, forces F_n, torques T_n and a uniform driving force
f^D, solve (docs/physics.md section 2)

    grad p - mu lap u = f^D + sum_n [ F_n Delta_n + G_n . grad Delta'_n ],   G_n = S_n + (1/2) eps . T_n
    V_n = int u Delta_n,   W_n = (1/2) int omega Delta'_n,   E_n = int e Delta'_n,

with the stresslets S_n (symmetric, traceless) chosen so that every E_n = 0. Writing
S_n = sum_k s_nk B_k in an orthonormal basis B_k of symmetric traceless tensors, the
map s -> -E(s) is symmetric positive definite; it is solved by conjugate gradients
preconditioned with the single-sphere self term, s = (20/3) pi mu a^3 e. Each
iteration costs one spread-solve-interpolate, whose velocities and rotations are
accumulated, so the final answer needs no extra solve.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from . import fcm_kernels as K
from .box import Box
from .cells import max_displacement
from ..backends import check_backend
from ..errors import ConvergenceWarning
from .stokes import StokesGrid, StokesSolver, fft_threads

__all__ = ["FCMMobility", "MobilityResult", "FluidField", "STRESSLET_BASIS", "check_radii"]

_R2 = 1.0 / np.sqrt(2.0)
_R6 = 1.0 / np.sqrt(6.0)
#: Orthonormal (Frobenius) basis of symmetric traceless 3 x 3 tensors.
STRESSLET_BASIS = np.array([
    [[_R2, 0, 0], [0, -_R2, 0], [0, 0, 0]],
    [[_R6, 0, 0], [0, _R6, 0], [0, 0, -2 * _R6]],
    [[0, _R2, 0], [_R2, 0, 0], [0, 0, 0]],
    [[0, 0, _R2], [0, 0, 0], [_R2, 0, 0]],
    [[0, 0, 0], [0, 0, _R2], [0, _R2, 0]],
])


def _dot(a, b):
    """Sum of a * b in numpy's pairwise summation: the same for any thread count (np.vdot and
    np.linalg.norm go to BLAS, whose threaded dot products sum partial results per thread on
    long vectors: with OpenBLAS, 1 and 2 threads differed in the last bits from 2e4 entries)."""
    return float(np.multiply(a, b).sum())


_EPS = np.zeros((3, 3, 3))
_EPS[0, 1, 2] = _EPS[1, 2, 0] = _EPS[2, 0, 1] = 1.0
_EPS[0, 2, 1] = _EPS[2, 1, 0] = _EPS[1, 0, 2] = -1.0


@dataclass
class FluidField:
    """Fluid velocity on the grid nodes x (nx), y (ny), z (nz): u has shape (3, nx, ny, nz)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    u: np.ndarray


#: A warm start whose residual is above this fraction of the right-hand side's is dropped: that
#: solve starts at ``tol`` from zero (an inner solve) or from the caller's guess (the first solve),
#: as without warm starts (one Stokes solve spent on the start).
LUBRICATION_WARM_USEFUL = 0.5
#: A stresslet CG started from the stresslets a previous solve returned takes the forces and the
#: start in one Stokes solve, whose strain rates are the start's residual e0 - A s0 (the separate
#: solve for A s0 is saved: a warm solve at 0 CG iterations costs one Stokes solve, not two). The
#: stopping test's ||e0|| is then estimated as ||(e0 - A s0) + R||, R = the A s0 that previous
#: solve ended with (``Mobility.warm_references``); R stays exact while the particles have not
#: moved and drifts with A as they move, so it is recomputed (a solve with the separate start
#: solve) once this many solves in a row estimated it. 0: never fuse.
FUSED_START_AGE = 16
#: ... and a start is fused only while no particle has moved more than this many smallest radii
#: (minimum image) since the solve that returned it, so that R ~ A s0 stays close: a caller
#: passing old stresslets at a new configuration gets the unfused (exact) start.
FUSED_START_MOVE = 0.25


@dataclass
class MobilityResult:
    """Outcome of :meth:`Mobility.solve` (units: a, mu, force).

    velocities (N, 3), rotations (N, 3), stresslets (N, 3, 3) (zeros when the mobility
    has ``stresslets=False``); strain_rates (N, 3, 3): the particle-averaged strain rates
    left (zero up to the CG tolerance); rotations and strain_rates are None when the solve
    was asked for ``rotations=False``; cg_iterations, cg_residual (relative 2-norm of the
    strain-rate residual); wall_stress (2, 3): mean tangential stress the fluid exerts on
    the walls y = 0 (row 0) and y = ly (row 1), x and z components (y entry zero);
    force_on_fluid (3,): the driving force plus the particles' forces on the fluid inside
    the channel; solves: number of Stokes solves; timings: seconds per phase; fluid: the
    velocity field when asked for; lubrication_*: see the fields. With lubrication, solves,
    cg_iterations and timings count all the FCM solves of the coupled solve, cg_residual is
    the last one's.
    """

    velocities: np.ndarray
    rotations: np.ndarray | None
    stresslets: np.ndarray
    strain_rates: np.ndarray | None
    cg_iterations: int = 0
    cg_residual: float = 0.0
    wall_stress: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    force_on_fluid: np.ndarray = field(default_factory=lambda: np.zeros(3))
    solves: int = 0
    timings: dict = field(default_factory=dict)
    fluid: FluidField | None = None
    #: with ``lubrication=True``: forces and torques (N, 3) and stress (N, 3, 3) of the lubrication
    #: correction at the solved velocities and rotation rates, and the GMRES iterations of the
    #: coupled solve
    lubrication_forces: np.ndarray | None = None
    lubrication_torques: np.ndarray | None = None
    lubrication_stress: np.ndarray | None = None
    lubrication_iterations: int = 0


def check_radii(radii, tol, support):
    """(N,) float64 radii; a ValueError for radii that are not positive and finite, tol or support <= 0."""
    radii = np.atleast_1d(np.asarray(radii, dtype=np.float64))
    if radii.ndim != 1 or np.any(~np.isfinite(radii)) or np.any(radii <= 0):
        raise ValueError("radii must be a 1-D array of positive radii")
    if not tol > 0:
        raise ValueError("tol must be positive")
    if not support > 0:
        raise ValueError("support must be positive")
    return radii


class FCMMobility:
    """FCM mobility solver for N particles of given radii in a :class:`Box`, without the
    lubrication correction (the parameters are particles.fcm.mobility.Mobility's, less those of
    the lubrication)."""

    #: the lubrication correction is particles.fcm.mobility.Mobility's
    lubrication = False

    def __init__(self, box: Box, radii, grid_spacing: float | None = None, stresslets: bool = True,
                 tol: float = 1e-2, mu: float = 1.0, support: float = 4.0, max_iter: int = 200,
                 threads: int | None = None, planner: str = "FFTW_MEASURE", backend: str = "numba",
                 device: str = "cpu", precision: str = "float64"):
        check_backend(backend, device, precision, tols=[("tol", tol if stresslets else None)])
        radii = check_radii(radii, tol, support)
        self.box = box
        self.radii = radii
        self.n = radii.size
        self.mu = float(mu)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.stresslets = bool(stresslets)
        self.support = float(support)
        self.backend, self.device, self.precision = backend, device, precision
        # the stresslets each stresslet CG of the last solve returned (coordinates x), with A x, the
        # number of solves in a row that estimated it (FUSED_START_AGE) and the wrapped positions it was
        # solved at (FUSED_START_MOVE); ``warm_references_used``: the ones the last solve started from,
        # which a checkpoint keeps
        self.warm_references, self.warm_references_used = [], []
        self._new_references = []
        grid_spacing, rmax = self._grid_setup(radii, grid_spacing, self.support)
        self._prepare(radii, grid_spacing)
        self.threads = int(threads or nb.config.NUMBA_NUM_THREADS)
        self.sigma_m = radii * K.MONOPOLE_WIDTH
        self.sigma_d = radii * K.DIPOLE_WIDTH
        self.trunc = self.support * self.sigma_m
        self._torch = None
        if backend == "torch":
            g = StokesGrid(box, grid_spacing, rmax)
            self.stokes = None
        else:
            self.stokes = StokesSolver(box, grid_spacing, mu=mu, pad=rmax, threads=self.threads, planner=planner)
            g = self.stokes.grid
        self.grid = g
        self.half = int(max(np.ceil(rmax / h - 1e-12) for h in g.spacing))
        if backend == "torch":
            from ..backends.torch_fcm import TorchFCM

            self._torch = TorchFCM(box, g, self.sigma_m, self.sigma_d, self.trunc, self.half, self.mu,
                                   device=device, precision=precision)
        self._allocate(g)

    def _allocate(self, g):
        """The per-particle stencil arrays and the solve's work arrays."""
        w = 2 * self.half + 1
        self._idx = np.zeros((self.n, 3, w), dtype=np.int64)
        # factors stored with zero padding to a multiple of 8 nodes (vectorised z rows)
        wp = K.padded_width(w)
        self._gm = np.zeros((self.n, 3, wp))
        self._gd = np.zeros((self.n, 3, wp))
        self._dgd = np.zeros((self.n, 3, wp))
        self._cells = np.zeros(self.n, dtype=np.int64)
        self._order = np.zeros(self.n, dtype=np.int64)
        self._locality = np.zeros(self.n, dtype=np.int64)
        self._start = np.zeros(g.nx + 1, dtype=np.int64)
        self._nodes = np.array([g.nx, g.nyp, g.nz], dtype=np.int64)
        self._precond = (20.0 / 3.0) * np.pi * self.mu * self.radii ** 3
        self._nograd = np.zeros((self.n, 3, 3))
        self._timings = {}

    def _prepare(self, radii, grid_spacing):
        """What a subclass needs before the Stokes solver is planned (nothing here)."""

    #: (grid spacing, padding) of the Stokes grid (particles.fcm.fcm_kernels.grid_setup)
    _grid_setup = staticmethod(K.grid_setup)

    @classmethod
    def plan_key(cls, box: Box, radii, grid_spacing: float | None = None, support: float = 4.0,
                 threads: int | None = None) -> str:
        """Name of the FFTW problems a mobility with these arguments plans (grid, walls, FFTW
        threads), without planning: e.g. ``"30x40x30-walls-fftw1"``."""
        radii = np.atleast_1d(np.asarray(radii, dtype=np.float64))
        spacing, rmax = cls._grid_setup(radii, grid_spacing, float(support))
        g = StokesGrid(box, spacing, rmax)
        fft = fft_threads(g, int(threads or nb.config.NUMBA_NUM_THREADS))
        return f"{g.nx}x{g.nyp}x{g.nz}-{'walls' if box.walls else 'periodic'}-fftw{fft}"

    # ------------------------------------------------------------------ pieces
    def _tick(self, key, t0):
        t1 = time.perf_counter()
        self._timings[key] = self._timings.get(key, 0.0) + (t1 - t0)
        return t1

    def _set_positions(self, positions, dipoles=True):
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        if pos.shape != (self.n, 3):
            raise ValueError(f"positions must have shape ({self.n}, 3), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("positions must be finite")
        pos = self.box.wrap(pos)
        if self.box.walls and self.n and (pos[:, 1].min() < 0.0 or pos[:, 1].max() > self.box.H_y):
            raise ValueError("particle centres must lie between the walls, 0 <= y <= ly")
        t = time.perf_counter()
        if self._torch is not None:
            self._torch.set_positions(pos)
            self._tick("weights", t)
            return pos
        K.envelope_weights(pos, self.sigma_m, self.sigma_d, self.trunc, self.grid.spacing, self._nodes,
                           self.half, self._idx, self._gm, self._gd, self._dgd, self._cells, dipoles)
        K.sort_by_cell_and_y(self._cells, self._idx, self.half, self.grid.nyp, self.grid.nx, self._order, self._start)
        # visiting order for interpolation: blocks of about a stencil in x and y, then z
        K.sort_for_locality(self._idx, self.half, max(self.half, 1), self._nodes, self._locality)
        self._tick("weights", t)
        return pos

    def _stokes(self, forces, dipoles, body_force, gradient=True):
        """One spread-solve-interpolate; returns velocities, gradient tensors, wall stress."""
        if self._torch is not None:
            self._nsolves += 1
            return self._torch.stokes(forces, dipoles, body_force, gradient=gradient, timings=self._timings)
        st = self.stokes
        t = time.perf_counter()
        if dipoles is None:
            K.spread_monopoles(st.force, self._order, self._start, self._idx, self._gm, forces, self.half, True)
        else:
            K.spread_multipoles(st.force, self._order, self._start, self._idx, self._gm, self._gd, self._dgd,
                                forces, dipoles, self.half, True)
        t = self._tick("spread", t)
        st.timings = self._timings
        st.solve(body_force)
        t = time.perf_counter()
        v = np.empty((self.n, 3))
        g = self.grid
        if gradient:
            grad = np.empty((self.n, 3, 3))
            K.interpolate_velocity_gradient(st.velocity, self._locality, self._idx, self._gm, self._gd, self._dgd, g.quad_y,
                                            g.cell_volume, self.half, v, grad)
        else:
            grad = None
            K.interpolate_velocity(st.velocity, self._locality, self._idx, self._gm, g.quad_y, g.cell_volume, self.half, v)
        if self.box.walls and self.n:
            K.wall_quadrature_correction(st.wall_gradient, self._idx, self._gm, self._gd, self._dgd, g.ny, g.dy,
                                         g.dx * g.dz, self.half, gradient, v, grad if gradient else self._nograd)
        self._tick("interpolate", t)
        self._nsolves += 1
        return v, grad, st.wall_stress.copy()

    @staticmethod
    def _strain_coords(grad):
        """Components e_k = B_k : E of the strain rate E = sym(grad)."""
        return np.einsum("kij,nij->nk", STRESSLET_BASIS, grad)

    @staticmethod
    def _rotation(grad):
        """W_k = (1/2) eps_kmi Gamma_im, with Gamma_im = <d_m u_i>."""
        return 0.5 * np.einsum("kmi,nim->nk", _EPS, grad)

    # ------------------------------------------------------------------ public
    def solve(self, positions, forces, torques=None, body_force=(0.0, 0.0, 0.0), fluid: bool = False,
              stresslet_guess=None, rotations: bool = True) -> MobilityResult:
        """Velocities, rotation rates and stresslets of the particles; see :meth:`_solve`."""
        self.warm_references_used = list(self.warm_references)
        self._new_references = []
        res = self._solve(positions, forces, torques, body_force, fluid, stresslet_guess, rotations)
        self.warm_references = self._new_references
        return res

    def _solve(self, positions, forces, torques=None, body_force=(0.0, 0.0, 0.0), fluid: bool = False,
               stresslet_guess=None, rotations: bool = True, warm_tol=None,
               fallback_guess=None) -> MobilityResult:
        """Velocities, rotation rates and stresslets of the particles.

        positions, forces, torques: (N, 3); body_force: uniform force density on the fluid
        (the driving pressure gradient, e.g. (0, 0, f^D)); fluid: also return the fluid
        velocity; stresslet_guess: (N, 3, 3) initial CG iterate (e.g. the previous step's);
        rotations=False: the caller needs no rotation rates, the result's ``rotations`` and
        ``strain_rates`` are None, and without stresslets the velocity gradient is not
        interpolated (V alone costs about a third of V and grad V); warm_tol: with a guess, the CG
        tolerance when the guess is useful (residual at most LUBRICATION_WARM_USEFUL of the
        right-hand side; otherwise the CG starts from ``fallback_guess`` (zero when None) at ``tol``).
        """
        nb.set_num_threads(min(self.threads, nb.config.NUMBA_NUM_THREADS))
        self._timings = {}
        self._nsolves = 0
        t_all = time.perf_counter()
        need_grad = rotations or self.stresslets
        # the dipole envelope is read by multipole spreading and the gradient interpolation only
        self._pos = self._set_positions(positions, dipoles=need_grad or fluid or torques is not None)
        forces = np.ascontiguousarray(forces, dtype=np.float64).reshape(self.n, 3)
        body = np.asarray(body_force, dtype=np.float64).reshape(3)
        dip0 = None
        if torques is not None:
            torques = np.asarray(torques, dtype=np.float64).reshape(self.n, 3)
            dip0 = np.ascontiguousarray(0.5 * np.einsum("ijk,nk->nij", _EPS, torques))
        ref = self._reference(stresslet_guess) if self.stresslets else None
        s = np.zeros((self.n, 5))
        iters, resid = 0, 0.0
        if ref is not None:
            # the forces and the start in one Stokes solve (FUSED_START_AGE)
            x0, strain0, age = ref
            start = np.einsum("nk,kij->nij", x0, STRESSLET_BASIS)
            v, grad, wall = self._stokes(forces, start if dip0 is None else dip0 + start, body)
            s, dv, dgrad, dwall, iters, resid, e0, age = self._fused_cg(x0, strain0, age, v, grad, wall, warm_tol,
                                                                     fallback_guess)
        else:
            v, grad, wall = self._stokes(forces, dip0, body, gradient=need_grad)
            age = 0
            if self.stresslets:
                e0 = self._strain_coords(grad)
                s, dv, dgrad, dwall, iters, resid = self._stresslet_cg(e0, stresslet_guess, warm_tol, fallback_guess)
        if self.stresslets:
            v = v + dv
            grad = grad + dgrad
            wall = wall + dwall
        stresslets = np.einsum("nk,kij->nij", s, STRESSLET_BASIS) if self.stresslets else np.zeros((self.n, 3, 3))
        if self.stresslets:
            # what a later solve starting from these stresslets needs: A s = e0 - (the residual left)
            self._new_references.append((self._strain_coords(stresslets), e0 - self._cg_residual, age, self._pos))
        rot = strain = None
        if rotations:
            rot = self._rotation(grad)
            strain = 0.5 * (grad + grad.transpose(0, 2, 1))
            strain -= np.eye(3)[None] * (np.trace(strain, axis1=1, axis2=2)[:, None, None] / 3.0)
        res = MobilityResult(velocities=v, rotations=rot, stresslets=stresslets,
                             strain_rates=strain, cg_iterations=iters, cg_residual=resid)
        if self.box.walls:
            res.wall_stress = wall
            res.force_on_fluid = (wall[0] + wall[1]) * self.box.L_x * self.box.L_z
        else:
            res.force_on_fluid = body * self.box.volume + forces.sum(axis=0)
        if fluid:
            dip = np.ascontiguousarray(stresslets if dip0 is None else stresslets + dip0)
            self._stokes(forces, dip, body, gradient=False)
            x, y, z = self.grid.coordinates()
            u = (self._torch.fluid_velocity() if self._torch is not None
                 else self.stokes.velocity[:, :, : self.grid.ny, :].copy())
            res.fluid = FluidField(x, y, z, u)
        res.solves = self._nsolves
        self._timings["total"] = time.perf_counter() - t_all
        res.timings = dict(self._timings)
        return res

    def _apply(self, s):
        """-E(s): minus the particle-averaged strain rates of stresslets s (N, 5); plus by-products."""
        dip = np.ascontiguousarray(np.einsum("nk,kij->nij", s, STRESSLET_BASIS))
        v, grad, wall = self._stokes(np.zeros((self.n, 3)), dip, np.zeros(3))
        return -self._strain_coords(grad), v, grad, wall

    def _stresslet_cg(self, e0, guess, warm_tol=None, fallback=None):
        """Preconditioned CG for A s = e0 with A s = -E(s); returns s and the accumulated flow.
        With ``warm_tol`` the guess is kept only if useful (see _solve), and then sets the tolerance;
        otherwise the CG starts from ``fallback`` (zero when None) at ``tol``."""
        t = time.perf_counter()
        n = self.n
        x = np.zeros((n, 5))
        dv = np.zeros((n, 3))
        dgrad = np.zeros((n, 3, 3))
        dwall = np.zeros((2, 3))
        bnorm = math.sqrt(_dot(e0, e0))
        if bnorm == 0.0:
            self._cg_residual = e0
            return x, dv, dgrad, dwall, 0, 0.0
        r = e0.copy()
        tol = self.tol
        if guess is not None:
            x = self._strain_coords(np.asarray(guess, dtype=np.float64).reshape(n, 3, 3))
            ax, dv, dgrad, dwall = self._apply(x)
            r = e0 - ax
            if warm_tol is not None:
                if math.sqrt(_dot(r, r)) <= LUBRICATION_WARM_USEFUL * bnorm:
                    tol = warm_tol
                elif fallback is not None:         # a start worse than half of zero's: the fallback
                    x = self._strain_coords(np.asarray(fallback, dtype=np.float64).reshape(n, 3, 3))
                    ax, dv, dgrad, dwall = self._apply(x)
                    r = e0 - ax
                else:                              # ... or zero
                    x, r = np.zeros((n, 5)), e0.copy()
                    dv, dgrad, dwall = np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((2, 3))
        self._tick("cg", t)
        return self._cg_loop(x, r, dv, dgrad, dwall, bnorm, tol)

    def _reference(self, guess):
        """(x, A x, age) of the previous solve that returned the stresslets ``guess``, if it may be
        fused into this solve's Stokes solve (FUSED_START_AGE, FUSED_START_MOVE); else None."""
        if guess is None or not self.warm_references_used or self.n == 0:
            return None
        x = self._strain_coords(np.asarray(guess, dtype=np.float64).reshape(self.n, 3, 3))
        for x_ref, strain, age, pos in self.warm_references_used:
            if age < FUSED_START_AGE and np.array_equal(x_ref, x) and self._moved(pos) <= FUSED_START_MOVE:
                return x_ref, strain, age
        return None

    def _moved(self, pos):
        """The largest minimum-image displacement from ``pos`` to the current positions, in smallest radii."""
        return float(max_displacement(self._pos, pos, self.box.lengths, self.box.periodic)) / float(np.min(self.radii))

    def _fused_cg(self, x0, strain0, age, v, grad, wall, warm_tol, fallback):
        """The stresslet CG from x0 after one Stokes solve of the forces and x0 (v, grad, wall):
        its strain rates are the residual e0 - A x0, and e0 is estimated with strain0 ~ A x0. Returns
        _stresslet_cg's tuple with the increments taken relative to (v, grad, wall), then e0 and the
        age of its estimate (0 when the start was not useful and e0 was recomputed)."""
        t = time.perf_counter()
        n = self.n
        r = self._strain_coords(grad)           # A s = -E(s): the residual e0 - A x0 is E(forces + x0)
        e0 = r + strain0
        bnorm = math.sqrt(_dot(e0, e0))
        zero = (np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((2, 3)))
        useful = warm_tol is None or math.sqrt(_dot(r, r)) <= LUBRICATION_WARM_USEFUL * bnorm
        if bnorm > 0.0 and useful:
            self._tick("cg", t)
            out = self._cg_loop(x0.copy(), r, *zero, bnorm, self.tol if warm_tol is None else warm_tol)
            return (*out, e0, age + 1)
        # the start is not useful (or e0 estimated as zero): take it out again (one more Stokes solve),
        # then as _stresslet_cg from the fallback at tol, with the exact e0
        ax, vs, gs, ws = self._apply(x0)
        e0 = r + ax
        self._tick("cg", t)
        s, dv, dgrad, dwall, it, resid = self._stresslet_cg(e0, fallback)
        return s, dv - vs, dgrad - gs, dwall - ws, it, resid, e0, 0

    def _cg_loop(self, x, r, dv, dgrad, dwall, bnorm, tol):
        """Preconditioned CG iterations from iterate x with residual r (relative to bnorm) until tol;
        the flow of the steps is accumulated in dv, dgrad, dwall. The residual left is kept in
        ``_cg_residual``."""
        t = time.perf_counter()
        precond = self._precond[:, None]
        z = precond * r
        p = z.copy()
        rz = _dot(r, z)
        resid = math.sqrt(_dot(r, r)) / bnorm
        it = 0
        self._tick("cg", t)
        while resid > tol and it < self.max_iter:
            ap, vp, gp, wp = self._apply(p)
            t = time.perf_counter()
            alpha = rz / _dot(p, ap)
            x += alpha * p
            dv += alpha * vp
            dgrad += alpha * gp
            dwall += alpha * wp
            r -= alpha * ap
            it += 1
            resid = math.sqrt(_dot(r, r)) / bnorm
            z = precond * r
            rz_new = _dot(r, z)
            p = z + (rz_new / rz) * p
            rz = rz_new
            self._tick("cg", t)
        if resid > tol:
            warnings.warn(ConvergenceWarning(
                f"stresslet CG stopped after {it} iterations (max_iter) at relative residual {resid:.3g}, "
                f"above tol {tol:g}"), stacklevel=4)
        self._cg_residual = r
        return x, dv, dgrad, dwall, it, float(resid)
