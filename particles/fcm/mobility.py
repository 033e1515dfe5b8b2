"""FCM mobility problem with the lubrication correction: particles.Mobility.

particles.fcm.fcm_mobility solves the FCM problem (velocities, rotation rates and rigidity stresslets;
docs/physics.md section 2). With ``lubrication=True`` the near-field resistance FCM does not
resolve (particles.near_field.lubrication) is added: F, T = applied + lubrication forces and torques, solved
together with the mobility by GMRES on (I - M L) x = M f, x = (U, W), each iteration one FCM solve.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from ..backends import FLOAT32_TOL_FLOOR, check_backend
from .box import Box
from ..errors import ConvergenceWarning
from .fcm_mobility import (FUSED_START_AGE, FUSED_START_MOVE, LUBRICATION_WARM_USEFUL, STRESSLET_BASIS,  # noqa: F401
                           FCMMobility, FluidField, MobilityResult, check_radii)
from ..near_field.lubrication import Correction, LubricationOperator, preconditioner_kind

__all__ = ["Mobility", "MobilityResult", "FluidField", "STRESSLET_BASIS"]

#: With ``lubrication_warm_start``, the lubrication GMRES's inner stresslet CG solves start from the
#: stresslets of the same GMRES iteration of the previous coupled solve and stop at this fraction
#: of ``tol``: a finer inner solve, so that GMRES sees as consistent an operator as from cold starts
#: (at the plain ``tol`` the warm starts raised GMRES from 4 to 7 iterations per step), in fewer CG
#: iterations than from zero.
LUBRICATION_WARM_TOL = 0.1
#: With ``lubrication_velocity_start``, a coupled solve first tries the previous coupled solve's
#: answer x = (U, W): one FCM solve with the lubrication forces of x gives the residual
#: M (F - R x) - x of the coupled system, and x is kept when that residual is at most the GMRES
#: tolerance times ||x|| (that solve is then the answer); otherwise, while it is at most this
#: fraction of ||x||, GMRES solves for the correction from x; above it (a jump), the solve starts
#: afresh as without the start (one FCM solve spent on it).
LUBRICATION_START_USEFUL = 0.5


class Mobility(FCMMobility):
    """FCM mobility solver for N particles of given radii in a :class:`Box`.

    Parameters
    ----------
    box : Box
    radii : (N,) particle radii (units of a).
    grid_spacing : target grid spacing (the actual one is <= it); a/3 by default.
    stresslets : solve for the rigidity stresslets (False: S = 0, one Stokes solve).
    tol : relative residual of the stresslet conjugate gradients.
    mu : fluid viscosity.
    support : truncation radius of the envelopes in units of the monopole width s = a/sqrt(pi).
    max_iter : cap on CG iterations.
    threads : threads for FFTW and the Numba kernels (default: Numba's).
    planner : FFTW planner flag ("FFTW_MEASURE", "FFTW_ESTIMATE", ...); ESTIMATE plans are
        the same in every process, MEASURE plans are chosen by timing unless taken from
        imported wisdom (``particles.fcm.planning``; the dynamics does this per run).
    lubrication : add the near-field resistance FCM does not resolve (particles.near_field.lubrication: squeeze,
        wall normal, tangential pair and wall modes): ``solve`` then returns the velocities and rotation
        rates with F, T = applied + lubrication forces and torques, solved together (GMRES on
        (I - M L) x = M f, x = (U, W), each iteration one mobility solve, to ``lubrication_tol``;
        right-preconditioned by the near-field model of LubricationOperator.preconditioner).
    lubrication_preconditioner : "chebyshev" (default; a polynomial in the sparse near-field
        matrix, on the backend's device), "multigrid" (pyamg V-cycles, host) or "none"; True and
        False mean "chebyshev" and "none".
    lubrication_warm_start : with stresslets, start the coupled solve's first stresslet CG (without
        the lubrication forces) from the previous coupled solve's first, at ``tol``, and each GMRES
        iteration's from the same iteration's of the previous coupled solve, at LUBRICATION_WARM_TOL
        times ``tol`` (``lubrication_guesses``, first solve first; ``lubrication_guesses_used`` are
        those the last solve started from, which a checkpoint keeps); False: the first solve from
        the caller's ``stresslet_guess``, every inner CG from zero.
    lubrication_velocity_start : start the coupled solve from the previous coupled solve's answer
        (``lubrication_start``; LUBRICATION_START_USEFUL): kept, when its residual is within the
        GMRES tolerance, at the cost of one FCM solve; False: every coupled solve from M f.
    backend : "numba" (Numba kernels + FFTW, float64, CPU) or "torch" (particles.backends.torch_fcm: the
        spreading, Stokes solve and interpolation as torch operations, on ``device``).
    device : "cpu", "cuda" or "cuda:N" (torch backend only).
    precision : "float64" or "float32" (the torch backend's grid arithmetic; the CG and the
        results stay float64). float32 refuses tolerances below particles.backends.torch_fcm.FLOAT32_TOL_FLOOR.
    """

    def __init__(self, box: Box, radii, grid_spacing: float | None = None, stresslets: bool = True,
                 tol: float = 1e-2, mu: float = 1.0, support: float = 4.0, max_iter: int = 200,
                 threads: int | None = None, planner: str = "FFTW_MEASURE", lubrication: bool = False,
                 lubrication_tol: float = 1e-8, backend: str = "numba", device: str = "cpu",
                 precision: str = "float64", lubrication_preconditioner: str | bool = "chebyshev",
                 lubrication_warm_start: bool = True, lubrication_velocity_start: bool = True):
        check_backend(backend, device, precision,
                      tols=[("tol", tol if stresslets else None),
                            ("lubrication_tol", lubrication_tol if lubrication else None)])
        check_radii(radii, tol, support)
        self.lubrication = bool(lubrication)
        self.lubrication_tol = float(lubrication_tol)
        self.lubrication_preconditioner = preconditioner_kind(lubrication_preconditioner)
        self._lub_correction = self._lub_device_correction = None
        self.lubrication_warm_start = bool(lubrication_warm_start)
        self.lubrication_guesses, self.lubrication_guesses_used = [], []
        # the previous coupled solve's answer x = (U, W) raveled (6N,) (LUBRICATION_START_USEFUL); ``_used``:
        # the one the last solve started from, which a checkpoint keeps
        self.lubrication_velocity_start = bool(lubrication_velocity_start)
        self.lubrication_start = self.lubrication_start_used = None
        super().__init__(box, radii, grid_spacing=grid_spacing, stresslets=stresslets, tol=tol, mu=mu,
                         support=support, max_iter=max_iter, threads=threads, planner=planner, backend=backend,
                         device=device, precision=precision)

    def _prepare(self, radii, grid_spacing):
        """The lubrication table of these radii and grid (made now if it is missing), before planning."""
        if self.lubrication:
            self._lub_correction = Correction.for_radii(radii, grid_spacing)

    def solve(self, positions, forces, torques=None, body_force=(0.0, 0.0, 0.0), fluid: bool = False,
              stresslet_guess=None, rotations: bool = True) -> MobilityResult:
        """Velocities, rotation rates and stresslets of the particles (with the lubrication
        correction when the mobility was made with ``lubrication=True``); see :meth:`_solve`."""
        if not self.lubrication:
            return super().solve(positions, forces, torques, body_force, fluid, stresslet_guess, rotations)
        self.warm_references_used = list(self.warm_references)
        self._new_references = []
        res = _CoupledSolve(self, positions, forces, torques, body_force, stresslet_guess, rotations).run(fluid)
        self.warm_references = self._new_references
        return res

    def _lubrication_operator(self, positions):
        """The lubrication operator at ``positions``: on the backend's device (particles.backends.torch_lubrication)
        or on the host (particles.near_field.lubrication.LubricationOperator)."""
        kind = preconditioner_kind(self.lubrication_preconditioner)
        if self._torch is not None:
            from ..backends.torch_lubrication import DeviceCorrection, TorchLubrication

            if self._lub_device_correction is None:
                self._lub_device_correction = DeviceCorrection(self._lub_correction, self._torch.device)
            op = TorchLubrication(positions, self.radii, self.box.lengths, self.box.walls, self.mu,
                                  self._lub_device_correction, self._torch.device, kind)
        else:
            op = LubricationOperator(positions, self.radii, self.box.lengths, self.box.walls, self.mu,
                                     self._lub_correction)
        return op, kind


class _CoupledSolve:
    """One lubricated solve of a Mobility: GMRES on (I - M L) x = M f for x = (U, W), right-preconditioned
    by the near-field model, each iteration one FCM solve (its stresslet CG warm-started from the same
    iteration's of the previous coupled solve)."""

    def __init__(self, mob, positions, forces, torques, body_force, stresslet_guess, rotations):
        t_setup = time.perf_counter()
        self.mob, self.positions, self.body_force = mob, positions, body_force
        self.stresslet_guess, self.rotations = stresslet_guess, rotations
        n = self.n = mob.n
        self.op, kind = mob._lubrication_operator(positions)
        self.forces = np.asarray(forces, dtype=np.float64).reshape(n, 3)
        self.torques = np.zeros((n, 3)) if torques is None else np.asarray(torques, dtype=np.float64).reshape(n, 3)
        self.start = mob.lubrication_start if mob.lubrication_velocity_start else None
        mob.lubrication_start_used = self.start
        # right preconditioning, (A P) y = x0, x = P y: GMRES then measures the true residual
        if mob._torch is not None:
            self.resistance, self._apply_precond = self.op.resistance, self.op.precondition
        else:
            self.resistance, built = self.op.matrix.dot, []

            def apply_precond(y):                     # built when GMRES first needs it (a start kept needs none)
                if not built:
                    built.append(self.op.preconditioner(kind))
                return built[0](y)
            self._apply_precond = apply_precond
        # the whole coupled solve's cost split: every FCM solve's phases, plus the lubrication's own
        self.timings = {"lubrication_setup": time.perf_counter() - t_setup}
        self.work = [0, 0]                            # Stokes solves, CG iterations of all the FCM solves
        self.count = [0]

    def solve(self, *args, **kw):
        """One FCM solve, its costs added to the coupled solve's."""
        r = self.mob._solve(*args, **kw)
        for key, value in r.timings.items():
            self.timings[key] = self.timings.get(key, 0.0) + value
        self.work[0] += r.solves
        self.work[1] += r.cg_iterations
        return r

    def precond(self, y):
        t = time.perf_counter()
        out = self._apply_precond(y)
        self.timings["lubrication_preconditioner"] = self.timings.get("lubrication_preconditioner", 0.0) + (
            time.perf_counter() - t)
        return out

    def lubricated(self, x):
        """Lubrication forces and torques (N, 3) of velocities and rotation rates x = (U, W)."""
        n = self.n
        ft = -self.resistance(x)
        return ft[: 3 * n].reshape(n, 3), ft[3 * n:].reshape(n, 3)

    def finish(self, res, x, f_lub, t_lub, iterations):
        self.mob.lubrication_start = x
        res.timings = self.timings
        res.solves, res.cg_iterations = self.work
        res.lubrication_forces, res.lubrication_torques = f_lub, t_lub
        res.lubrication_stress = self.op.stresslets(res.velocities, res.rotations)
        res.lubrication_iterations = iterations
        if not self.rotations:
            res.rotations = res.strain_rates = None
        return res

    def _inactive(self, fluid):
        """No pair or wall in range: one FCM solve; the starts wait for the next coupled solve (and a
        checkpoint keeps them)."""
        mob, n = self.mob, self.n
        mob.lubrication_guesses_used = list(mob.lubrication_guesses)
        res = mob._solve(self.positions, self.forces, self.torques, self.body_force, fluid, self.stresslet_guess,
                         self.rotations)
        res.lubrication_forces = np.zeros((n, 3))
        res.lubrication_torques = np.zeros((n, 3))
        res.lubrication_stress = np.zeros((n, 3, 3))
        return res

    def _try_start(self, start, rtol):
        """LUBRICATION_START_USEFUL: the residual of the previous answer, M (f - R xs) - xs, in one FCM
        solve with its lubrication forces (from the caller's guess, the previous answer's stresslets).
        Returns (result or None, xs or None, r0, ||xs||): the result when xs is kept as the answer."""
        xs = start
        f_s, t_s = self.lubricated(xs)
        trial = self.solve(self.positions, self.forces + f_s, self.torques + t_s, self.body_force, False,
                           self.stresslet_guess, True)
        r0 = np.concatenate([trial.velocities.ravel(), trial.rotations.ravel()]) - xs
        scale = float(np.linalg.norm(xs))
        r0_norm = float(np.linalg.norm(r0))
        if r0_norm <= rtol * scale:
            return self.finish(trial, xs, f_s, t_s, 0), xs, r0, scale
        if not r0_norm <= LUBRICATION_START_USEFUL * scale:
            xs = None
        return None, xs, r0, scale

    def _first(self, guesses):
        """The first solve (without the lubrication forces), from the previous first solve's stresslets
        at tol (the caller's guess, the previous coupled answer, is another problem's: 4 CG iterations at
        N = 6875 from 0.7 of zero's residual); that start not useful, from the caller's, as without starts."""
        mob = self.mob
        if guesses:
            return self.solve(self.positions, self.forces, self.torques, self.body_force, False, guesses[0], True,
                              warm_tol=mob.tol, fallback_guess=self.stresslet_guess)
        return self.solve(self.positions, self.forces, self.torques, self.body_force, False, self.stresslet_guess,
                          True)

    def run(self, fluid):
        mob = self.mob
        if not self.op.active:
            return self._inactive(fluid)
        # the solves start from the same solve's stresslets of the previous coupled solve: [0] the
        # first solve's (without the lubrication forces), then one per GMRES iteration
        guesses = mob.lubrication_guesses if mob.stresslets and mob.lubrication_warm_start else []
        mob.lubrication_guesses_used = list(guesses)
        # the mobility is only as exact as its stresslet CG: ask GMRES for no more than that
        rtol = max(mob.lubrication_tol, mob.tol) if mob.stresslets else mob.lubrication_tol
        xs = scale = None
        if self.start is not None and not fluid:
            done, xs, r0, scale = self._try_start(self.start, rtol)
            if done is not None:
                return done
        # unknowns x = (U, W): the tangential modes couple translation and rotation
        if xs is not None:
            # the correction from the previous answer (its right-hand side r0 in hand, GMRES from zero)
            self.kept = list(guesses[:1])
            self.guesses = guesses[1:]
            x0 = r0
        else:
            first = self._first(guesses)
            self.guesses = guesses[1:] if guesses else guesses
            self.kept = [first.stresslets]
            x0 = np.concatenate([first.velocities.ravel(), first.rotations.ravel()])
        self.warm_tol = LUBRICATION_WARM_TOL * mob.tol
        if mob.precision == "float32":               # no finer than float32 reaches
            self.warm_tol = max(self.warm_tol, FLOAT32_TOL_FLOOR)
        x = self._gmres(x0, xs, rtol, scale)
        f_lub, t_lub = self.lubricated(x)
        res = self.solve(self.positions, self.forces + f_lub, self.torques + t_lub, self.body_force, fluid,
                         self.stresslet_guess, True)
        return self.finish(res, x, f_lub, t_lub, self.count[0])

    def matvec(self, x):
        """(I - M L) x, one FCM solve of the lubrication forces of x (its CG from this iteration's
        stresslets of the previous coupled solve)."""
        n = self.n
        k = self.count[0]
        self.count[0] += 1
        ft = -self.resistance(x)
        guess = self.guesses[k] if k < len(self.guesses) else None
        r = self.solve(self.positions, ft[: 3 * n].reshape(n, 3), ft[3 * n:].reshape(n, 3), (0.0, 0.0, 0.0),
                       False, guess, rotations=True, warm_tol=None if guess is None else self.warm_tol)
        self.kept.append(r.stresslets)
        return x - np.concatenate([r.velocities.ravel(), r.rotations.ravel()])

    def _gmres(self, x0, xs, rtol, scale):
        """GMRES for the coupled x: from x0 = M f, or (a kept start xs) for the correction from xs."""
        from scipy.sparse.linalg import LinearOperator, gmres

        n = self.n
        a = LinearOperator((6 * n, 6 * n), matvec=lambda y: self.matvec(self.precond(y)), dtype=np.float64)
        if xs is None:
            y, info = gmres(a, x0, x0=x0, rtol=rtol, atol=0.0, restart=min(6 * n, 40), maxiter=3)
            x = self.precond(y)
            bound = rtol * np.linalg.norm(x0)
        else:
            # the same test as the start's: residual at most rtol ||xs||
            bound = rtol * scale
            y, info = gmres(a, x0, rtol=0.0, atol=bound, restart=min(6 * n, 40), maxiter=3)
            x = xs + self.precond(y)
        self.mob.lubrication_guesses = list(self.kept)
        if info != 0:
            r = np.linalg.norm(x0 - self.matvec(x if xs is None else x - xs)) / max(bound / rtol, 1e-300)
            warnings.warn(ConvergenceWarning(f"lubrication GMRES stopped after {self.count[0]} iterations at "
                                             f"relative residual {r:.3g}, above {rtol:g}"), stacklevel=4)
        return x
