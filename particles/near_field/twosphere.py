"""Exact resistance functions of two rigid spheres in unbounded Stokes flow (twin multipoles).

Jeffrey & Onishi (1984, J. Fluid Mech. 139, 261; "JO" below), Kim & Karrila (1991, ch. 11),
Townsend (2018, arXiv:1802.08226). Sphere 1 (radius a1) and sphere 2 (radius a2) at centre
distance r; lambda = a2 / a1, s = 2 r / (a1 + a2), xi = s - 2 (the gap over the mean radius abar).

Functions (JO's names and normalisation)::

    X11A X12A Y11A Y12A    forces from translations    A11 = 6 pi mu a1 (...), A12 = 3 pi mu (a1 + a2) (...)
    Y11B Y12B              torques from translations   B11 = 4 pi mu a1^2 Y11B eps.d, B12 = pi mu (a1 + a2)^2 Y12B eps.d
    X11C X12C Y11C Y12C    torques from rotations      C11 = 8 pi mu a1^3 (...), C12 = pi mu (a1 + a2)^3 (...)

with (...) = X dd + Y (I - dd), d the unit vector from sphere 1 to sphere 2, (eps.d)_ij = eps_ijk d_k,
F, T the force and torque the spheres exert on the fluid. The blocks of sphere 2 follow by JO's
relations: X22(lambda) = X11(1/lambda), X21(lambda) = X12(1/lambda), and the same with a sign flip
for the B functions (they are odd in d). ``pair_resistance`` assembles the dimensional 12 x 12 matrix.

Method
------
Each sphere carries Lamb's general solution (pressure, potential and toroidal harmonics of all
degrees n, azimuthal order 0 for the X functions and 1 for the Y functions). The field of one sphere
is re-expanded about the other's centre exactly: the scalar harmonics by the axial translation theorem
(binomial coefficients), the non-harmonic parts of Lamb's velocity through the three scalars p,
x.u and x.curl(u), which fix the Lamb coefficients of the incident field (checked against direct
evaluation of the fields while this module was written); the no-slip condition on each sphere is
Brenner's (Happel & Brenner, sec. 3-2). Written in powers of t = 2 / s, every re-expansion raises
the power by at least one, so the solution is a power series in t whose coefficients follow by
recurrence, order by order (JO's P_npq, V_npq, Q_npq recurrences in another normalisation; here the
recurrence is run numerically for the given lambda, with radii a1 = 2 / (1 + lambda),
a2 = 2 lambda / (1 + lambda)). Degrees up to TERMS / 2 + 3 enter the coefficients up to t^TERMS.

The series converges for s > 2 only, slowly near contact. Near-contact matching (JO sec. 3-7):
each function is written as its singular part g1 S1(t) + g2 S2(t) + g3 S3(t) plus the remainder
series, with S1 = 1/(1 - t^2), S2 = -ln(1 - t^2), S3 = -(1 - t^2) ln(1 - t^2) for the functions
even in t (t S1, ln((1 + t)/(1 - t)), (1 - t^2) ln((1 + t)/(1 - t)) for the odd ones), which behave
as 1/xi, ln(1/xi), xi ln(1/xi) at contact and whose Taylor coefficients are known exactly. The
remainder's coefficients then fall as k^-3 and its series converges at all gaps, down to contact.
The tail past TERMS is estimated from a one-parameter fit of the last half of the remainder to the
next singular form (1 - t^2)^2 S2 (coefficients ~ 16 / k^3) when that fit stands clear of the
oscillations the remainder shows (large lambda or 1/lambda); otherwise it is left out.

The g's are JO's lubrication coefficients, in this module's normalisation::

    X^A: g1 = 2 l^2/(1+l)^3, g2 = l (1 + 7 l + l^2)/(5 (1+l)^3), g3 = (1 + 18 l - 29 l^2 + 18 l^3 + l^4)/(42 (1+l)^3)
    Y^A: g2 = 4 l (2 + l + 2 l^2)/(15 (1+l)^3), g3 = 2 (16 - 45 l + 58 l^2 - 45 l^3 + 16 l^4)/(375 (1+l)^3)
    Y^B: g2 = -l (4 + l)/(5 (1+l)^2), g3 = -(32 - 33 l + 83 l^2 + 43 l^3)/(250 (1+l)^2)
    X^C: X11C: g3 = -l^2/(4 (1+l));  X12C: 8/(1+l)^3 times l^2/(4 (1+l))
    Y^C: Y11C: g2 = 2 l/(5 (1+l)), g3 = (8 + 6 l + 33 l^2)/(125 (1+l))
         Y12C: 8/(1+l)^3 times [g2 = l^2/(10 (1+l)), g3 = l (43 - 24 l + 43 l^2)/(500 (1+l))]

with the 12 functions' singular parts -2/(1+l) (X^A, Y^A) and -4/(1+l)^2 (Y^B) times the 11 ones.
Note the 8/(1+l)^3 of Y12C and X12C: in the normalisation C12 = pi mu (a1 + a2)^3 Y12C, the
logarithm of Y12C is 4 l^2 / (5 (1+l)^4) ln(1/xi) (symmetric in l -> 1/l, as reciprocity requires);
l^2/(10 (1+l)) is JO's coefficient for (1+l)^3 Y12C / 8 and agrees with it at l = 1 only. Every g was
checked against the computed series itself: with them the remainder's coefficients fall as k^-3
(tests/particles/test_twosphere.py).

Accuracy (measured; tests/particles/test_twosphere.py), TERMS = 300:

- X^A against the bispherical solution (particles.near_field.lubrication.pair_resistance_exact): relative
  error <= 4e-8 at gaps 1e-4 ... 10 abar for lambda = 1, 0.6, 1/0.6, 0.3 (1e-9 at 1e-4, 1e-8 to
  4e-8 at 1e-2, round-off from 0.1 abar on).
- X^C at contact against Jeffery's closed forms (X11C = l^3 zeta(3, l/(1+l)) / (1+l)^3,
  X12C = -8 l^3 zeta(3) / (1+l)^6): within 2e-7 for 0.1 <= lambda <= 1, 8e-7 at 3, 3e-5 at 10.
- JO's equal-sphere constants (0.9954, -0.3502, 0.9983, -0.2737, 0.7028, -0.0274 for X11A ... Y12C;
  Y11B, Y12B give 0.2390, -0.0017) to their 4 decimals; the mobility R^-1 against Rotne-Prager-
  Yamakawa at r = 20, 40 abar with the errors falling at the orders of the first neglected
  reflections; R symmetric to round-off, also between columns from independent solves (B and the
  forces due to rotations, the 12 and 21 blocks).
- Truncation (300 against 450 or 600 terms): largest at contact, where it is <= 1e-5 absolute
  (Y11C, Y12C worst: 5e-6 relative at xi = 1e-4 ... 1e-3, 2e-6 at 1e-2) for 0.3 <= lambda <= 3,
  <= 3e-5 at lambda = 10 or 0.1; below 1e-12 for xi >= 0.1, round-off for xi >= 0.3, where the
  plain power series is used.

Limits: s > 2 only (no contact or overlap). The coefficients settle into their asymptotic form only
for k >> max(lambda, 1/lambda): for the small sphere's functions at size ratios beyond ~10 the
truncation error grows as (max(lambda, 1/lambda) / TERMS)^2 (~1e-3 at 40 with 300 terms; pass
``terms``). The g3 of X^A, Y^A, Y^B and Y^C are confirmed by the series only to ~2e-3 absolute
(they set how fast the remainder converges, not the values). The wall limit (lambda -> infinity) is approached
as 1/lambda: X11A extrapolates to Brenner's wall resistance within 0.3 %; the wall constants of
Y11A, Y11C, Y11B extrapolate to 0.9545, 0.3732, 0.3847 (units 6 pi mu a, 8 pi mu a^3, 4 pi mu a^2),
within 0.009 of Goldman, Cox & Brenner's 0.9588, 0.3817, 0.3789.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.special import gammaln

TERMS = 300
NAMES = ("X11A", "X12A", "Y11A", "Y12A", "Y11B", "Y12B", "X11C", "X12C", "Y11C", "Y12C")
_P, _PHI, _CHI = 0, 1, 2          # Lamb's pressure, potential and toroidal harmonics


# ------------------------------------------------------------------------- the recurrence
def _couplings(mu, a, b, n_max):
    """Re-expansion of a Lamb field of a sphere of radius b (degree l, decaying) into the growing
    Lamb harmonics (degree n) about a sphere of radius a, its centre R e_z below the source, both
    scaled to their sphere's surface, mean radius 1, R = 2 / t. Returns {(target type, source type):
    (matrix[n-1, l-1], delta)}: the coupling multiplies t^(n + l + 1 + delta)."""
    n = np.arange(1, n_max + 1, dtype=float)[:, None]
    l = np.arange(1, n_max + 1, dtype=float)[None, :]
    la, lb = math.log(a / 2), math.log(b / 2)

    def term(nn, ll, i, j):
        # translation coefficient (-1)^(l+mu) (n+l)! / ((n+mu)! (l-mu)!) times a^i b^j / 2^(i+j)
        with np.errstate(invalid="ignore", over="ignore"):
            v = np.exp(gammaln(nn + ll + 1) - gammaln(nn + mu + 1) - gammaln(ll - mu + 1) + i * la + j * lb)
        return np.where(nn >= mu, v * (-1.0) ** (ll + mu), 0.0)

    k = {}
    k[_P, _P] = (term(n, l, n + 1, l), 0)
    k[_CHI, _CHI] = (l * ((l + 1) * term(n, l, n, l + 1) + (l - mu + 1) * term(n, l + 1, n, l + 1)) / (n * (n + 1)), 0)
    k[_PHI, _PHI] = ((-(l + 1) * term(n, l, n - 1, l + 2) - (l - mu + 1) * term(n, l + 1, n - 1, l + 2)) / n, 0)
    c1, c2 = (l + 1) * (l - 2) / (2 * l * (2 * l - 1)), (l - 2) / (2 * l * (2 * l - 1))
    e1, e2 = (l + 1) * (1 - l) / (l * (2 * l - 1)), (l - 2) / (l * (2 * l - 1))
    v = c1 * term(n, l, n - 1, l) + c2 * (l - mu + 1) * term(n, l + 1, n - 1, l)
    v = v + (n - mu) / (2 * n - 1) * (e1 * term(n - 1, l, n - 1, l) - e2 * (l - mu + 1) * term(n - 1, l + 1, n - 1, l))
    k[_PHI, _P] = (v / n, -2)
    if mu:
        k[_CHI, _P] = (mu * term(n, l, n, l) / (l * n * (n + 1)), -1)
        k[_PHI, _CHI] = (-mu * term(n, l, n - 1, l + 1) / n, -1)
    return k


def _response(g):
    """Brenner's no-slip solution: the decaying Lamb coefficients (P, Phi, chi; scaled) of a sphere
    whose surface velocity minus the incident field is the growing field g (scaled)."""
    n = np.arange(1, g.shape[1] + 1, dtype=float)[:, None]
    p = n * (2 * n - 1) / (n + 1) * ((2 * n + 1) * g[_PHI] + g[_P] / 2)
    phi = n / (2 * (n + 1)) * ((2 * n - 1) * g[_PHI] + (2 * n + 1) / (2 * (2 * n + 3)) * g[_P])
    return np.stack([p, phi, g[_CHI]])


def _degree_one_series(mu, lam, terms):
    """Power series in t of the degree-1 Lamb coefficients of both spheres for four motions:
    U1, U2 (unit translation along e_z for mu = 0, e_x for mu = 1) and W1, W2 (unit rotation about
    e_z, resp. e_y). Returns the radii and out[sphere, type, order, motion]."""
    a = np.array([2 / (1 + lam), 2 * lam / (1 + lam)])
    n_max = terms // 2 + 3
    n = np.arange(1, n_max + 1)[:, None]
    l = np.arange(1, n_max + 1)[None, :]
    pairs = []
    for target in (0, 1):
        lst = []
        for (tt, st), (m, delta) in _couplings(mu, a[target], a[1 - target], n_max).items():
            if target == 1:           # the source lies at -R: the sign (-1)^(e + 1), e the power of t
                m = m * (-1.0) ** (n + l + delta)
            lst.append((tt, st, delta, m))
        pairs.append(lst)
    off = n_max + 4
    # incident[target, type, n - 1, order - n + off, motion]: skewed so that each coupling adds a block
    incident = np.zeros((2, 3, n_max, terms + 2 * n_max + 8, 4))
    out = np.zeros((2, 3, terms + 1, 4))
    rows = np.arange(n_max)
    for k in range(terms + 1):
        decaying = []
        for sphere in (0, 1):
            g = -incident[sphere][:, rows, k - rows - 1 + off]
            if k == 0:
                g[_PHI, 0, sphere] += 1.0                 # U: Phi_1 = U . x
                g[_CHI, 0, 2 + sphere] += a[sphere]       # W: chi_1 = W . x
            d = _response(g)
            out[sphere, :, k] = d[:, 0]
            decaying.append(d)
        for target in (0, 1):
            d = decaying[1 - target]
            for tt, st, delta, m in pairs[target]:
                # a degree-n multipole at order q reaches the other sphere's degree 1 at order >= q + n
                left = terms - k - 2 - delta
                n_top = min(n_max, max(left // 2, min(1, left)))
                l_top = min(n_max, k + 1, left)
                if n_top < 1 or l_top < 1:
                    continue
                q0 = k + 2 + delta + off
                incident[target, tt, :n_top, q0:q0 + l_top] += m[:n_top, :l_top, None] * d[st, None, :l_top]
    return a, out


@functools.lru_cache(maxsize=32)
def _raw_series(lam, terms):
    """Taylor coefficients in t of all the scalar functions at size ratio lam, JO's normalisation
    (mean radius 1). Besides the ten NAMES: the 21 and 22 functions of the same solves, and the B
    functions again from the forces due to rotations ('~' names: Y11B~ from F1 due to W1, Y12B~ from
    F2 due to W1, Y21B~ from F1 due to W2, Y22B~ from F2 due to W2), for the reciprocity checks."""
    (a1, a2), ax = _degree_one_series(0, lam, terms)
    _, tr = _degree_one_series(1, lam, terms)
    r = {}
    for letter, o in (("X", ax), ("Y", tr)):
        p, c = o[:, _P], o[:, _CHI]                # [sphere, order, motion]
        r[letter + "11A"], r[letter + "22A"] = 2 / 3 * p[0, :, 0], 2 / 3 * p[1, :, 1]
        r[letter + "12A"], r[letter + "21A"] = 2 / 3 * a1 * p[0, :, 1], 2 / 3 * a2 * p[1, :, 0]
        r[letter + "11C"], r[letter + "22C"] = c[0, :, 2] / a1, c[1, :, 3] / a2
        r[letter + "12C"], r[letter + "21C"] = a1 ** 2 * c[0, :, 3], a2 ** 2 * c[1, :, 2]
    p, c = tr[:, _P], tr[:, _CHI]
    # T_y = -(4 pi a^2 or 4 pi abar^2) Y^B U_x, since eps_yxz = -1; F_x = (B^T)_xy W_y likewise
    r["Y11B"], r["Y22B"] = -2 * c[0, :, 0], -2 * c[1, :, 1]
    r["Y12B"], r["Y21B"] = -2 * a1 ** 2 * c[0, :, 1], -2 * a2 ** 2 * c[1, :, 0]
    r["Y11B~"], r["Y22B~"] = -p[0, :, 2] / a1, -p[1, :, 3] / a2
    r["Y12B~"], r["Y21B~"] = -a2 * p[1, :, 2], -a1 * p[0, :, 3]
    return r


# ------------------------------------------------------------------------- near-contact matching
def _g(lam):
    """JO's lubrication coefficients (parity of the series in t, prefactor, (g1, g2, g3)) of the
    ten functions at size ratio lam (see the module docstring)."""
    l, L = lam, 1 + lam
    xa = (2 * l ** 2 / L ** 3, l * (1 + 7 * l + l ** 2) / (5 * L ** 3),
          (1 + 18 * l - 29 * l ** 2 + 18 * l ** 3 + l ** 4) / (42 * L ** 3))
    ya = (0.0, 4 * l * (2 + l + 2 * l ** 2) / (15 * L ** 3),
          2 * (16 - 45 * l + 58 * l ** 2 - 45 * l ** 3 + 16 * l ** 4) / (375 * L ** 3))
    yb = (0.0, -l * (4 + l) / (5 * L ** 2), -(32 - 33 * l + 83 * l ** 2 + 43 * l ** 3) / (250 * L ** 2))
    xc = (0.0, 0.0, l ** 2 / (4 * L))
    yc11 = (0.0, 2 * l / (5 * L), (8 + 6 * l + 33 * l ** 2) / (125 * L))
    yc12 = (0.0, l ** 2 / (10 * L), l * (43 - 24 * l + 43 * l ** 2) / (500 * L))
    return {"X11A": (0, 1.0, xa), "X12A": (1, -2 / L, xa), "Y11A": (0, 1.0, ya), "Y12A": (1, -2 / L, ya),
            "Y11B": (1, 1.0, yb), "Y12B": (0, -4 / L ** 2, yb), "X11C": (0, -1.0, xc), "X12C": (1, 8 / L ** 3, xc),
            "Y11C": (0, 1.0, yc11), "Y12C": (1, 8 / L ** 3, yc12)}


def singular_part(name, lam):
    """(parity, prefactor, (g1, g2, g3)) of any function of ``_raw_series``: the function behaves as
    prefactor (g1 / xi + g2 ln(1 / xi) + const + g3 xi ln(1 / xi)) at contact; parity 0 for a series
    in even powers of t. The 21 and 22 functions are those of sphere 1 at 1 / lam (B: sign flipped)."""
    base = name.rstrip("~")
    swap = {"21": "12", "22": "11"}.get(base[1:3])
    if swap is None:
        return _g(lam)[base]
    parity, pref, g = _g(1 / lam)[base[0] + swap + base[3]]
    return parity, (-pref if base[3] == "B" else pref), g


def _singular_coefficients(parity, n):
    """Taylor coefficients (up to t^n) of S1, S2, S3 and S4 = (1 - t^2) S3."""
    k = np.arange(n + 1)
    out = np.zeros((4, n + 1))
    on = k % 2 == parity
    out[0, on] = 1.0
    out[1, on & (k > 0)] = 2.0 / k[on & (k > 0)]
    for j in (2, 3):
        out[j] = out[j - 1]
        out[j, 2:] -= out[j - 1, :-2]
    return out


def _singular_functions(parity, xi):
    """S1 ... S4 of the module docstring at gaps xi, written in xi (no cancellation at contact)."""
    u = xi * (4 + xi) / (2 + xi) ** 2                       # 1 - t^2
    if parity == 0:
        q = -np.log(u)
        return np.array([1 / u, q, u * q, u * u * q])
    q = np.log((4 + xi) / xi)
    return np.array([2 / (2 + xi) / u, q, u * q, u * u * q])


class _Function:
    """One resistance function: its singular part and the remainder series (with its tail)."""

    def __init__(self, coefficients, parity, pref, g):
        n = len(coefficients) - 1
        self.coefficients = coefficients
        basis = _singular_coefficients(parity, n)
        self.parity, self.weights = parity, np.zeros(4)
        self.weights[:3] = pref * np.asarray(g)
        rest = coefficients - self.weights @ basis
        # tail: fit the last half of the remainder to S4's coefficients when it is clear of the noise
        k = np.arange(n + 1)
        window = (k % 2 == parity) & (k >= n // 2) & (k > 4)
        b, y = basis[3, window], rest[window]
        g4 = (b @ y) / (b @ b)
        spread = np.sqrt(np.mean((y - g4 * b) ** 2))
        if abs(g4) * np.sqrt(np.mean(b * b)) > 3 * spread:
            self.weights[3] = g4
            rest = rest - g4 * basis[3]
        self.rest = rest

    def __call__(self, xi, powers=None):
        """Values at gaps xi (array); ``powers`` = t^k (len(xi), TERMS + 1) if already at hand. Where
        t^TERMS < 1e-18 the plain power series is exact to round-off and is used instead."""
        xi = np.asarray(xi, dtype=float)
        t = 2 / (2 + xi)
        if powers is None:
            powers = np.power.outer(t, np.arange(len(self.rest)))
        near = powers[..., -1] >= 1e-18
        out = powers @ self.coefficients
        if np.any(near):
            x = xi[near]
            out[near] = self.weights @ _singular_functions(self.parity, x) + powers[near] @ self.rest
        return out

    def contact_constant(self):
        """The O(1) term of the function at contact (JO's A11X, ..., C12Y, in this normalisation):
        the limit of f - g1' / xi - g2' ln(1 / xi), g' the prefactor times g."""
        g1, g2 = self.weights[:2]
        return self.rest.sum() + (0.75 * g1 if self.parity == 0 else 0.25 * g1 + g2 * math.log(4.0))


@functools.lru_cache(maxsize=32)
def _functions(lam, terms):
    return {name: _Function(c, *singular_part(name, lam)) for name, c in _raw_series(lam, terms).items()}


def _check_lambda(lam):
    lam = float(lam)
    if not lam > 0:
        raise ValueError(f"size ratio must be positive, got {lam}")
    return lam


def resistance_scalars(lam, s, terms=TERMS):
    """The ten resistance functions (JO's normalisation, module docstring) of two spheres of size
    ratio ``lam`` = a2 / a1 at scaled centre distance ``s`` = 2 r / (a1 + a2) > 2. ``s`` may be an
    array (the values are then arrays of its shape). Coefficients are computed once per lam."""
    lam = _check_lambda(lam)
    s_arr = np.asarray(s, dtype=float)
    if np.any(s_arr <= 2):
        raise ValueError("the spheres overlap or touch: s must exceed 2")
    funcs = _functions(lam, int(terms))
    xi = np.atleast_1d(s_arr - 2).ravel()
    powers = np.power.outer(2 / (2 + xi), np.arange(int(terms) + 1))
    out = {name: funcs[name](xi, powers).reshape(s_arr.shape) for name in NAMES}
    if s_arr.ndim == 0:
        out = {k: float(v) for k, v in out.items()}
    return out


def contact_constants(lam, terms=TERMS):
    """JO's near-contact constants (the O(1) terms at contact) of the ten functions."""
    funcs = _functions(_check_lambda(lam), int(terms))
    return {name: funcs[name].contact_constant() for name in NAMES}


def _blocks(x11, y11, x12, y12, d):
    dd = np.outer(d, d)
    return x11 * dd + y11 * (np.eye(3) - dd), x12 * dd + y12 * (np.eye(3) - dd)


def pair_resistance(a1, a2, gap, mu=1.0, terms=TERMS):
    """Resistance matrix R (12 x 12) of sphere 1 (radius a1) at the origin and sphere 2 (radius a2) at
    (r, 0, 0), r = a1 + a2 + gap: [F1, F2, T1, T2] = R @ [U1, U2, W1, W2] with F, T the force and
    torque the spheres exert on the fluid, W the angular velocities, viscosity ``mu``. JO's dimensional
    forms, the sphere-2 blocks from lambda -> 1 / lambda and d -> -d; R is symmetric."""
    a1, a2, gap = float(a1), float(a2), float(gap)
    if gap <= 0:
        raise ValueError("gap must be positive")
    lam = a2 / a1
    s = 2 * (a1 + a2 + gap) / (a1 + a2)
    f = resistance_scalars(lam, s, terms)
    g = resistance_scalars(1 / lam, s, terms)
    d = np.array([1.0, 0.0, 0.0])
    eps_d = np.array([[0.0, d[2], -d[1]], [-d[2], 0.0, d[0]], [d[1], -d[0], 0.0]])   # eps_ijk d_k
    A11, A12 = _blocks(f["X11A"], f["Y11A"], f["X12A"], f["Y12A"], d)
    A22, A21 = _blocks(g["X11A"], g["Y11A"], g["X12A"], g["Y12A"], d)
    C11, C12 = _blocks(f["X11C"], f["Y11C"], f["X12C"], f["Y12C"], d)
    C22, C21 = _blocks(g["X11C"], g["Y11C"], g["X12C"], g["Y12C"], d)
    b = a1 + a2
    A = np.block([[6 * np.pi * a1 * A11, 3 * np.pi * b * A12], [3 * np.pi * b * A21, 6 * np.pi * a2 * A22]])
    # B: T = B U; sphere 2's functions at 1 / lambda with d -> -d, i.e. a sign flip
    B = np.block([[4 * np.pi * a1 ** 2 * f["Y11B"] * eps_d, np.pi * b ** 2 * f["Y12B"] * eps_d],
                  [-np.pi * b ** 2 * g["Y12B"] * eps_d, -4 * np.pi * a2 ** 2 * g["Y11B"] * eps_d]])
    C = np.block([[8 * np.pi * a1 ** 3 * C11, np.pi * b ** 3 * C12], [np.pi * b ** 3 * C21, 8 * np.pi * a2 ** 3 * C22]])
    return mu * np.block([[A, B.T], [B, C]])
