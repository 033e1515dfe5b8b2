"""The balance model's closures applied to measured volume fraction: velocity, U_z and the stress at y0.

Mixture momentum (docs/physics.md section 4): eta_s(phi) du_z/dy = f_D (h - y), u_z = 0 at the
walls; normal stress Sigma_22 = -lambda_2 eta_n(phi) (|gdot| + gdot_NL), gdot_NL =
xi a U_max / h^2. Given phi on a data window, these give the bulk particle velocity
U_z(gamma) = int phi u_z / int phi (for Eq. 22) and the boundary stress g(gamma) =
Sigma_22(y0, gamma) (for the recovery) without a stress measurement: the ``closure``
option of both.

The velocity needs phi across the whole gap. Where the data do not reach, phi is taken
from the mirror image of the data (symmetric flow) or else filled with a uniform value:
``fill="conserve"`` the value that makes the gap's mean equal the bulk volume fraction
phi_B (the particles missing from the window are in the strips), ``"edge"`` the data's
value at the nearer window edge. The strips near the walls carry the largest shear
rates, so this assumption is what limits the closure U_z (a few per cent for the
paper's 5a strips; tests measure it); given a measured flow rate Q(gamma) =
int u_z dy, the velocity profile is rescaled to it and f_D drops out.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import CubicSpline

FILLS = ("conserve", "edge")


class ClosureError(ValueError):
    """Closure inputs that cannot be computed; one-line message."""


def _segments(H, y0, y1, n=801):
    parts = []
    if y0 > 0:
        parts.append(np.linspace(0.0, y0, max(33, int(n * y0 / H))))
    parts.append(np.linspace(y0, y1, n))
    if y1 < H:
        parts.append(np.linspace(y1, H, max(33, int(n * (H - y1) / H))))
    return parts


def gap_profiles(params, y, phis, phi_B=None, fill="conserve", symmetric=True):
    """phi per species on a fine grid across [0, H_y] from data phis (ns, ny, ng) on y.

    Returns (yf, phif) with phif (ns, nf, ng) and a note on how the gaps were filled.
    """
    if fill not in FILLS:
        raise ClosureError(f"fill {fill!r}; allowed: {', '.join(FILLS)}")
    H = float(params.H_y)
    y = np.asarray(y, dtype=float)
    phis = np.asarray(phis, dtype=float)
    y0, y1 = float(y[0]), float(y[-1])
    parts = _segments(H, max(y0, 0.0), min(y1, H))
    spline = CubicSpline(y, phis, axis=1)
    out, notes = [], []
    bulk = params.bulk if phi_B is None else np.asarray(phi_B, dtype=float) * (params.bulk / params.phi_B)
    inside = [p for p in parts if p[0] >= y0 - 1e-12 and p[-1] <= y1 + 1e-12][0]
    win_mass = np.trapezoid(spline(inside), inside, axis=1)  # (ns, ng)
    for seg in parts:
        if seg[0] >= y0 - 1e-12 and seg[-1] <= y1 + 1e-12:
            out.append(spline(seg))
            continue
        mirror = H - seg
        if symmetric and mirror.min() >= y0 - 1e-9 and mirror.max() <= y1 + 1e-9:
            out.append(spline(np.clip(mirror, y0, y1)))
            notes.append(f"y in [{seg[0]:g}, {seg[-1]:g}] from the mirror image of the data")
            continue
        if fill == "conserve":
            # strips that cannot be mirrored share the particles missing from the window
            val = (bulk[:, None] * H - win_mass - _mirrored_mass(parts, y0, y1, H, spline, symmetric)) / \
                _unmirrored_length(parts, y0, y1, H, symmetric)
            if np.any(val <= 0) or not np.all(np.isfinite(val)):
                raise ClosureError(f"fill 'conserve': the window already holds more particles than phi_B = "
                                   f"{float(np.sum(bulk)):g} allows across the gap; allowed: fill = 'edge'")
            out.append(np.broadcast_to(val[:, None, :], (phis.shape[0], seg.size, phis.shape[2])))
            notes.append(f"y in [{seg[0]:g}, {seg[-1]:g}] uniform, conserving phi_B = {float(np.sum(bulk)):g}")
        else:
            edge = phis[:, 0] if seg[-1] <= y0 + 1e-12 else phis[:, -1]
            out.append(np.broadcast_to(edge[:, None, :], (phis.shape[0], seg.size, phis.shape[2])))
            notes.append(f"y in [{seg[0]:g}, {seg[-1]:g}] at the window edge value")
    return parts, out, "; ".join(notes) or "data across the whole gap"


def _mirrored_mass(parts, y0, y1, H, spline, symmetric):
    m = 0.0
    for seg in parts:
        if seg[0] >= y0 - 1e-12 and seg[-1] <= y1 + 1e-12:
            continue
        mirror = H - seg
        if symmetric and mirror.min() >= y0 - 1e-9 and mirror.max() <= y1 + 1e-9:
            m = m + np.trapezoid(spline(np.clip(mirror, y0, y1)), seg, axis=1)
    return m


def _unmirrored_length(parts, y0, y1, H, symmetric):
    L = 0.0
    for seg in parts:
        if seg[0] >= y0 - 1e-12 and seg[-1] <= y1 + 1e-12:
            continue
        mirror = H - seg
        if not (symmetric and mirror.min() >= y0 - 1e-9 and mirror.max() <= y1 + 1e-9):
            L += seg[-1] - seg[0]
    return L


def closure_flow(params, y, phis, phi_B=None, fill="conserve", symmetric=True, flow_rate=None):
    """Velocity scales of the closure on measured phis (ns, ny, ng): dict of U_z, U_max, gdot_nl (ng,), note.

    flow_rate: None (pressure-driven with the params' f_D) or the measured Q(gamma) = int u_z dy
    per strain (array of ng), to which the velocity profile is rescaled.
    """
    parts, phi_parts, note = gap_profiles(params, y, phis, phi_B, fill, symmetric)
    h, f_D = params.h, params.f_D
    u_end = 0.0
    num = den = q = 0.0
    umax = None
    for seg, ph in zip(parts, phi_parts):
        eta_s, _ = params.viscosities(ph)
        gdot = f_D * (h - seg)[:, None] / eta_s                    # (nseg, ng)
        u = u_end + cumulative_trapezoid(gdot, seg, axis=0, initial=0.0)
        u_end = u[-1]
        tot = ph.sum(axis=0)
        num = num + np.trapezoid(tot * u, seg, axis=0)
        den = den + np.trapezoid(tot, seg, axis=0)
        q = q + np.trapezoid(u, seg, axis=0)
        umax = u.max(axis=0) if umax is None else np.maximum(umax, u.max(axis=0))
    scale = 1.0
    if flow_rate is not None:
        Q = np.broadcast_to(np.asarray(flow_rate, dtype=float), np.shape(q))
        if not (np.all(np.isfinite(Q)) and np.all(Q > 0)):
            raise ClosureError("flow rate must be positive and finite at every strain")
        scale = Q / q
        note += "; velocity rescaled to the given flow rate"
    U_z = scale * num / den
    U_max = scale * umax
    return {"U_z": U_z, "U_max": U_max, "gdot_nl": params.nonlocal_rate(U_max), "note": note}


def closure_stress(params, y_eval, phis_eval, gdot_nl):
    """Sigma_22 per species of the closure at points y_eval with phis (ns, npt, ng): (ns, npt, ng).

    The shear rate is the local one of the momentum balance, gdot = f_D (h - y) / eta_s(phi);
    gdot_nl (ng,) the non-local rate of ``closure_flow``.
    """
    y_eval = np.asarray(y_eval, dtype=float)[:, None]
    return params.normal_stress(np.asarray(phis_eval, dtype=float), y_eval, np.asarray(gdot_nl)[None, :])
