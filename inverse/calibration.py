"""Calibration of the balance model's closure parameters from measured profiles.

Find the parameters theta of the forward suspension balance model (continuum.sbm:
Morris-Boulay, Boyer, or Howard bidisperse with the Eq. 21 coupling) that minimise

    chi^2(theta) = sum_fields sum_species || L^-1 (model(theta) - data) / sigma ||^2

over the data's (y, gamma) points: sigma the noise level of each field, L the Cholesky
factor of its correlation along gamma (both estimated from the data's roughness in y by
``continuum.smoothing.estimate_noise`` unless given), so that correlated sampling
noise gets its proper weight (generalised least squares). The model starts from the
uniform state at gamma = 0 and is sampled on the data grid.

Solver: scipy's trust-region reflective least squares with the Jacobian from forward
differences of the model. Each Jacobian replays the unperturbed run's accepted strain
steps (``ChannelSBM.integrate(steps=...)``) with tight Newton solves, so the
perturbed runs see the same discrete map and a relative perturbation of 1e-6 gives
derivatives accurate to ~1e-5 (with adaptive steps the step-size controller would
make the outputs jump by the tolerance). Positive parameters are fitted in log scale,
fractions (phi_m, phi_B, eps) linearly with bounds.

Report: the fitted values with standard errors from the Gauss-Newton covariance
s^2 (J^T J)^-1 of the whitened residuals, s^2 = max(1, reduced chi^2) (the noise model's
variance, inflated when the model fits worse than the noise: the usual scaling by the reduced
chi^2, which treats the misfit as if it were noise; so noise-free data report what the declared
noise level would leave undetermined). A reduced chi^2 above MISFIT (2) is reported as a misfit:
the model does not describe the data to their noise, the error bars then include the misfit
(scaled by sqrt(chi^2_red)) and the noise-only ones are given beside them. Then the parameter
correlation matrix, and a
warning for every pair whose correlation exceeds ``degenerate`` in magnitude (the data
determine only a combination: phi alone pins the migration rate, ~ K_n f(phi), but not
alpha and K_n apart) and for every parameter whose standard error exceeds half its value.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from continuum import closures
from continuum.sbm import ChannelSBM, SBMError, SBMNumerics, SBMParams, SBMSolveError
from continuum.smoothing import NoiseModel, estimate_noise, exponential_correlation

MODELS = ("morris-boulay", "boyer", "howard")
_COMMON = ("K_n", "lambda_2", "xi", "phi_B")
#: Fit ranges of the system's fractions; the closures' parameters carry theirs (closures.Parameter.fit_range).
SYSTEM_LINEAR = {"phi_B": (1e-3, 0.9), "beta": (1e-3, 1 - 1e-3), "eps_ab": (0.0, 1.0), "eps_ba": (0.0, 1.0)}
FIELDS = ("phi", "flux", "sigma22")
DEGENERATE = 0.99
#: Reduced chi^2 above which the model is reported to misfit the data (residuals beyond the noise).
MISFIT = 2.0


class CalibrationError(ValueError):
    """A calibration request that cannot be met; one-line message."""


@dataclass
class CalibrationResult:
    names: list
    values: np.ndarray
    std_errors: np.ndarray
    correlation: np.ndarray
    params: SBMParams
    start: dict
    rmse: dict                 # per field and species: rms of model - data
    chi2_reduced: float
    n_data: int
    nfev: int
    njev: int
    solves: int
    wall: float
    warnings: list = field(default_factory=list)
    noise: dict = field(default_factory=dict)
    message: str = ""
    std_errors_noise: np.ndarray | None = None   # from the noise model alone (not scaled by the misfit)
    noise_rms: dict = field(default_factory=dict)

    @property
    def error_scale(self):
        """Factor sqrt(max(1, reduced chi^2)) of the standard errors over the noise-only ones."""
        return float(np.sqrt(max(self.chi2_reduced, 1.0)))

    @property
    def misfit(self):
        """The model misfits the data: reduced chi^2 above MISFIT."""
        return bool(self.chi2_reduced > MISFIT)

    def error_note(self):
        """How the standard errors were made (one line)."""
        if self.chi2_reduced <= 1.0:
            return "standard errors from the noise model (reduced chi^2 <= 1)"
        return (f"standard errors scaled by sqrt(reduced chi^2) = {self.error_scale:.3g} (the usual practice: "
                "the misfit counted as noise)")

    def misfit_note(self):
        """The misfit warning, or None when the model fits to the noise."""
        if not self.misfit:
            return None
        res = "; ".join(f"{k} rms residual {self.rmse[k]:.3g} against noise {self.noise_rms[k]:.3g}"
                        for k in self.rmse if k in self.noise_rms)
        noise_only = ", ".join(f"{n} +- {e:.3g}" for n, e in zip(self.names, self.std_errors_noise))
        return (f"the model misfits these data: reduced chi^2 {self.chi2_reduced:.3g} > {MISFIT:g} (threshold)"
                + (f" ({res})" if res else "") + f"; the error bars include the misfit (x {self.error_scale:.3g}; "
                f"from the noise alone: {noise_only}) and describe the spread of a model that does not fit, "
                "not the uncertainty of a model that does")

    def lines(self):
        out = [f"calibrated {', '.join(self.names)} ({self.params.closure}, {self.params.kind}) on {self.n_data} "
               f"data in {self.wall:.1f} s ({self.nfev} model runs + {self.njev} Jacobians, {self.solves} solves)"]
        for n, v, e in zip(self.names, self.values, self.std_errors):
            out.append(f"  {n} = {v:.6g} +- {e:.3g} (start {self.start[n]:.6g})")
        for key, v in self.rmse.items():
            out.append(f"  rmse {key}: {v:.3g}")
        fits = f"above {MISFIT:g}: the model misfits" if self.misfit else f"at most {MISFIT:g}: fits to the noise"
        out.append(f"  reduced chi^2 {self.chi2_reduced:.3g} ({fits}; 1 when the noise model is right)")
        out.append(f"  {self.error_note()}")
        if len(self.names) > 1:
            out.append("  correlation: " + "; ".join(
                f"{a}-{b} {self.correlation[i, j]:+.3f}" for i, a in enumerate(self.names)
                for j, b in enumerate(self.names) if j > i))
        if self.misfit:
            out.append(f"warning: {self.misfit_note()}")
        out += [f"warning: {w}" for w in self.warnings]
        return out


def fittable(params: SBMParams):
    """The parameter names the model of ``params`` has: the common ones (K_n, lambda_2, xi, phi_B), its
    closure's (bidisperse: but phi_m, then the Eq. 18 packing and eps_ab, eps_ba, beta), its hindrance's."""
    law = params.viscosity_law.parameters
    if params.bidisperse:
        names = [p.name for p in law if p.name != "phi_m"] + [p.name for p in closures.PACKING_PARAMETERS]
        names += ["eps_ab", "eps_ba", "beta"]
    else:
        names = [p.name for p in law]
    names += [p.name for p in params.hindrance_law.parameters]
    return tuple(dict.fromkeys(_COMMON + tuple(names)))


def fit_scale(name):
    """("linear", (lo, hi)) for a parameter fitted in its own value within bounds, ("log", None) for a
    positive one fitted in log scale (the closures' parameters: their registered fit_range)."""
    if name in SYSTEM_LINEAR:
        return "linear", SYSTEM_LINEAR[name]
    par = closures.parameter(name)
    if par is not None and par.fit_range is not None:
        return "linear", tuple(par.fit_range)
    return "log", None


def model_of(name, base: SBMParams):
    """SBMParams of a --model name on top of ``base`` (its system: H_y, f_D, phi_B, lambda, beta)."""
    if name not in MODELS:
        raise CalibrationError(f"model {name!r}; allowed: {', '.join(MODELS)}")
    if name == "howard":
        if not base.bidisperse:
            raise CalibrationError("model 'howard' is bidisperse; the data are monodisperse (species 'all' only)")
        return base
    kw = {k: getattr(base, k) for k in base.__dataclass_fields__}
    kw.update(closure=name, phi_m=None, K_n=None)
    return SBMParams(**kw)


class _Model:
    """The forward model sampled on the data grid, with replayed finite-difference Jacobians."""

    def __init__(self, base, names, numerics, y, gamma, species, fields):
        self.base, self.names, self.num = base, list(names), numerics
        self.y, self.gamma, self.species, self.fields = y, gamma, species, fields
        self.solves = 0
        self._cache = {}

    def params(self, theta):
        return self.base.with_values(**dict(zip(self.names, (float(t) for t in theta))))

    def _run(self, theta, steps=None):
        p = self.params(theta)
        try:
            p.validate()
            solver = ChannelSBM(p, self.num)
            g_out = self.gamma if self.gamma[0] > 0 else self.gamma
            states, _, _ = solver.integrate(g_out, steps=steps)
        except (SBMError, SBMSolveError) as exc:
            raise _Infeasible(str(exc)) from None
        self.solves += 1
        ym = np.where(self.y > p.h, p.H_y - self.y, self.y) if solver.num.domain == "half" else self.y
        out = {}
        if self.fields == ("phi",):
            P, _ = solver.probes(ym)
            Phi = [solver.split(x) for x in states]
            phis = np.stack([np.stack([P @ ph[a] for ph in Phi], axis=1) for a in range(solver.ns)])
            names = list(p.species)
            for a, sp in enumerate(names):
                if sp in self.species:
                    out[("phi", sp)] = phis[a]
            if "all" in self.species and p.bidisperse:
                out[("phi", "all")] = phis.sum(axis=0)
        else:
            per = [solver.fields(x, self.y)[0] for x in states]
            for f in self.fields:
                for sp in self.species:
                    out[(f, sp)] = np.stack([pp[sp][f] for pp in per], axis=1)
        return out, solver.step_history

    def value(self, theta):
        key = tuple(np.asarray(theta, dtype=float))
        if key not in self._cache:
            self._cache = {key: self._run(theta)}
        return self._cache[key]

    def jacobian(self, theta, scale, rel=1e-6):
        """d model / d x for x the fit coordinates (theta = scale-transformed x), forward differences."""
        base, steps = self.value(theta)
        cols = []
        for i in range(len(self.names)):
            th = np.array(theta, dtype=float)
            kind, _ = scale[i]
            if kind == "log":
                dx = rel
                th[i] = theta[i] * np.exp(dx)
            else:
                dx = rel * max(1.0, abs(theta[i]))
                th[i] = theta[i] + dx
                lo, hi = scale[i][1]
                if th[i] > hi:
                    dx, th[i] = -dx, theta[i] - dx
            pert, _ = self._run(th, steps=steps)
            cols.append({k: (pert[k] - base[k]) / dx for k in base})
        return base, cols


class _Infeasible(Exception):
    pass


def calibrate(data, fit, base: SBMParams, numerics: SBMNumerics | None = None, *, window=None, species=None,
              fields=("phi",), noise=None, start=None, max_nfev=60, degenerate=DEGENERATE, progress=None):
    """Fit the parameters ``fit`` (names of SBMParams fields) of the model ``base`` to Profiles ``data``.

    window: (y0, y1, gamma0, gamma1) of the data to use (default all). species: default
    "all" (monodisperse) or "large", "small" (bidisperse). fields: any of phi, flux,
    sigma22 present in the data. noise: {(field, species): NoiseModel} or None to
    estimate. start: {name: value} (default: base's values). Returns a CalibrationResult.
    """
    t0 = time.perf_counter()
    names = _fit_names(fit, base, fields)
    numerics = numerics or SBMNumerics()
    if numerics.newton_tol is None:
        numerics = replace(numerics, newton_tol=1e-11)
    species = tuple(species or (("large", "small") if base.bidisperse else ("all",)))
    iy, ig = _data_window(data, window, base)
    y, gamma = data.y[iy], data.gamma[ig]
    obs, white = _observations(data, fields, species, iy, ig, noise)
    start = dict(start or {})
    theta0 = np.array([float(start.get(n, base.value_of(n))) for n in names])
    scale = [fit_scale(n) for n in names]
    for i, (kind, _) in enumerate(scale):
        if kind == "log" and not theta0[i] > 0:
            raise CalibrationError(f"start value {names[i]} = {theta0[i]:g}; allowed: > 0 (fitted in log scale)")
    model = _Model(base, names, numerics, y, gamma, species, tuple(fields))
    sol, residual, jac, to_theta = _least_squares(model, names, scale, theta0, obs, white, max_nfev, progress)
    theta = to_theta(sol.x)
    stats = _statistics(residual(sol.x), jac(sol.x), names, theta, scale, degenerate)
    out, _ = model.value(theta)
    rmse = {f"{k[1]}/{k[0]}": float(np.sqrt(np.mean((out[k] - obs[k]) ** 2))) for k in obs}
    return CalibrationResult(
        names, theta, stats["std"], stats["corr"], model.params(theta), dict(zip(names, theta0)), rmse,
        stats["chi2"], stats["n_data"], int(sol.nfev), int(sol.njev or 0), model.solves, time.perf_counter() - t0,
        stats["warnings"], {f"{k[1]}/{k[0]}": v[0].describe() for k, v in white.items()}, str(sol.message),
        stats["std_noise"], {f"{k[1]}/{k[0]}": float(v[0].rms) for k, v in white.items()})


def _fit_names(fit, base, fields):
    """The distinct names of ``fit``, checked against the model's parameters and the fields."""
    names = list(dict.fromkeys(fit))
    if not names:
        raise CalibrationError("nothing to fit; allowed: a comma-separated list of " + ", ".join(fittable(base)))
    allowed = fittable(base)
    for n in names:
        if n not in allowed:
            what = "the monodisperse " + base.closure if not base.bidisperse else "the bidisperse " + base.closure
            raise CalibrationError(f"--fit {n}: {what} model has no parameter {n!r}; allowed: {', '.join(allowed)}")
    for f in fields:
        if f not in FIELDS:
            raise CalibrationError(f"field {f!r}; allowed: {', '.join(FIELDS)}")
    return names


def _data_window(data, window, base):
    """Boolean masks (iy, ig) of the data points in ``window`` (all without one), checked."""
    y, gamma = data.y, data.gamma
    iy = np.ones(y.size, bool)
    ig = np.ones(gamma.size, bool)
    if window is not None:
        y0, y1, g0, g1 = window
        iy = (y >= y0 - 1e-9) & (y <= y1 + 1e-9)
        ig = (gamma >= g0 - 1e-9) & (gamma <= g1 + 1e-9)
        if iy.sum() < 4 or ig.sum() < 4:
            raise CalibrationError(f"window {list(window)} holds fewer than 4 data points in y or gamma")
    y, gamma = y[iy], gamma[ig]
    if gamma[0] < 0:
        raise CalibrationError("data strains must be >= 0 (the model starts from the uniform state at gamma = 0)")
    if y[0] < 0 or y[-1] > base.H_y:
        raise CalibrationError(f"data y in [{y[0]:g}, {y[-1]:g}] leave the channel [0, {base.H_y:g}]")
    return iy, ig


def _observations(data, fields, species, iy, ig, noise):
    """({(field, species): data}, {(field, species): (NoiseModel, Cholesky factor of its correlation)})."""
    y, gamma = data.y[iy], data.gamma[ig]
    obs, white = {}, {}
    for f in fields:
        for sp in species:
            if not data.has(f, sp):
                raise CalibrationError(f"the data have no {sp}/{f}; present: "
                                       + ", ".join(f"{s}/{n}" for s in data.fields for n in data.fields[s]))
            d = data.field(f, sp)[np.ix_(iy, ig)]
            nm = (noise or {}).get((f, sp)) if isinstance(noise, dict) else noise
            if not isinstance(nm, NoiseModel):
                nm = estimate_noise(y, gamma, d)
            if not nm.rms > 0:
                raise CalibrationError(f"noise level of {sp}/{f} is zero; give a noise level")
            obs[(f, sp)] = d
            C = exponential_correlation(gamma, nm.correlation_length)
            white[(f, sp)] = (nm, np.linalg.cholesky(C + 1e-12 * np.eye(gamma.size)))
    return obs, white


def _least_squares(model, names, scale, theta0, obs, white, max_nfev, progress):
    """Trust-region reflective fit of the whitened residuals; (solution, residual(x), jac(x), to_theta)."""
    def to_theta(x):
        return np.array([np.exp(v) if k == "log" else v for v, (k, _) in zip(x, scale)])

    def to_x(theta):
        return np.array([np.log(v) if k == "log" else v for v, (k, _) in zip(theta, scale)])

    def whiten(fields_):
        parts = []
        for key, arr in fields_.items():
            nm, L = white[key]
            parts.append(np.linalg.solve(L, (arr / nm.rms).T).T.ravel())
        return np.concatenate(parts)

    data_w = whiten(obs)
    n_data = data_w.size
    penalty = [None]

    def residual(x):
        try:
            out, _ = model.value(to_theta(x))
        except _Infeasible:
            # outside the model's range (jamming, phi_B >= phi_m): a large, smooth penalty
            return penalty[0] * 10.0 if penalty[0] is not None else np.full(n_data, 1e3)
        r = whiten({k: out[k] for k in obs}) - data_w
        if penalty[0] is None:
            penalty[0] = np.abs(r) + 1.0
        if progress is not None:
            progress(dict(theta=dict(zip(names, to_theta(x))), chi2=float(r @ r)))
        return r

    def jac(x):
        theta = to_theta(x)
        try:
            _, cols = model.jacobian(theta, scale)
        except _Infeasible:
            return np.zeros((n_data, len(names)))
        return np.column_stack([whiten({k: c[k] for k in obs}) for c in cols])

    from scipy.optimize import least_squares

    lo = [(-np.inf if k == "log" else b[0]) for k, b in scale]
    hi = [(np.inf if k == "log" else b[1]) for k, b in scale]
    x0 = np.clip(to_x(theta0), np.array(lo) + 1e-12, np.array(hi) - 1e-12)
    try:
        sol = least_squares(residual, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                            ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=max_nfev)
    except _Infeasible as exc:
        raise CalibrationError(f"the model cannot run at the start values: {exc}") from None
    return sol, residual, jac, to_theta


def _statistics(r, J, names, theta, scale, degenerate):
    """Reduced chi^2, Gauss-Newton standard errors (scaled and noise-only), correlations and warnings."""
    n_data = r.size
    dof = max(n_data - len(names), 1)
    chi2 = float(r @ r) / dof
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    kept = sv > sv[0] * 1e-13 if sv.size and sv[0] > 0 else np.zeros(sv.shape, bool)
    inv = np.where(kept, 1.0 / np.where(kept, sv, 1.0) ** 2, 0.0)
    dtheta = np.array([t if k == "log" else 1.0 for t, (k, _) in zip(theta, scale)])
    cov_noise = (Vt.T * inv) @ Vt * np.outer(dtheta, dtheta)   # the noise model's variance alone
    cov = cov_noise * max(chi2, 1.0)                            # inflated when the fit is worse than the noise
    # a direction the data do not see (a zero singular value, e.g. a zero Jacobian column) has unbounded
    # variance: each parameter with a part in it is undetermined, not known exactly
    blind = np.zeros(len(names), bool)
    if (~kept).any():
        blind = np.any(np.abs(Vt[~kept]) > 1e-8, axis=0)
    if Vt.shape[0] < len(names):                                # fewer data than parameters
        blind[:] = True
    std = np.where(blind, np.inf, np.sqrt(np.clip(np.diag(cov), 0.0, None)))
    std_noise = np.where(blind, np.inf, np.sqrt(np.clip(np.diag(cov_noise), 0.0, None)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    warnings_ = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > degenerate:
                warnings_.append(
                    f"{names[i]} and {names[j]} are not told apart by these data (correlation {corr[i, j]:+.4f}): "
                    "only a combination of them is determined; fix one and fit the other")
    for i, n in enumerate(names):
        if blind[i]:
            warnings_.append(f"{n} is not determined by these data (the model's response to it is zero here: "
                             "no standard error)")
        elif std[i] > 0.5 * abs(theta[i]):
            warnings_.append(f"{n} is not determined by these data (standard error {std[i]:.3g}, "
                             f"{100 * std[i] / max(abs(theta[i]), 1e-300):.0f}% of its value {theta[i]:.3g})")
    return dict(chi2=chi2, n_data=n_data, std=std, std_noise=std_noise, corr=corr, warnings=warnings_)
