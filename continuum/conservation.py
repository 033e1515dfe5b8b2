"""Wall-normal particle flux from measured volume fraction alone (paper Eq. 22).

In a unidirectional channel particle conservation reads d phi/dt + dj/dy = 0, and with
d gamma/dt = U_z(gamma)/h

    j(y, gamma) = (U_z / h) d/dgamma M(y, gamma),   M(y, gamma) = int_y^{y_a} phi(y', gamma) dy'

where y_a is a point of known zero flux, the *anchor*: a wall (no flux through it) or,
in a symmetric channel, the centreplane y = h (j is odd about it). A data window's
edge is never an anchor: there the flux is usually near its peak. ``resolve_anchor``
picks the anchor from the data extent and H_y.

The strain derivative of noisy data is the hard part, and the order of operations
matters: M is formed first (the y-integral averages the sampling noise, which is
independent from one y to the next), then each row M(y_i, .) is smoothed along the
strain by a penalised spline (``continuum.smoothing``) and differentiated. The
smoothing variable is s = ln(1 + gamma/gamma_s) (``strain_variable="log"``, gamma_s = 5 by
default): migration from a uniform start has features on the scale of gamma itself (a
fast early transient, then a slow approach to steady state), which are uniformly smooth
in s, so one regularisation serves every strain; in gamma itself a single lam must
either blur the early transient or pass the late noise (plain GCV in gamma: 20-25%
error in sigma22 on the paper's data with rms 0.009, against ~1% in s). gamma_s keeps s
from over-stretching the first strains of coarse uniform grids (gamma_s = 1 on a
unit-spaced grid from 0 left only three points in the first knot interval). The regularisation is chosen from
the data with the noise correlation along gamma estimated from the roughness in y:
GCV of the whitened residuals with the trace weighted by 1.4 (``gcv``, default), restricted
maximum likelihood (``reml``), or the discrepancy principle with the estimated noise
level. Over ten noise seeds (rms 0.009) on the paper's data the recovered sigma22 errs
by 1.1% on average and 1.8% at worst (white noise; correlated over 5 strain units:
2.0% / 3.4%) with the weighted GCV; plain GCV (weight 1) averages 2.1% but its worst
seed reaches 5.3% (a spurious minimum at small lam, 14 degrees of freedom instead of
6-9); REML 2.2% / 3.6%; the discrepancy principle oversmooths (worst 9.5%). With a model ``prior`` (phi and flux of a calibrated balance model on
the same grid), only the data-minus-model residual is smoothed and its flux added to
the model's: the model-regularised route.

Smoothers (``SMOOTHERS``): ``fe`` (the above); ``rows`` (the plain route: scipy's
smoothing spline of each row phi(y_i, .) in gamma with its GCV, then d/dgamma and the
y-integral; the baseline the others are measured against, slow: ~0.2 s a row); ``none`` (interpolating splines, for exact
data). The paper's own route, a Galerkin-network fit of phi differentiated by
automatic differentiation, is ``inverse.phi_fit.flux_from_phi_gnn``; it shares the
anchor and the y-integral of this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline

from .smoothing import CRITERIA, NoiseModel, PenalizedSpline, SmoothingError, estimate_noise

ANCHORS = ("auto", "symmetry", "lower-wall", "upper-wall", "walls")
SMOOTHERS = ("fe", "rows", "none")
STRAIN_VARIABLES = ("log", "linear")
STRAIN_SCALE = 5.0  # gamma_s of s = ln(1 + gamma/gamma_s)
WALL_REACH = 0.5  # data whose first point lies within half a radius of a wall reach that wall


class FluxError(ValueError):
    """A flux-from-volume-fraction request that cannot be met; one-line message."""


@dataclass
class PhiFlux:
    """Flux from volume fraction, the smoothed volume fraction and how they were obtained."""

    flux: np.ndarray
    phi: np.ndarray
    info: dict = field(default_factory=dict)


# ---------------------------------------------------------------------- anchors
def resolve_anchor(y, H_y, anchor="auto", symmetric=True, wall_reach=WALL_REACH):
    """The anchor of Eq. 22 for data on y: 'walls', 'lower-wall', 'upper-wall' or 'symmetry'.

    auto: both walls when the data reach both (exact conservation, no symmetry assumed),
    else the centreplane when the data contain it and the flow is symmetric, else the one
    wall the data reach. Anything else is a FluxError naming what the window lacks.
    """
    y = np.asarray(y, dtype=float)
    H = float(H_y)
    h = 0.5 * H
    lower = y[0] <= wall_reach
    upper = y[-1] >= H - wall_reach
    tol = 1e-9 * H
    centre = y[0] - tol <= h <= y[-1] + tol
    where = f"data y in [{y[0]:.4g}, {y[-1]:.4g}] of a gap H_y = {H:g}"
    if anchor not in ANCHORS:
        raise FluxError(f"anchor {anchor!r}; allowed: {', '.join(ANCHORS)}")
    if anchor == "auto":
        if lower and upper:
            return "walls"
        if centre and symmetric:
            return "symmetry"
        if lower:
            return "lower-wall"
        if upper:
            return "upper-wall"
        need = "the centreplane y = {:g} (with a symmetric flow) or a wall".format(h)
        if centre and not symmetric:
            need = f"a wall (the flow is declared asymmetric, so the centreplane y = {h:g} is no anchor)"
        raise FluxError(f"Eq. 22 needs a point of known flux: {where} contain neither {need}; "
                        f"allowed: data reaching a wall (y <= {wall_reach:g} or y >= {H - wall_reach:g})"
                        + ("" if not symmetric else f" or containing y = {h:g}"))
    if anchor == "symmetry":
        if not symmetric:
            raise FluxError("anchor 'symmetry' needs a symmetric flow (symmetric = false was given)")
        if not centre:
            raise FluxError(f"anchor 'symmetry': {where} do not contain the centreplane y = {h:g}")
    if anchor in ("lower-wall", "walls") and not lower:
        raise FluxError(f"anchor {anchor!r}: {where} do not reach the lower wall (first y <= {wall_reach:g})")
    if anchor in ("upper-wall", "walls") and not upper:
        raise FluxError(f"anchor {anchor!r}: {where} do not reach the upper wall (last y >= {H - wall_reach:g})")
    return anchor


def mirror_operator(y, H_y):
    """Matrix that averages data with its mirror image about y = h (ny x ny), or None if it cannot.

    On a grid symmetric about h (Gauss-Legendre points of a symmetric window are) the mirror
    values are the data's own; otherwise they are interpolated by cubic splines, which needs
    the mirrored grid inside the data range.
    """
    y = np.asarray(y, dtype=float)
    H = float(H_y)
    tol = 1e-9 * H
    ym = H - y
    if ym.min() < y[0] - tol or ym.max() > y[-1] + tol:
        return None
    n = y.size
    if np.allclose(ym[::-1], y, atol=tol, rtol=0):
        return 0.5 * (np.eye(n) + np.eye(n)[::-1])
    interp = CubicSpline(y, np.eye(n), axis=0)(np.clip(ym, y[0], y[-1]))
    return 0.5 * (np.eye(n) + interp)


def mass_operator(y, H_y, anchor):
    """Linear map W (ny x ny) of phi on y to M(y_i) = int_{y_i}^{y_a} phi dy' (cubic-spline antiderivative).

    For 'walls' each point integrates from its nearer wall; the short gap between a wall and
    the first data point is covered by the spline's extrapolation.
    """
    y = np.asarray(y, dtype=float)
    H = float(H_y)
    A = CubicSpline(y, np.eye(y.size), axis=0).antiderivative()
    Ay = A(y)
    if anchor == "symmetry":
        return A(0.5 * H)[None, :] - Ay
    if anchor == "lower-wall":
        return A(0.0)[None, :] - Ay
    if anchor == "upper-wall":
        return A(H)[None, :] - Ay
    if anchor == "walls":
        low = (y <= 0.5 * H)[:, None]
        return np.where(low, A(0.0)[None, :] - Ay, A(H)[None, :] - Ay)
    raise FluxError(f"anchor {anchor!r}; allowed: {', '.join(ANCHORS[1:])}")


# ---------------------------------------------------------------------- strain variable
def strain_coordinate(gamma, variable="log", scale=STRAIN_SCALE):
    """(s, ds/dgamma): s = ln(1 + gamma/scale) or s = gamma."""
    gamma = np.asarray(gamma, dtype=float)
    if variable == "linear":
        return gamma.copy(), np.ones_like(gamma)
    if variable == "log":
        if not scale > 0:
            raise FluxError(f"strain_scale {scale!r}; allowed: a number > 0")
        if gamma.min() <= -scale:
            raise FluxError(f"strains down to {gamma.min():g} need strain_scale > {-gamma.min():g} for s = ln(1 + gamma/scale)")
        return np.log1p(gamma / scale), 1.0 / (scale + gamma)
    raise FluxError(f"strain_variable {variable!r}; allowed: {', '.join(STRAIN_VARIABLES)}")


# ---------------------------------------------------------------------- the flux
def flux_from_phi(y, gamma, phi, *, H_y, bulk_velocity, anchor="auto", symmetric=True, symmetrize=None,
                  smoother="fe", selection="gcv", noise=None, strain_variable="log", strain_scale=STRAIN_SCALE,
                  prior=None, wall_reach=WALL_REACH):
    """Eq. 22 on data phi (ny, ng) on any tensor grid; returns PhiFlux(flux, smoothed phi, info).

    bulk_velocity: U_z per strain (a number or an array over gamma). anchor: see
    ``resolve_anchor``. symmetrize: average the data with its mirror image about the
    centreplane first (None: when the anchor is the centreplane and the grid allows it).
    noise: None to estimate it from the data (``estimate_noise``), or a NoiseModel.
    selection: "gcv" (default), "reml", "discrepancy" or a number (a fixed lam). prior: None or (phi_model,
    flux_model) arrays on the same grid (the model-regularised route).
    """
    y, gamma, phi, U = _checked_data(y, gamma, phi, bulk_velocity, smoother, selection)
    H = float(H_y)
    h = 0.5 * H
    anchor = resolve_anchor(y, H, anchor, symmetric, wall_reach)
    Sym, symmetrize = _mirror(y, H, anchor, symmetric, symmetrize)
    base_phi = base_flux = 0.0
    if prior is not None:
        base_phi, base_flux = (np.asarray(a, dtype=float) for a in prior)
        if base_phi.shape != phi.shape or base_flux.shape != phi.shape:
            raise FluxError("prior phi and flux must be on the data grid")
    D = phi - base_phi
    if symmetrize:
        D = Sym @ D
    W = mass_operator(y, H, anchor)
    s, ds = strain_coordinate(gamma, strain_variable, strain_scale)
    info = {"anchor": anchor, "symmetrized": bool(symmetrize), "smoother": smoother,
            "strain_variable": strain_variable if smoother == "fe" else "linear",
            "route": "model-regularised (calibrated model as prior)" if prior is not None else "data-driven",
            "anchor_note": {"symmetry": f"j = 0 at the centreplane y = {h:g} (symmetric channel)",
                            "walls": "j = 0 at both walls (each point integrates from the nearer wall)",
                            "lower-wall": "j = 0 at the lower wall y = 0",
                            "upper-wall": f"j = 0 at the upper wall y = {H:g}"}[anchor]}
    try:
        if smoother == "none":
            M = W @ D
            dM = CubicSpline(gamma, M, axis=1)(gamma, 1)
            phi_s = D
        elif smoother == "rows":
            from scipy.interpolate import make_smoothing_spline

            splines = [make_smoothing_spline(gamma, row) for row in D]
            dphi = np.stack([sp_(gamma, 1) for sp_ in splines])
            phi_s = np.stack([sp_(gamma) for sp_ in splines])
            dM = W @ dphi
        else:
            model = noise if isinstance(noise, NoiseModel) else estimate_noise(y, gamma, phi - base_phi)
            WS = W @ Sym if symmetrize else W
            dM, phi_s = _smoothed_derivative(y, gamma, D, W, WS, (s, ds), model, selection, info)
    except SmoothingError as exc:
        raise FluxError(str(exc)) from None
    flux = (U / h)[None, :] * dM + base_flux
    return PhiFlux(flux, phi_s + base_phi, info)


def _checked_data(y, gamma, phi, bulk_velocity, smoother, selection):
    """(y, gamma, phi, U_z per strain) as float arrays, or FluxError naming what is wrong."""
    y = np.asarray(y, dtype=float)
    gamma = np.asarray(gamma, dtype=float)
    phi = np.asarray(phi, dtype=float)
    if phi.shape != (y.size, gamma.size):
        raise FluxError(f"phi has shape {phi.shape}, the grid needs {(y.size, gamma.size)}")
    if not np.all(np.isfinite(phi)):
        raise FluxError("phi has NaN or inf values")
    if gamma.size < 4:
        raise FluxError(f"flux from volume fraction needs at least 4 strains, got {gamma.size}")
    if y.size < 4:
        raise FluxError(f"flux from volume fraction needs at least 4 points in y, got {y.size}")
    if smoother not in SMOOTHERS:
        raise FluxError(f"smoother {smoother!r}; allowed: {', '.join(SMOOTHERS)} (and 'gnn' through inverse.phi_fit)")
    if not (isinstance(selection, (int, float)) and not isinstance(selection, bool)) and selection not in CRITERIA:
        raise FluxError(f"selection {selection!r}; allowed: {', '.join(CRITERIA)} or a number (fixed lam)")
    U = np.broadcast_to(np.asarray(bulk_velocity, dtype=float), gamma.shape)
    if not (np.all(np.isfinite(U)) and np.all(U > 0)):
        raise FluxError("bulk velocity U_z must be positive and finite at every strain")
    return y, gamma, phi, U


def _mirror(y, H, anchor, symmetric, symmetrize):
    """(mirror operator or None, whether to symmetrize the data) for data on y in a channel of height H."""
    Sym = mirror_operator(y, H) if symmetric else None
    if symmetrize is None:
        symmetrize = anchor == "symmetry" and Sym is not None
    if symmetrize and Sym is None:
        raise FluxError(f"symmetrize: the mirror image of data y in [{y[0]:.4g}, {y[-1]:.4g}] about y = {0.5 * H:g} "
                        "leaves the data; allowed: a window symmetric about the centreplane, or symmetrize = false")
    if symmetrize and not symmetric:
        raise FluxError("symmetrize needs a symmetric flow (symmetric = false was given)")
    return Sym, symmetrize


def _smoothed_derivative(y, gamma, D, W, WS, strain, model, selection, info):
    """(dM/dgamma, smoothed phi) of the ``fe`` smoother: M = W D smoothed along s = strain[0] by a
    penalised spline weighted by the noise of each row; records the noise and the fit in ``info``."""
    s, ds = strain
    info["noise"] = model.describe()
    info["noise_rms"] = model.rms
    info["noise_correlation_length"] = model.correlation_length
    M = W @ D
    sm = PenalizedSpline(s, correlation_length=model.correlation_length, correlation_x=gamma)
    # white-in-y noise of rms sigma gives M_i a standard deviation sigma |row i of W Sym|
    sig_rows = model.rms * np.sqrt(np.sum(WS**2, axis=1))
    crit = selection if isinstance(selection, str) else "gcv"
    lam = None if isinstance(selection, str) else float(selection)
    fit = sm.fit(M.T, criterion=crit, lam=lam, noise=sig_rows)
    dM = fit(s, 1).T * ds[None, :]
    info.update(lam=fit.lam, dof=fit.dof, selection=fit.criterion)
    return dM, smooth_field(y, gamma, D, model, s, crit)


def smooth_field(y, gamma, values, noise, s=None, criterion="gcv"):
    """Tensor smoothing of a noisy field: per-column GCV penalised spline in y, then along s (noise-whitened)."""
    y = np.asarray(y, dtype=float)
    s = np.asarray(gamma, dtype=float) if s is None else s
    sy = PenalizedSpline(y)
    fits = sy.fit(values, criterion="gcv", per_column=True)
    Vy = np.stack([f(y) for f in fits], axis=1)
    sg = PenalizedSpline(s, correlation_length=noise.correlation_length, correlation_x=gamma)
    return sg.fit(Vy.T, criterion=criterion)(s).T
