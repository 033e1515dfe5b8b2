"""Penalised regression splines for noisy profile data on non-uniform grids.

One smoother, used along y or along gamma: for data columns d (n points x_i, any
spacing, e.g. Gauss-Legendre) it finds the spline u = B c of degree ``degree`` that
minimises

    (d - B c)^T C^-1 (d - B c) + lam int (d^m u / dx^m)^2 dx,       m = ``penalty``

with C the correlation of the noise along x (identity for white noise, or the
exponential model exp(-|x_i - x_k| / ell) for noise correlated over a length ell).
Interior knots sit at quantiles of the data points (every ``knot_every``-th point),
so clustered grids are resolved where their points are; with a knot at every
second point and the integrated-derivative penalty this behaves as a smoothing
spline.

The regularisation lam is chosen from the data (with C whitening the residuals, so that
correlated noise is not taken for signal, as plain white-noise criteria would):
generalised cross-validation with the trace weighted by 1.4 (``gcv``, the modified GCV
of Kim & Gu 2004, which removes plain GCV's occasional undersmoothing), restricted
maximum likelihood (``reml``: the spline's penalised modes as Gaussian random effects,
the null space fixed, the noise variance profiled; Wood 2011), or Morozov's
discrepancy principle with a given noise level (``discrepancy``). All columns share
one lam unless asked otherwise. The generalised eigenbasis of (P, B~^T B~), B~ =
L^-1 B with C = L L^T (Demmler-Reinsch), makes every trial lam cost O(n q) per
column, so a log grid of 121 values costs less than one dense solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline
from scipy.linalg import cho_factor, cho_solve, eigh, solve_triangular

CRITERIA = ("gcv", "reml", "discrepancy")
LAMBDA_GRID = np.logspace(-10, 14, 241)
GCV_WEIGHT = 1.4  # modified GCV (n - 1.4 tr S)^2 (Kim & Gu 2004): guards against undersmoothing


class SmoothingError(ValueError):
    """Bad smoothing request; one-line message."""


def exponential_correlation(x, length):
    """exp(-|x_i - x_k| / length); the identity for length 0 (white noise)."""
    x = np.asarray(x, dtype=float)
    if not length:
        return np.eye(x.size)
    return np.exp(-np.abs(x[:, None] - x[None, :]) / float(length))


def _knots(x, degree, knot_every, min_gap=0.2):
    """Interior knots at every ``knot_every``-th point, none closer than min_gap x the mean knot spacing.

    Gauss-Legendre points crowd at the ends (spacing ~ n^-2); knots there would make the
    penalty's spectrum span ~1e13 and blur its null space, so crowded points share an interval.
    """
    n = x.size
    cand = x[knot_every:n - 1:knot_every] if knot_every > 0 else x[1:-1]
    cand = cand[(cand > x[0]) & (cand < x[-1])]
    gap = min_gap * (x[-1] - x[0]) / (cand.size + 1)
    inner = []
    for k in cand:
        if k - (inner[-1] if inner else x[0]) >= gap and x[-1] - k >= gap:
            inner.append(k)
    return np.concatenate([np.full(degree + 1, x[0]), np.asarray(inner), np.full(degree + 1, x[-1])])


def _penalty(t, degree, m):
    """int (d^m B_j/dx^m)(d^m B_k/dx^m) dx over the knot span, Gauss-Legendre per knot interval."""
    q = len(t) - degree - 1
    brk = np.unique(t)
    xg, wg = np.polynomial.legendre.leggauss(max(degree + 1, 2))
    a, b = brk[:-1], brk[1:]
    pts = (a[:, None] + (b - a)[:, None] * (xg + 1) / 2).ravel()
    wts = ((b - a)[:, None] * wg / 2).ravel()
    basis = BSpline(t, np.eye(q), degree)
    Dm = basis.derivative(m)(pts) if m > 0 else basis(pts)
    return (Dm * wts[:, None]).T @ Dm


@dataclass
class Fit:
    """A smoothed set of columns: spline coefficients (q, ncol) and the selection record."""

    smoother: "PenalizedSpline"
    coefficients: np.ndarray
    lam: float
    criterion: str
    dof: float            # trace of the influence matrix (effective number of parameters)
    noise: np.ndarray     # estimated noise standard deviation per column (whitened units = data units)

    def __call__(self, x=None, nu=0):
        """The smoothed columns (or their nu-th derivative) at x (default: the data points)."""
        x = self.smoother.x if x is None else np.asarray(x, dtype=float)
        return BSpline(self.smoother.t, self.coefficients, self.smoother.degree)(x, nu)


class PenalizedSpline:
    """Penalised regression spline on the points x (shared by any number of data columns)."""

    def __init__(self, x, degree=3, penalty=2, knot_every=2, correlation_length=0.0, correlation_x=None):
        x = np.asarray(x, dtype=float)
        if x.ndim != 1 or x.size < degree + 2:
            raise SmoothingError(f"smoothing needs at least {degree + 2} points, got {x.size}")
        if np.any(np.diff(x) <= 0):
            raise SmoothingError("smoothing points must be strictly increasing")
        if not 0 < penalty <= degree:
            raise SmoothingError(f"penalty order {penalty}; allowed: 1 .. degree ({degree})")
        self.x, self.degree, self.penalty = x, int(degree), int(penalty)
        self.t = _knots(x, self.degree, int(knot_every))
        B = BSpline.design_matrix(x, self.t, self.degree).toarray()
        self.q = B.shape[1]
        self.correlation_length = float(correlation_length or 0.0)
        cx = x if correlation_x is None else np.asarray(correlation_x, dtype=float)
        if self.correlation_length > 0:
            C = exponential_correlation(cx, self.correlation_length)
            self._L = np.linalg.cholesky(C + 1e-12 * np.eye(x.size))
            Bw = solve_triangular(self._L, B, lower=True)
        else:
            self._L = None
            Bw = B
        G = Bw.T @ Bw
        P = _penalty(self.t, self.degree, self.penalty)
        ridge = 1e-12 * np.trace(G) / self.q
        s, V = eigh(P, G + ridge * np.eye(self.q))
        s[: self.penalty] = 0.0  # the penalty's null space (polynomials of degree < m), exactly unshrunk
        self.s = np.clip(s, 0.0, None) / (np.trace(P) / np.trace(G))  # lam is relative to the data scale
        self.V = V
        self.Q = Bw @ V  # orthonormal columns: Q^T Q = I (up to the ridge)

    # ------------------------------------------------------------------ selection
    def _whiten(self, D):
        D = np.asarray(D, dtype=float)
        if D.ndim == 1:
            D = D[:, None]
        if D.shape[0] != self.x.size:
            raise SmoothingError(f"data has {D.shape[0]} points along the smoothing axis, grid has {self.x.size}")
        return D if self._L is None else solve_triangular(self._L, D, lower=True)

    def _tables(self, Dw, lams):
        beta = self.Q.T @ Dw                                  # (q, ncol)
        dd = np.sum(Dw**2, axis=0) - np.sum(beta**2, axis=0)  # part of the data outside the spline space
        F = 1.0 / (1.0 + np.outer(lams, self.s))              # (nl, q)
        rss = dd[None, :] + ((1.0 - F) ** 2) @ (beta**2)      # (nl, ncol)
        return beta, F, np.clip(rss, 0.0, None)

    def fit(self, D, criterion="gcv", lam=None, noise=None, per_column=False, lams=LAMBDA_GRID,
            gcv_weight=GCV_WEIGHT):
        """Smooth the columns of D (n, ncol); returns a Fit.

        criterion: "gcv" (generalised cross-validation, the trace weighted by ``gcv_weight``),
        "reml" (restricted maximum likelihood, the noise variance profiled per column), or
        "discrepancy" (needs ``noise``, the noise standard deviation, a
        number or one per column); a given ``lam`` skips the selection. per_column picks one
        lam per column (REML or GCV) and returns a list of Fits.
        """
        Dw = self._whiten(D)
        n, ncol = Dw.shape
        if lam is not None:
            lams = np.array([float(lam)])
        beta, F, rss = self._tables(Dw, lams)
        tr = F.sum(axis=1)
        if lam is not None:
            k = np.zeros(1, dtype=int) if not per_column else np.zeros(ncol, dtype=int)
        elif criterion == "gcv":
            a = float(gcv_weight)
            if per_column:
                score = rss / np.clip(n - a * tr, 1e-12, None)[:, None] ** 2
                k = np.argmin(score, axis=0)
            else:
                score = rss.sum(axis=1) / np.clip(n - a * tr, 1e-12, None) ** 2
                k = np.array([int(np.argmin(score))])
        elif criterion == "reml":
            # restricted maximum likelihood: beta_i ~ N(0, sigma^2 (1 + 1/(lam s_i))) for the penalised
            # modes, the null space fixed, sigma profiled per column
            m = int(np.sum(self.s == 0.0))
            pen = self.s > 0
            yPy = (1.0 - F) @ (beta**2) + (np.sum(Dw**2, axis=0) - np.sum(beta**2, axis=0))[None, :]
            sig2 = np.clip(yPy / max(n - m, 1), 1e-300, None)
            logdet = np.sum(np.log1p(1.0 / np.clip(np.outer(lams, self.s[pen]), 1e-300, None)), axis=1)
            if per_column:
                score = (n - m) * np.log(sig2) + logdet[:, None]
                k = np.argmin(score, axis=0)
            else:
                score = (n - m) * np.sum(np.log(sig2), axis=1) + ncol * logdet
                k = np.array([int(np.argmin(score))])
        elif criterion == "discrepancy":
            if noise is None:
                raise SmoothingError("the discrepancy principle needs a noise level")
            sig2 = np.broadcast_to(np.asarray(noise, dtype=float) ** 2, (ncol,))
            target = n * np.sum(sig2)
            total = rss.sum(axis=1)
            ok = np.nonzero(total <= target)[0]
            k = np.array([int(ok[-1]) if ok.size else 0])  # the largest lam whose residual is within the noise
        else:
            raise SmoothingError(f"unknown selection {criterion!r}; allowed: {', '.join(CRITERIA)}")
        fits = []
        cols = range(ncol) if per_column else [slice(None)]
        for c, kk in zip(cols, np.broadcast_to(k, (len(cols),))):
            f = F[kk]
            coef = self.V @ (beta[:, c] * (f if beta[:, c].ndim == 1 else f[:, None]))
            dof = float(f.sum())
            sig = np.sqrt(rss[kk, c] / max(n - dof, 1e-12))
            fits.append(Fit(self, coef, float(lams[kk]), "fixed" if lam is not None else criterion, dof,
                            np.atleast_1d(sig)))
        return fits if per_column else fits[0]

    def influence_traces(self, lam):
        """Diagonal factors f_i = 1/(1 + lam s_i) of the influence matrix in the orthonormal basis."""
        return 1.0 / (1.0 + float(lam) * self.s)


def residual_covariance_factor(f_a, f_b, n):
    """tr((I - S_a)(I - S_b)^T) for two smoothers on the same orthonormal basis (factors f_a, f_b)."""
    return n - f_a.sum() - f_b.sum() + np.sum(f_a * f_b)


# ---------------------------------------------------------------------- noise model
@dataclass(frozen=True)
class NoiseModel:
    """Noise of gridded data: standard deviation and exponential correlation length along the second axis."""

    rms: float
    correlation_length: float = 0.0
    source: str = "given"

    def describe(self):
        corr = (f"correlated along gamma over {self.correlation_length:.3g} strain units (exponential)"
                if self.correlation_length > 0 else "white")
        return f"noise rms {self.rms:.3g}, {corr} ({self.source})"


def estimate_noise(y, gamma, values, max_lag=8, white_below=0.1):
    """Noise level and correlation along gamma of data values (ny, ng), from their roughness in y.

    Profiles are smooth in y on the scale of the grid while sampling noise is independent
    from one y to the next, so each strain column is smoothed in y (penalised spline, its
    own GCV lam) and the residuals R = (I - S_k) d_k are noise plus a small bias. With
    noise covariance C along gamma, E[R_.k . R_.l] = C_kl tr((I - S_k)(I - S_l)^T), which
    gives C_kl from the residuals without assuming a correlation model; the correlation
    length is then the least-squares fit of exp(-|gamma_k - gamma_l| / ell) to the
    correlations of pairs up to ``max_lag`` grid steps apart. A fitted correlation below
    ``white_below`` at the median grid step is reported as white noise.
    """
    y = np.asarray(y, dtype=float)
    gamma = np.asarray(gamma, dtype=float)
    D = np.asarray(values, dtype=float)
    sm = PenalizedSpline(y)
    Dw = sm._whiten(D)
    beta, F, rss = sm._tables(Dw, LAMBDA_GRID)
    n = y.size
    tr = F.sum(axis=1)
    k = np.argmin(rss / np.clip(n - tr, 1e-12, None)[:, None] ** 2, axis=0)
    Fk = F[k]                                              # (ng, q) influence factors per column
    fitted = sm.Q @ (beta * Fk.T)
    R = Dw - fitted
    T = n - Fk.sum(axis=1)[:, None] - Fk.sum(axis=1)[None, :] + Fk @ Fk.T
    C = (R.T @ R) / T
    var = np.clip(np.diag(C), 1e-300, None)
    rms = float(np.sqrt(np.mean(var)))
    ng = gamma.size
    lags, rhos = [], []
    for lag in range(1, min(max_lag, ng - 1) + 1):
        i = np.arange(ng - lag)
        lags.append(gamma[i + lag] - gamma[i])
        rhos.append(C[i, i + lag] / np.sqrt(var[i] * var[i + lag]))
    dg = np.concatenate(lags)
    rho = np.concatenate(rhos)
    grid = np.geomspace(1e-3, 1e3, 601) * np.median(np.diff(gamma))
    cost = [np.sum((rho - np.exp(-dg / ell)) ** 2) for ell in grid]
    ell = float(grid[int(np.argmin(cost))])
    source = "estimated from the roughness in y"
    if np.exp(-np.median(np.diff(gamma)) / ell) < white_below:
        ell = 0.0
    elif ell > 0.25 * (gamma[-1] - gamma[0]):
        # 'noise' that stays correlated over a quarter of the strain range is unresolved signal
        # (the y-smoother's bias), not sampling noise: treat the residual as white
        ell = 0.0
        source += "; residual smooth in gamma (signal, not noise): treated as white"
    return NoiseModel(rms, ell, source)
