"""The time stepper in strain of the forward suspension balance model (continuum.sbm_problem).

gamma: stiffly accurate, L-stable ESDIRK (Kennedy-Carpenter ESDIRK3(2)4L[2]SA, the default, or
ESDIRK4(3)6L[2]SA, or TR-BDF2 with its 3rd-order companion) with an embedded max-norm error
estimate on phi and a step controller. Each stage is a simplified Newton solve with the
problem's Jacobian, evaluated at the first stage's starting guess and kept for the next step
while Newton contracts fast, with one band LU per step. Starting guesses extrapolate the
previous step and the earlier stages; output strains are reached by cubic Hermite dense
output. ``integrate(..., steps=...)`` replays a step sequence (finite-difference sensitivities).

StrainStepper is mixed into continuum.sbm.ChannelSBM with the problem (continuum.sbm_problem.SBMProblem):
it uses the problem's _evaluate, _local_jacobian, _newton_solver, _mass, _mass_solve,
admissible, initial_state and split, and its params, num, stats and tableau.
"""

from __future__ import annotations

import math
import sys
import time as _time
from dataclasses import dataclass, field

import numpy as np

from .sbm_problem import SBMError, SBMSolveError

@dataclass(frozen=True)
class Tableau:
    """Stiffly accurate ESDIRK tableau (explicit first stage); b = last row of A."""

    name: str
    A: np.ndarray
    bhat: np.ndarray
    order: int
    embedded: int  # order of bhat

    @property
    def error_order(self):
        """The local error estimate (b - bhat) scales as dt^error_order."""
        return min(self.order, self.embedded) + 1

    @property
    def c(self):
        return self.A.sum(axis=1)

    @property
    def gamma(self):
        return self.A[-1, -1]

    def predictor(self, i):
        """Weights (w_x, w_xdot, w_Y) of the stage-i starting guess w_x x + w_xdot dt xdot + sum_j w_Y[j-1] Y_j:
        the polynomial in tau = (gamma - gamma_n) / dt through x and its slope at tau = 0 and through
        the earlier stage values Y_j (j = 1 ... i - 1) at tau = c_j, evaluated at c_i."""
        c = self.c
        k = np.arange(i + 1)
        V = np.vstack([k == 0, k == 1] + [c[j] ** k for j in range(1, i)]).astype(float)
        w = np.linalg.solve(V.T, c[i] ** k)
        return w[0], w[1], w[2:]


def _esdirk3():
    g = 1767732205903 / 4055673282236
    A = np.array([
        [0.0, 0.0, 0.0, 0.0],
        [g, g, 0.0, 0.0],
        [2746238789719 / 10658868560708, -640167445237 / 6845629431997, g, 0.0],
        [1471266399579 / 7840856788654, -4482444167858 / 7529755066697, 11266239266428 / 11593286722821, g],
    ])
    bhat = np.array([2756255671327 / 12835298489170, -10771552573575 / 22201958757719,
                     9247589265047 / 10645013368117, 2193209047091 / 5459859503100])
    return Tableau("esdirk3", A, bhat, 3, 2)


def _trbdf2():
    d = 1.0 - math.sqrt(2.0) / 2.0
    w = math.sqrt(2.0) / 4.0
    A = np.array([[0.0, 0.0, 0.0], [d, d, 0.0], [w, w, d]])
    bhat = np.array([(1.0 - w) / 3.0, (3.0 * w + 1.0) / 3.0, d / 3.0])
    return Tableau("trbdf2", A, bhat, 2, 3)


def _esdirk4():
    """Kennedy-Carpenter ESDIRK4(3)6L[2]SA (the implicit part of ARK4(3)6L[2]SA), gamma = 1/4."""
    A = np.zeros((6, 6))
    A[1, :2] = [1 / 4, 1 / 4]
    A[2, :3] = [8611 / 62500, -1743 / 31250, 1 / 4]
    A[3, :4] = [5012029 / 34652500, -654441 / 2922500, 174375 / 388108, 1 / 4]
    A[4, :5] = [15267082809 / 155376265600, -71443401 / 120774400, 730878875 / 902184768, 2285395 / 8070912, 1 / 4]
    A[5, :] = [82889 / 524892, 0.0, 15625 / 83664, 69875 / 102672, -2260 / 8211, 1 / 4]
    bhat = np.array([4586570599 / 29645900160, 0.0, 178811875 / 945068544, 814220225 / 1159782912,
                     -3700637 / 11593932, 61727 / 225920])
    return Tableau("esdirk4", A, bhat, 4, 3)


TABLEAUX = {"esdirk3": _esdirk3(), "trbdf2": _trbdf2(), "esdirk4": _esdirk4()}


# Newton: iterations per stage; convergence rate above which the Jacobian is not kept for the next step
NEWTON_MAXIT = 20
REUSE_RATE = 0.03


@dataclass
class _Run:
    """The state of one integration: the accepted solution at (gam, tim), the next step dt, the kept
    Jacobian and Newton solver, and the outputs filled so far (``steps``: the replayed steps)."""

    gamma_out: np.ndarray
    g_end: float
    steps: np.ndarray | None
    x: np.ndarray
    xdot: np.ndarray
    F0: np.ndarray
    U0: float
    out: np.ndarray
    out_t: np.ndarray
    out_U: np.ndarray
    c: np.ndarray
    preds: list
    gam: float = 0.0
    tim: float = 0.0
    dt: float = 0.0
    k_out: int = 0
    k_step: int = 0
    prev: tuple | None = None
    jac: object = None
    keep: bool = False
    solve: object = None
    solve_key: tuple | None = None
    history: list = field(default_factory=list)
    bar: object = None

    @property
    def replay(self):
        return self.steps is not None


def _check_request(gamma_out, steps):
    """(gamma_out, its last value, steps or None) checked: SBMError for an impossible request."""
    gamma_out = np.asarray(gamma_out, dtype=float)
    if gamma_out.ndim != 1 or gamma_out.size == 0 or gamma_out.min() < 0 or np.any(np.diff(gamma_out) < 0):
        raise SBMError("sbm: output strains must be a non-empty increasing list of values >= 0")
    g_end = float(gamma_out[-1])
    if steps is not None:
        steps = np.asarray(steps, dtype=float)
        if steps.ndim != 1 or not np.all(np.isfinite(steps)) or np.any(steps <= 0):
            raise SBMError("sbm: steps must be a 1-D list of positive strain steps")
        total = float(np.cumsum(steps)[-1]) if steps.size else 0.0
        if abs(total - g_end) > 1e-10 * max(g_end, 1.0):
            raise SBMError(f"sbm: the steps sum to {total:.12g}, not to the last output strain {g_end:.12g}")
    return gamma_out, g_end, steps


def _hermite(th):
    """The cubic Hermite weights (h00, h10, h01, h11) at th."""
    return 2 * th**3 - 3 * th**2 + 1, th**3 - 2 * th**2 + th, -2 * th**3 + 3 * th**2, th**3 - th**2


class StrainStepper:
    """ESDIRK integration in strain of M dPhi/dgamma = F(Phi) with error control (see the module)."""

    def _stage(self, base, theta, guess, solve, ntol, full=False):
        """Solve M Y - theta F(Y) = base by simplified Newton from the first admissible of the ``guess`` states
        (``full``: Newton, with the Jacobian of every iterate; the fallback of replayed steps).

        Returns (Y, F, U_z, iterations, rate) with F = (M Y - base) / theta from the stage
        equation, U_z of the last evaluated iterate; None if Newton fails or diverges.
        Converged when the update, or its contraction estimate rate / (1 - rate) |dY|, is <= ntol.
        """
        for Y in guess:  # candidates, best first
            ev = self._evaluate(Y, check=True)
            if ev is not None:
                break
        else:
            return None
        F, U_z = ev
        prev, rate = None, 0.0
        for it in range(NEWTON_MAXIT):
            if full:
                solve = self._newton_solver(self._local_jacobian(Y), theta)
                if solve is None:
                    return None
            dY = solve(base + theta * F - self._mass(Y))
            self.stats.newton += 1
            nrm = np.max(np.abs(dY))
            if not np.isfinite(nrm):
                return None
            if prev is not None:
                rate = nrm / prev
            if nrm <= ntol or (prev is not None and rate < 1.0 and rate / (1.0 - rate) * nrm <= ntol):
                Yn = Y + dY
                if self.admissible(Yn):
                    return Yn, (self._mass(Yn) - base) / theta, U_z, it + 1, rate
            if prev is not None and (rate > 0.9 or rate ** (NEWTON_MAXIT - 1 - it) / (1.0 - rate) * nrm > ntol):
                return None
            for _ in range(8):  # damp the update until phi stays in [0, phi_max)
                ev = self._evaluate(Y + dY, check=True)
                if ev is not None:
                    break
                dY = 0.5 * dY
            else:
                return None
            Y = Y + dY
            F, U_z = ev
            prev = nrm
        return None

    def integrate(self, gamma_out, progress=False, callback=None, steps=None):
        """Integrate from the uniform state at gamma = 0 to max(gamma_out).

        Returns (states (ngo, ns*ndof), times t(gamma_out), U_z(gamma_out)). The accepted
        strain steps are left in ``self.step_history``. With ``steps`` (e.g. another run's
        step_history, summing to max(gamma_out)) exactly those steps are taken, in order,
        with no error control and no rejection: for perturbed parameters the discrete map is
        then smooth, so finite differences of the outputs are derivatives of the discrete
        model (use a tight ``newton_tol``). A stage whose Newton solve fails is then an
        SBMSolveError.
        """
        gamma_out, g_end, steps = _check_request(gamma_out, steps)
        t0 = _time.perf_counter()
        run = self._start(gamma_out, g_end, steps, progress)
        while run.k_out < gamma_out.size and (run.gam < g_end * (1 - 1e-14) or (run.replay and run.k_step < steps.size)):
            if run.replay:
                if run.k_step >= steps.size:
                    break
                run.dt = float(steps[run.k_step])
            else:
                if self.stats.steps + self.stats.rejected >= self.num.max_steps:
                    raise SBMSolveError(f"sbm: more than {self.num.max_steps} steps before gamma = {g_end:g}")
                run.dt = min(run.dt, g_end - run.gam)
            stages = self._stages(run)
            if stages is None:
                continue
            err = self._error(run, stages[0], stages[3])
            if err is not None:
                self._accept(run, *stages, err, callback)
        if run.bar is not None:
            run.bar.close()
        self.step_history = np.array(run.history)
        self.stats.wall += _time.perf_counter() - t0
        return run.out, run.out_t, run.out_U

    def _start(self, gamma_out, g_end, steps, progress):
        """The run at gamma = 0: the uniform state, its outputs at gamma_out <= 0, the first step, the bar."""
        self.step_history = np.empty(0)
        x = self.initial_state()
        F0, U0 = self._evaluate(x)
        tab = self.tableau
        n = gamma_out.size
        run = _Run(gamma_out, g_end, steps, x, self._mass_solve(F0), F0, U0, np.empty((n, x.size)), np.empty(n),
                   np.empty(n), tab.c, [None] + [tab.predictor(i) for i in range(1, tab.A.shape[0])])
        while run.k_out < n and gamma_out[run.k_out] <= 0.0:
            run.out[run.k_out], run.out_t[run.k_out], run.out_U[run.k_out] = x, 0.0, U0
            run.k_out += 1
        run.dt = min(self.num.dt0, g_end) if g_end > 0 else 0.0
        if progress and g_end > 0:
            from .progress import progress_bar

            run.bar = progress_bar(g_end, unit="strain", desc="sbm", leave=not sys.stderr.isatty(),
                                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} [{elapsed}<{remaining}, {rate_fmt}]")
        return run

    def _predict(self, run, i, Yst):
        """Stage-i starting guesses, best first (the caller takes the first admissible one)."""
        x, xdot, dt, c = run.x, run.xdot, run.dt, run.c
        if i == 1 and run.prev is not None:  # the previous step's cubic Hermite, extrapolated
            xp, xdp, dtp = run.prev
            h00, h10, h01, h11 = _hermite(c[1] * dt / dtp + 1.0)
            guess = h00 * xp + h10 * dtp * xdp + h01 * x + h11 * dtp * xdot
        else:  # the polynomial through x, dt xdot and this step's earlier stages
            wx, wd, wY = run.preds[i]
            guess = wx * x + (wd * dt) * xdot
            for jj in range(1, i):
                guess = guess + wY[jj - 1] * Yst[jj]
        return guess, x + dt * c[i] * xdot, x

    def _stages(self, run):
        """The stages of one step of size run.dt: (F of each stage, U_z of each, last stage value, the
        largest Newton rate), or None when a stage failed and the step was rejected (dt reduced)."""
        tab, dt = self.tableau, run.dt
        theta = dt * tab.gamma
        s = tab.A.shape[0]
        Fs, Us, Yst = [None] * s, [None] * s, [None] * s
        guesses1 = self._predict(run, 1, Yst)
        fresh = False
        if run.jac is None or not run.keep:  # at the first admissible guess of the first implicit stage
            at = next((g for g in guesses1 if self.admissible(g)), run.x)
            run.jac, fresh = self._local_jacobian(at), True
        if run.solve_key != (id(run.jac), theta):
            run.solve, run.solve_key = self._newton_solver(run.jac, theta), (id(run.jac), theta)
        Fs[0], Us[0] = run.F0, run.U0
        Mx = self._mass(run.x)
        rate_max, Ys = 0.0, run.x
        for i in range(1, s):
            base = Mx + dt * sum(tab.A[i, jj] * Fs[jj] for jj in range(i))
            guess = guesses1 if i == 1 else self._predict(run, i, Yst)
            res, fresh = self._stage_solve(run, base, theta, guess, Ys, fresh)
            if res is None:
                self._reject_failed(run, i)
                return None
            Ys, Fs[i], Us[i], _, rate = res
            Yst[i] = Ys
            rate_max = max(rate_max, rate)
        return Fs, Us, Ys, rate_max

    def _stage_solve(self, run, base, theta, guess, Ys, fresh):
        """One stage with the kept Jacobian, else a fresh one at Ys, else (replayed) Newton proper;
        returns (the _stage result or None, whether the Jacobian is fresh)."""
        ntol = self.num.newton_tolerance
        res = self._stage(base, theta, guess, run.solve, ntol) if run.solve is not None else None
        if res is None and not fresh:
            run.jac, fresh = self._local_jacobian(Ys), True
            run.solve, run.solve_key = self._newton_solver(run.jac, theta), (id(run.jac), theta)
            res = self._stage(base, theta, guess, run.solve, ntol) if run.solve is not None else None
        if res is None and run.replay:  # a replayed step cannot be shortened: Newton proper
            res = self._stage(base, theta, guess, None, ntol, full=True)
        return res, fresh

    def _reject_failed(self, run, stage):
        """A step whose ``stage`` did not converge: a quarter of the step, or SBMSolveError (replayed; underflow)."""
        run.keep = False
        if run.replay:
            raise SBMSolveError(
                f"sbm: replayed step {run.k_step} (gamma = {run.gam:.6g}, dt = {run.dt:.6g}): the Newton solve of "
                f"stage {stage} did not converge to newton_tol = {self.num.newton_tolerance:g}")
        self.stats.rejected += 1
        run.dt *= 0.25
        if run.dt < 1e-12 * max(1.0, run.gam):
            raise SBMSolveError(
                f"sbm: step size underflow at gamma = {run.gam:.6g}: the state left [0, phi_max) "
                f"(max phi = {self.split(run.x).sum(axis=0).max():.6g}); the local model jams without xi > 0")

    def _error(self, run, Fs, rate_max):
        """The embedded error estimate over the tolerance (0 when replayed), or None when the step is
        rejected (dt reduced by the controller)."""
        if run.replay:
            return 0.0
        tab = self.tableau
        b = tab.A[-1]
        errv = self._mass_solve(run.dt * sum((b[jj] - tab.bhat[jj]) * Fs[jj] for jj in range(len(Fs))))
        err = np.max(np.abs(errv)) / self.num.tol
        if err > 1.0:
            self.stats.rejected += 1
            run.keep = rate_max <= REUSE_RATE
            run.dt *= max(0.2, 0.9 * err ** (-1.0 / tab.error_order))
            return None
        return err

    def _accept(self, run, Fs, Us, Ys, rate_max, err, callback):
        """Take the step: dense output to the strains it passes, the new state, the next step size."""
        tab, dt = self.tableau, run.dt
        b = tab.A[-1]
        xdot_new = self._mass_solve(Fs[-1])
        t_new = run.tim + dt * sum(b[jj] * self.params.h / Us[jj] for jj in range(len(Us)))
        g_new = run.gam + dt
        self._dense_output(run, Ys, xdot_new, t_new, g_new, Us[-1])
        if run.bar is not None:
            run.bar.update(min(g_new, run.g_end) - run.bar.n)
        run.prev = (run.x, run.xdot, dt)
        run.x, run.xdot, run.F0, run.U0, run.gam, run.tim = Ys, xdot_new, Fs[-1], Us[-1], g_new, t_new
        run.history.append(dt)
        run.k_step += 1
        self.stats.steps += 1
        run.keep = rate_max <= REUSE_RATE
        if callback is not None:
            callback(run.gam, run.x)
        if not run.replay:
            run.dt *= min(5.0, max(0.2, 0.9 * max(err, 1e-10) ** (-1.0 / tab.error_order)))

    def _dense_output(self, run, x_new, xdot_new, t_new, g_new, U_new):
        """Cubic Hermite states, times and bulk velocities at the output strains in (gam, g_new]."""
        dt, x, xdot, go = run.dt, run.x, run.xdot, run.gamma_out
        last = run.replay and run.k_step == run.steps.size - 1
        while run.k_out < go.size and (last or go[run.k_out] <= g_new * (1 + 1e-14)):
            th = min((go[run.k_out] - run.gam) / dt, 1.0)
            h00, h10, h01, h11 = _hermite(th)
            run.out[run.k_out] = h00 * x + h10 * dt * xdot + h01 * x_new + h11 * dt * xdot_new
            tp = self.params.h / run.U0
            tq = self.params.h / U_new
            run.out_t[run.k_out] = h00 * run.tim + h10 * dt * tp + h01 * t_new + h11 * dt * tq
            run.out_U[run.k_out] = (1 - th) * run.U0 + th * U_new
            run.k_out += 1
