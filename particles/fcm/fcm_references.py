"""Reference mobilities for verifying the FCM core (docs/physics.md section 7).

Mobilities are normalised by 1/(6 pi mu a) (``m = 6 pi mu a V / F``).

- :func:`hasimoto`: simple cubic array (Hasimoto 1959).
- :func:`brenner_perpendicular`, :func:`faxen_parallel`: one plane wall.
- :func:`two_wall_superposition`: 1/m = 1/m_1 + 1/m_2 - 1 (docs/physics.md section 7).
- :func:`channel_interaction`: the leading-order (point-force) part of the two-wall
  interaction that the superposition misses (the reflections of one wall's image off the
  other wall). Superposition adds the two single-wall corrections; in a channel of height
  H every further reflection is of the same order a/H, so near the middle of a 40a
  channel superposition is off by 3 % (perpendicular). The exact point-force result comes
  from the Fourier-mode Green's function of the channel (free Stokeslet plus the
  homogeneous v-eta flow cancelling it on both walls, integrated over wavevectors); it
  reproduces 9/8 and 9/16 for one wall and Faxen's mid-channel 1.004 (a/h).
- :func:`periodic_channel_images`: the leading-order effect of the periodic images in x
  and z of a channel, with the mean pressure gradient fixed (the mean-flow mode included):
  the lattice sum minus the integral of the same Fourier-mode response.

The improved two-wall reference used by the tests is

    1/m = 1/m_1(h) + 1/m_1(H - h) - 1 - c_2(h, H),   m_periodic = m + c_p(h, H, Lx, Lz),

with c_2 = :func:`channel_interaction` and c_p = :func:`periodic_channel_images`.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import quad

__all__ = ["hasimoto", "brenner_perpendicular", "faxen_parallel", "two_wall_superposition",
           "channel_interaction", "periodic_channel_images", "channel_reference"]


def hasimoto(a_over_l: float) -> float:
    """Mobility of a simple cubic array of spheres, c = (4 pi / 3)(a/L)^3."""
    c = 4.0 * np.pi / 3.0 * a_over_l ** 3
    return 1.0 - 1.7601 * c ** (1.0 / 3.0) + c - 1.5593 * c * c


def brenner_perpendicular(h: float) -> float:
    """Perpendicular mobility of a sphere whose centre is h (units of a) from one wall (Brenner 1961)."""
    al = np.arccosh(h)
    total = 0.0
    for n in range(1, 1000):
        if (2 * n + 1) * al > 600.0:
            break
        num = 2.0 * np.sinh((2 * n + 1) * al) + (2 * n + 1) * np.sinh(2 * al)
        den = 4.0 * np.sinh((n + 0.5) * al) ** 2 - (2 * n + 1) ** 2 * np.sinh(al) ** 2
        term = n * (n + 1) / ((2 * n - 1) * (2 * n + 3)) * (num / den - 1.0)
        total += term
        if abs(term) < 1e-16 * abs(total):
            break
    return 1.0 / (4.0 / 3.0 * np.sinh(al) * total)


def faxen_parallel(h: float) -> float:
    """Parallel mobility of a torque-free sphere at distance h from one wall (Faxen)."""
    z = 1.0 / h
    return 1.0 - 9.0 / 16.0 * z + z ** 3 / 8.0 - 45.0 / 256.0 * z ** 4 - z ** 5 / 16.0


def two_wall_superposition(single, h: float, height: float) -> float:
    """1/m = 1/m_1(h) + 1/m_1(H - h) - 1 for a single-wall mobility function ``single``."""
    return 1.0 / (1.0 / single(h) + 1.0 / single(height - h) - 1.0)


# ------------------------------------------------------- point-force Fourier-mode Green's function

def _free_profiles(k, kx, kz, force, y0, y):
    """v, Dv, eta at y of a unit point force at y0 in free space, Fourier mode (kx, kz), mu = 1."""
    d = y - y0
    ad = np.abs(d)
    e = np.exp(-k * ad)
    big_g = (1 + k * ad) * e / (4 * k ** 3)        # (D^2 - k^2)^2 G = delta
    dg = -d * e / (4 * k)
    d2g = (-1.0 + k * ad) * e / (4 * k)
    small_g = -e / (2 * k)                        # (D^2 - k^2) g = delta
    q = 1j * kx * force[0] + 1j * kz * force[2]
    v = q * dg + k * k * force[1] * big_g
    dv = q * d2g + k * k * force[1] * dg
    eta = -(1j * kz * force[0] - 1j * kx * force[2]) * small_g
    return v, dv, eta


def _velocity_from_v_eta(k, kx, kz, v, dv, eta):
    return np.array([(1j * kx * dv - 1j * kz * eta) / k ** 2, v, (1j * kz * dv + 1j * kx * eta) / k ** 2])


def _wall_response(k, kx, kz, force, y0, height=None):
    """Homogeneous flow at y0 that cancels the free point-force flow on y = 0 (and y = H)."""
    k = np.asarray(k, dtype=np.float64)
    v0, dv0, eta0 = _free_profiles(k, kx, kz, force, y0, 0.0)
    e1 = np.exp(-k * y0)
    if height is None:
        a = -v0
        b = -dv0 + k * a
        v = (a + b * y0) * e1
        dv = (b - k * (a + b * y0)) * e1
        eta = -eta0 * e1
        return _velocity_from_v_eta(k, kx, kz, v, dv, eta)
    h = height
    vh, dvh, etah = _free_profiles(k, kx, kz, force, y0, h)
    e = np.exp(-k * h)
    m = np.zeros(k.shape + (4, 4))
    m[..., 0, 0] = 1.0
    m[..., 0, 2] = e
    m[..., 0, 3] = h * e
    m[..., 1, 0] = -k
    m[..., 1, 1] = 1.0
    m[..., 1, 2] = k * e
    m[..., 1, 3] = (k * h - 1.0) * e
    m[..., 2, 0] = e
    m[..., 2, 1] = h * e
    m[..., 2, 2] = 1.0
    m[..., 3, 0] = -k * e
    m[..., 3, 1] = (1.0 - k * h) * e
    m[..., 3, 2] = k
    m[..., 3, 3] = -1.0
    rhs = -np.stack(np.broadcast_arrays(v0, dv0, vh, dvh), axis=-1)[..., None]
    ca, cb, cc, cd = np.moveaxis(np.linalg.solve(m, rhs)[..., 0], -1, 0)
    cp = (-eta0 + e * etah) / (1 - e * e)
    cq = (-etah + e * eta0) / (1 - e * e)
    z = h - y0
    e2 = np.exp(-k * z)
    v = (ca + cb * y0) * e1 + (cc + cd * z) * e2
    dv = (cb - k * (ca + cb * y0)) * e1 + (-cd + k * (cc + cd * z)) * e2
    eta = cp * e1 + cq * e2
    return _velocity_from_v_eta(k, kx, kz, v, dv, eta)


def _self_wall_velocity(comp, y0, height=None):
    """Wall-induced velocity (component comp) at a unit point force in direction comp, mu = 1.

    Integral over all wavevectors (continuous, no periodic images).
    """
    force = np.zeros(3)
    force[comp] = 1.0
    hmin = y0 if height is None else min(y0, height - y0)

    def integrand(k):
        # the response is A cos^2 + B sin^2 of the wavevector angle: average of two directions
        a = _wall_response(np.array([k]), k, 0.0, force, y0, height)[comp].real[0]
        b = _wall_response(np.array([k]), 0.0, k, force, y0, height)[comp].real[0]
        return k / (2 * np.pi) * 0.5 * (a + b)

    return quad(integrand, 1e-7, 60.0 / hmin, limit=500, epsabs=1e-13)[0]


def channel_interaction(h: float, height: float, direction: str) -> float:
    """6 pi mu a [w_channel(h) - w_wall(h) - w_wall(H - h)], the multiple-reflection term.

    direction: "parallel" or "perpendicular". Leading order in a/h (point force).
    """
    comp = {"parallel": 0, "perpendicular": 1}[direction]
    w_ch = _self_wall_velocity(comp, h, height)
    w_1 = _self_wall_velocity(comp, h)
    w_2 = _self_wall_velocity(comp, height - h)
    return 6.0 * np.pi * (w_ch - w_1 - w_2)


def periodic_channel_images(h: float, height: float, lx: float, lz: float, direction: str,
                            smoothing: float = 1.0) -> float:
    """6 pi mu a x (periodic-channel minus infinite-channel self velocity) of a point force.

    Periodic in x and z with the mean pressure gradient fixed, so the mean mode carries the
    Poiseuille response y (H - y) / (mu H) to a parallel force. Computed as the lattice
    sum minus the integral of the full Fourier-mode response (free Stokeslet plus wall
    flow), both smoothed in the plane by exp(-k^2 s^2); the difference is the sum over
    the images, insensitive to s << L.
    """
    comp = {"parallel": 0, "perpendicular": 1}[direction]
    force = np.zeros(3)
    force[comp] = 1.0
    s2 = smoothing ** 2
    kmax = 7.0 / smoothing

    def response(kx, kz):
        k = np.sqrt(kx * kx + kz * kz)
        free_v, free_dv, free_eta = _free_profiles(k, kx, kz, force, h, h)
        free = _velocity_from_v_eta(k, kx, kz, free_v, free_dv, free_eta)[comp]
        wall = _wall_response(k, kx, kz, force, h, height)[comp]
        return (free + wall).real * np.exp(-k * k * s2)

    nx = int(np.ceil(kmax * lx / (2 * np.pi)))
    nz = int(np.ceil(kmax * lz / (2 * np.pi)))
    kx, kz = np.meshgrid(2 * np.pi / lx * np.arange(-nx, nx + 1), 2 * np.pi / lz * np.arange(-nz, nz + 1),
                         indexing="ij")
    kx, kz = kx.ravel(), kz.ravel()
    nonzero = (kx * kx + kz * kz) > 0
    lattice = response(kx[nonzero], kz[nonzero]).sum()
    mean_mode = h * (height - h) / height if comp != 1 else 0.0
    lattice = (lattice + mean_mode) / (lx * lz)

    def integrand(k):
        a = response(np.array([k]), np.array([0.0]))[0]
        b = response(np.array([0.0]), np.array([k]))[0]
        return k / (2 * np.pi) * 0.5 * (a + b)

    integral = quad(integrand, 1e-7, kmax * 1.5, limit=500, epsabs=1e-13)[0]
    return 6.0 * np.pi * (lattice - integral)


def channel_reference(h: float, height: float, direction: str, lx: float | None = None,
                      lz: float | None = None) -> dict:
    """Reference mobilities at distance h from the wall y = 0 of a channel of height H.

    Returns a dict with ``superposition`` (docs/physics.md section 7), ``channel`` (plus the
    multiple-reflection term) and, when lx and lz are given, ``periodic`` (plus the
    periodic images of a box lx x H x lz with fixed mean pressure gradient).
    """
    single = {"parallel": faxen_parallel, "perpendicular": brenner_perpendicular}[direction]
    sup = two_wall_superposition(single, h, height)
    chan = 1.0 / (1.0 / sup - channel_interaction(h, height, direction))
    out = {"single_wall": single(h), "superposition": sup, "channel": chan}
    if lx is not None and lz is not None:
        out["periodic"] = chan + periodic_channel_images(h, height, lx, lz, direction)
    return out
