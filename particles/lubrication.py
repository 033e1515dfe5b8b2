"""Lubrication: the near-field resistance that FCM's envelopes do not resolve (paper Sec. 3).

FCM resolves the flow between two spheres, or a sphere and a wall, down to gaps of about half a
radius; below that the squeeze resistance grows as a/gap and FCM's levels off. The correction
added here is, for each close pair and each sphere near a wall,

    Delta R(gap) = R_exact(gap) - R_FCM(gap)           (units of 6 pi mu a),

with R_exact the exact resistance of the normal (squeeze) mode: for two equal spheres approaching
along their line of centres, (X11A - X12A), the bispherical series of Maude (1961) / Brenner
(1961); for a sphere approaching a plane wall, Brenner's (1961) series. R_FCM is the same
resistance of this project's FCM (monopoles and rigidity stresslets, grid a/3, support 4 s),
tabulated by ``python -m particles.lubrication --make-table`` (written to
particles/data/lubrication_fcm.npz, committed with this module). Between table gaps it is
interpolated in log(gap) (cubic); beyond ``GAP_CUT`` = 1 a, where FCM is within 0.4 % of the
exact value, the correction is tapered to zero over [0.75 a, 1 a]; below ``GAP_MIN`` = 1e-3 a
the gap is held at GAP_MIN (the regularisation that keeps the resistance finite; the contact
force acts below 0.01 a anyway).

Forces: a pair i, j with unit vector n from j to i and gap h gets F_i = -(6 pi mu abar /
2) Delta R(h) n n . (U_i - U_j) and F_j = -F_i; a sphere at gap h from a wall gets
F_i = -6 pi mu a Delta R_w(h) (U_i . e_y) e_y, and, for its motion parallel to the wall,
-6 pi mu a Delta R_t(h) (U_x, 0, U_z) with Delta R_t = Goldman-Cox-Brenner's (8/15) ln(a/h) + 0.9588
minus this FCM's translational resistance (from its force and torque solves), where positive
(below h ~ 0.19 a, where the two cross; the rotation coupling is not corrected). Their stresslet uses the contact stress's
convention (-1/2 d (x) F on both spheres of a pair; -d (x) F for a wall).

Unequal radii (bidisperse): the exact relative resistance of two spheres of radii a1, a2 from the
bispherical solution (``pair_resistance_exact``), and an FCM table per size ratio and grid spacing
(``make_bidisperse_table``; committed for lambda = 0.6 at grid a_L/3, made on first use into the
cache directory otherwise) with the large-large, large-small and small-small pairs (gaps in units of
the pair's abar) and both species at a wall (gaps in units of their radius): docs/lubrication.md.

Not yet: the tangential (shear) mode between two spheres (Jeffrey-Onishi Y functions) and the
rotation modes at a wall.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

TABLE = Path(__file__).parent / "data" / "lubrication_fcm.npz"
GAP_MIN = 1e-3
GAP_CUT = 1.0
GAP_TAPER = 0.75
TANGENTIAL_CUT = 0.3
TABLE_GAPS = np.geomspace(1e-3, 1.5, 33)


# ------------------------------------------------------------------------- exact resistances
def _series(alpha, term):
    s = 0.0
    for n in range(1, 100000):
        x = (2 * n + 1) * alpha
        t = n * (n + 1) / ((2 * n - 1) * (2 * n + 3)) * term(n, x, alpha)
        s += t
        if x > 80 and abs(t) < 1e-16 * abs(s):
            break
    return 4.0 / 3.0 * math.sinh(alpha) * s


def _wall_term(n, x, a):
    # (2 sinh x + (2n+1) sinh 2a) / (4 sinh^2(x/2) - (2n+1)^2 sinh^2 a) - 1, scaled by e^-x
    e = math.exp(-x)
    num = (1.0 - e * e) + (2 * n + 1) * math.sinh(2 * a) * e
    den = (1.0 + e * e) - 2.0 * e - (2 * n + 1) ** 2 * math.sinh(a) ** 2 * e
    return num / den - 1.0


def _pair_term(n, x, a):
    # (4 cosh^2(x/2) + (2n+1)^2 sinh^2 a) / (2 sinh x - (2n+1) sinh 2a) - 1, scaled by e^-x
    e = math.exp(-x)
    num = (1.0 + e * e) + 2.0 * e + (2 * n + 1) ** 2 * math.sinh(a) ** 2 * e
    den = (1.0 - e * e) - (2 * n + 1) * math.sinh(2 * a) * e
    return num / den - 1.0


def wall_parallel_gcb(gap):
    """Goldman, Cox & Brenner (1967): resistance / (6 pi mu a U) of a sphere translating (without
    rotating) parallel to a plane wall at small gap: (8/15) ln(a / gap) + 0.9588 (gap << a)."""
    return 8.0 / 15.0 * np.log(1.0 / np.asarray(gap, dtype=float)) + 0.9588


def wall_normal_exact(gap):
    """Brenner (1961): resistance / (6 pi mu a U) of a sphere moving normal to a plane wall at gap
    ``gap`` (units of a) from it."""
    return np.vectorize(lambda g: _series(math.acosh(1.0 + g), _wall_term))(np.asarray(gap, dtype=float))


def pair_squeeze_exact(gap):
    """Maude (1961) / Brenner (1961): (X11A - X12A), the resistance / (6 pi mu a U) of each of two
    equal spheres approaching each other with speeds U along their line of centres, at surface gap
    ``gap`` (units of a)."""
    return np.vectorize(lambda g: _series(math.acosh(1.0 + 0.5 * g), _pair_term))(np.asarray(gap, dtype=float))


def pair_resistance_exact(a1, a2, gap, tol=1e-15):
    """Exact resistance matrix R (2 x 2, units of mu) of two rigid spheres of radii a1, a2 translating
    along their line of centres at surface gap ``gap``: F = R V, forces and velocities along the
    line (sphere 1 on its positive side). Stokes flow in bispherical coordinates (Stimson & Jeffery
    1926; Maude 1961, Brenner 1961 for equal spheres and a plane): for each order n the four
    coefficients of U_n(xi) meet no slip on both spheres, written in exponentials that are bounded
    at every n (no overflow near contact); the series stops when its terms fall below ``tol``.
    Checked against the equal-sphere series (pair_squeeze_exact, to 1e-14), the far field
    R12 = -9 pi a1 a2 / r, reciprocity, and the lubrication forms g1 / xi + g2 ln(1 / xi) + const of
    Jeffrey & Onishi (1984) for unequal radii (tests/particles/test_lubrication.py)."""
    d = a1 + a2 + gap
    c = math.sqrt((d * d - (a1 + a2) ** 2) * (d * d - (a1 - a2) ** 2)) / (2 * d)
    al, be = math.asinh(c / a1), math.asinh(c / a2)
    out = np.zeros((2, 2))
    rhs = np.zeros((4, 2))
    for n in range(1, 10 ** 6):
        k1, k2 = n - 0.5, n + 1.5
        pre = c * c / math.sqrt(2.0) * n * (n + 1)
        ea1, ea2, eb1, eb2 = math.exp(-k1 * al), math.exp(-k2 * al), math.exp(-k1 * be), math.exp(-k2 * be)
        # targets: the uniform-translation stream function's coefficient and its xi-derivative
        rhs[:, 0] = [pre * (ea1 / (2 * n - 1) - ea2 / (2 * n + 3)),
                     pre * (-k1 * ea1 / (2 * n - 1) + k2 * ea2 / (2 * n + 3)), 0.0, 0.0]
        rhs[:, 1] = [0.0, 0.0, pre * (eb1 / (2 * n - 1) - eb2 / (2 * n + 3)),
                     -pre * (-k1 * eb1 / (2 * n - 1) + k2 * eb2 / (2 * n + 3))]
        # basis e^{k1 (xi - al)}, e^{-k1 (xi + be)}, e^{k2 (xi - al)}, e^{-k2 (xi + be)} at xi = al, -be
        g1, g2 = ea1 * eb1, ea2 * eb2
        m = np.array([[1.0, g1, 1.0, g2], [k1, -k1 * g1, k2, -k2 * g2],
                      [g1, 1.0, g2, 1.0], [k1 * g1, -k1, k2 * g2, -k2]])
        x = np.linalg.solve(m, rhs)
        term = np.array([2 * (x[0] * ea1 + x[2] * ea2), 2 * (x[1] * eb1 + x[3] * eb2)])
        out += term
        if n > 5 and np.all(np.abs(term) <= tol * np.abs(out).max()) and max(ea1, eb1) < 1e-3:
            break
    return 2.0 * math.sqrt(2.0) * math.pi / c * out


def pair_relative_exact(a1, a2, gap):
    """Relative (squeeze) resistance of two spheres of radii a1, a2 at surface gap ``gap``, in units of
    6 pi mu abar / 2 (abar = (a1 + a2) / 2): equal and opposite forces F, -F along the line give the
    relative velocity F / C with C = 1 / (e^T R^-1 e), e = (1, -1); returns 2 C / (6 pi abar), which is
    (X11A - X12A) for equal spheres."""
    vals = []
    for g in np.atleast_1d(np.asarray(gap, dtype=float)):
        r = pair_resistance_exact(a1, a2, g)
        e = np.array([1.0, -1.0])
        vals.append(2.0 / (e @ np.linalg.solve(r, e)) / (6 * np.pi * 0.5 * (a1 + a2)))
    return np.array(vals) if np.ndim(gap) else float(vals[0])


# ------------------------------------------------------------------------- the FCM table
def fcm_resistances(gaps, grid_spacing=1.0 / 3.0, box=16.0, height=24.0):
    """(pair squeeze, wall normal) resistances / (6 pi mu a U) of this project's FCM at ``gaps``:
    two unit spheres in a periodic box of side ``box`` (the squeeze mode is insensitive to the
    images); one sphere in a channel of height ``height``, periodic ``box`` x ``box``."""
    from .box import Box
    from .mobility import Mobility

    pair = Mobility(Box(box, box, box, walls=False), [1.0, 1.0], grid_spacing=grid_spacing, stresslets=True,
                    tol=1e-8, planner="FFTW_ESTIMATE")
    wall = Mobility(Box(box, height, box, walls=True), [1.0], grid_spacing=grid_spacing, stresslets=True,
                    tol=1e-8, planner="FFTW_ESTIMATE")
    c = np.full(3, 0.5 * box)
    rp, rw, rt = [], [], []
    for g in np.atleast_1d(gaps):
        d = 1.0 + 0.5 * g
        res = pair.solve(np.array([c - [d, 0, 0], c + [d, 0, 0]]), np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
        rp.append(1.0 / (6 * np.pi * 0.5 * (res.velocities[0, 0] - res.velocities[1, 0])))
        x = np.array([[0.5 * box, 1.0 + g, 0.5 * box]])
        res = wall.solve(x, np.array([[0.0, -1.0, 0.0]]))
        rw.append(1.0 / (6 * np.pi * -res.velocities[0, 1]))
        rt.append(wall_parallel_resistance(wall, x) / (6 * np.pi))
    return np.array(rp), np.array(rw), np.array(rt)


def wall_parallel_resistance(mobility, x):
    """Force / U to translate the sphere at ``x`` along x parallel to the wall without rotating: the
    (U_x, Omega_z) block of the mobility from a force and a torque solve, inverted."""
    a = mobility.solve(x, np.array([[1.0, 0.0, 0.0]]))
    b = mobility.solve(x, np.zeros((1, 3)), torques=np.array([[0.0, 0.0, 1.0]]))
    m = np.array([[a.velocities[0, 0], b.velocities[0, 0]], [a.rotations[0, 2], b.rotations[0, 2]]])
    return float(np.linalg.inv(m)[0, 0])


def make_table(path=TABLE):
    gaps = TABLE_GAPS
    pair, wall, tang = fcm_resistances(gaps)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, gaps=gaps, pair_fcm=pair, wall_fcm=wall, wall_parallel_fcm=tang, pair_exact=pair_squeeze_exact(gaps),
             wall_exact=wall_normal_exact(gaps), grid_spacing=1.0 / 3.0, support=4.0)
    return path


# ------------------------------------------------------------------------- bidisperse tables
#: Pair kinds of a bidisperse suspension, indexed by the sum of the species (0 large, 1 small).
PAIR_KINDS = ("large-large", "large-small", "small-small")
#: Directory of tables made outside the source tree (``--make-table --cache``); the environment
#: variable overrides it.
CACHE_ENV = "SUSPFLOW_LUBRICATION_TABLES"


def cache_dir() -> Path:
    import os

    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "suspflow" / "lubrication"


def table_name(lam, grid_spacing):
    """File name of the bidisperse table for a_S / a_L = ``lam`` on a grid of ``grid_spacing`` a_L."""
    return f"lubrication_fcm_lam{lam:.4f}_dx{grid_spacing:.4f}.npz"


def find_table(lam, grid_spacing):
    """Path of the bidisperse table for (lam, grid_spacing), packaged or cached; None if there is none."""
    for d in (TABLE.parent, cache_dir()):
        path = d / table_name(lam, grid_spacing)
        if path.is_file():
            t = np.load(path)
            if abs(float(t["lam"]) - lam) < 1e-6 and abs(float(t["grid_spacing"]) - grid_spacing) < 1e-6:
                return path
    return None


def make_command(lam, grid_spacing):
    return (f"python -m particles.lubrication --make-table --lam {lam:.6g} --grid-spacing {grid_spacing:.6g} "
            "--cache")


def fcm_bidisperse_resistances(gaps, lam, grid_spacing, box=16.0, height=24.0):
    """This FCM's resistances of a bidisperse suspension (radii 1 and ``lam``, grid ``grid_spacing``) at
    ``gaps`` (units: abar of the pair, a of the sphere at a wall): (pair (3, G) relative resistances in
    units of 6 pi mu abar / 2 for the kinds PAIR_KINDS, wall normal (2, G) and wall parallel (2, G)
    resistances in units of 6 pi mu a, for the large and the small sphere)."""
    from .box import Box
    from .mobility import Mobility

    radii = (1.0, float(lam))
    kw = dict(grid_spacing=grid_spacing, stresslets=True, tol=1e-8, planner="FFTW_ESTIMATE")
    c = np.full(3, 0.5 * box)
    pair = np.zeros((3, len(gaps)))
    for kind, (s, t) in enumerate(((0, 0), (0, 1), (1, 1))):
        a1, a2 = radii[s], radii[t]
        abar = 0.5 * (a1 + a2)
        mob = Mobility(Box(box, box, box, walls=False), [a1, a2], **kw)
        for k, g in enumerate(gaps):
            h = g * abar
            x = np.array([c - [a1 + 0.5 * h, 0, 0], c + [a2 + 0.5 * h, 0, 0]])
            res = mob.solve(x, np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
            pair[kind, k] = 2.0 / (6 * np.pi * abar * (res.velocities[0, 0] - res.velocities[1, 0]))
    wall = np.zeros((2, len(gaps)))
    tang = np.zeros((2, len(gaps)))
    for s, a in enumerate(radii):
        mob = Mobility(Box(box, height, box, walls=True), [a], **kw)
        for k, g in enumerate(gaps):
            x = np.array([[0.5 * box, a * (1.0 + g), 0.5 * box]])
            res = mob.solve(x, np.array([[0.0, -1.0, 0.0]]))
            wall[s, k] = 1.0 / (6 * np.pi * a * -res.velocities[0, 1])
            tang[s, k] = wall_parallel_resistance(mob, x) / (6 * np.pi * a)
    return pair, wall, tang


def make_bidisperse_table(lam, grid_spacing, directory=None):
    """Write the bidisperse table (this FCM's and the exact resistances) for (lam, grid_spacing)."""
    gaps = TABLE_GAPS
    pair, wall, tang = fcm_bidisperse_resistances(gaps, lam, grid_spacing)
    radii = (1.0, float(lam))
    exact = np.array([[pair_relative_exact(radii[s], radii[t], g * 0.5 * (radii[s] + radii[t])) for g in gaps]
                      for s, t in ((0, 0), (0, 1), (1, 1))])
    path = Path(directory or TABLE.parent) / table_name(lam, grid_spacing)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, gaps=gaps, pair_fcm=pair, pair_exact=exact, wall_fcm=wall, wall_exact=wall_normal_exact(gaps),
             wall_parallel_fcm=tang, lam=float(lam), grid_spacing=float(grid_spacing), support=4.0,
             radii=np.array(radii))
    return path


class Correction:
    """Delta R(gap) of the pair squeeze and the wall modes, from a committed (or cached) table.

    ``Correction()`` is the equal-sphere table (gaps in units of a, grid a/3);
    ``Correction.for_radii(radii, grid_spacing)`` picks it for one size and the bidisperse table of
    (a_S / a_L, grid_spacing / a_L) for two. Pair methods take ``kind`` (0, 1, 2: PAIR_KINDS), wall
    methods ``species`` (0 large, 1 small); scalars or arrays like the gaps.
    """

    def __init__(self, path=TABLE):
        from scipy.interpolate import CubicSpline

        if not Path(path).is_file():
            raise FileNotFoundError(f"{path}: the lubrication table is missing; make it with "
                                    "`python -m particles.lubrication --make-table`")
        t = np.load(path)
        x = np.log(t["gaps"])
        two = np.atleast_2d
        self._pair = [CubicSpline(x, e - f) for e, f in zip(two(t["pair_exact"]), two(t["pair_fcm"]))]
        wall_exact = two(t["wall_exact"])[0]
        self._wall = [CubicSpline(x, wall_exact - f) for f in two(t["wall_fcm"])]
        self._tang_fcm = [CubicSpline(x, f) for f in two(t["wall_parallel_fcm"])]
        self._pair_fcm = [CubicSpline(x, f) for f in two(t["pair_fcm"])]
        self._wall_fcm = [CubicSpline(x, f) for f in two(t["wall_fcm"])]
        self.grid_spacing = float(t["grid_spacing"])
        self.lam = float(t["lam"]) if "lam" in t else 1.0
        self.path = Path(path)

    @classmethod
    def for_radii(cls, radii, grid_spacing, make=True):
        """The correction of a suspension of these radii on a grid of ``grid_spacing``. Two sizes use
        the bidisperse table of (a_S / a_L, grid_spacing / a_L): packaged, cached, or (``make``) made
        now into the cache directory (about 10 s at grid a_L / 3; a file lock keeps concurrent runs from
        making it twice). A one-line ValueError for more than two sizes, or a missing table with
        ``make=False``."""
        radii = np.asarray(radii, dtype=float)
        sizes = np.unique(np.round(radii / radii.max(), 9)) * radii.max() if radii.size else np.ones(1)
        if sizes.size == 1:
            return cls()
        if sizes.size > 2:
            raise ValueError(f"lubrication: {sizes.size} particle sizes; allowed: one or two sizes "
                             "(mono- or bidisperse)")
        lam, dx = float(sizes[0] / sizes[1]), float(grid_spacing / sizes[1])
        path = find_table(lam, dx)
        if path is None and make:
            from .planning import file_lock

            target = cache_dir() / table_name(lam, dx)
            with file_lock(target):
                path = find_table(lam, dx)
                if path is None:
                    print(f"lubrication: making the FCM table for radius ratio {lam:.4g}, grid {dx:.4g} a_L "
                          f"into {target.parent}", file=sys.stderr, flush=True)
                    path = make_bidisperse_table(lam, dx, target.parent)
        if path is None:
            raise ValueError(f"lubrication: no table for radius ratio {lam:.4g} on a grid of {dx:.4g} a_L; make it "
                             f"with `{make_command(lam, dx)}`, or leave out 'lubrication'")
        return cls(path)

    @staticmethod
    def _taper(g):
        s = np.clip((GAP_CUT - g) / (GAP_CUT - GAP_TAPER), 0.0, 1.0)
        return s * s * (3.0 - 2.0 * s)

    @staticmethod
    def _by(splines, which, fn, g):
        which = np.broadcast_to(np.asarray(which), np.shape(g))
        out = np.zeros(np.shape(g))
        for k, spline in enumerate(splines):
            m = which == k
            if np.any(m):
                out[m] = fn(spline, g[m]) if np.ndim(g) else fn(spline, g)
        return out if np.ndim(g) else float(out)

    def pair(self, gap, kind=0):
        g = np.maximum(np.asarray(gap, dtype=float), GAP_MIN)
        val = self._by(self._pair, kind, lambda sp, x: sp(np.log(np.minimum(x, GAP_CUT))) * self._taper(x), g)
        return np.where(g < GAP_CUT, val, 0.0)

    def wall(self, gap, species=0):
        g = np.maximum(np.asarray(gap, dtype=float), GAP_MIN)
        val = self._by(self._wall, species, lambda sp, x: sp(np.log(np.minimum(x, GAP_CUT))) * self._taper(x), g)
        return np.where(g < GAP_CUT, val, 0.0)

    def pair_fcm(self, gap, kind=0):
        """This FCM's own relative resistance (units of 6 pi mu abar / 2) at gaps below GAP_CUT (1 above)."""
        g = np.clip(np.asarray(gap, dtype=float), GAP_MIN, GAP_CUT)
        return self._by(self._pair_fcm, kind, lambda sp, x: sp(np.log(x)), g)

    def wall_fcm(self, gap, species=0):
        """This FCM's own wall-normal resistance (units of 6 pi mu a) at gaps below GAP_CUT."""
        g = np.clip(np.asarray(gap, dtype=float), GAP_MIN, GAP_CUT)
        return self._by(self._wall_fcm, species, lambda sp, x: sp(np.log(x)), g)

    def wall_tangential(self, gap, species=0):
        """Goldman-Cox-Brenner minus FCM for translation parallel to a wall: positive below the gap
        (~0.19 a) where the two cross, zero above (FCM is the better of the two there)."""
        g = np.maximum(np.asarray(gap, dtype=float), GAP_MIN)
        gl = np.minimum(g, TANGENTIAL_CUT)
        val = self._by(self._tang_fcm, species, lambda sp, x: wall_parallel_gcb(x) - sp(np.log(x)), gl)
        return np.where(g < TANGENTIAL_CUT, np.maximum(val, 0.0), 0.0)


# ------------------------------------------------------------------------- the resistance operator
class LubricationOperator:
    """The linear map U -> F_lub (N, 3) of the pairs and walls within GAP_CUT at given positions
    (gaps in units of the pair's abar, or of the sphere's radius at a wall)."""

    def __init__(self, positions, radii, lengths, walls, mu=1.0, correction=None):
        radii = np.asarray(radii, dtype=float)
        self.mu = float(mu)
        self.n = radii.size
        corr = correction or Correction()
        a_max = float(radii.max()) if radii.size else 1.0
        species = (radii < a_max * (1 - 1e-9)).astype(np.int64)    # 0 large, 1 small
        if species.any() and corr.lam == 1.0:
            raise ValueError("lubrication: unequal radii need the bidisperse table (Correction.for_radii); "
                             "allowed: a Correction made for these radii")
        pos = np.asarray(positions, dtype=float)
        lengths = np.asarray(lengths, dtype=float)
        periodic = np.array([True, not walls, True])
        from scipy.spatial import cKDTree

        box = np.where(periodic, lengths, 10.0 * lengths.max() + 10.0)
        tree = cKDTree(np.where(periodic, pos % np.where(periodic, lengths, np.inf), pos), boxsize=box)
        pairs = np.array(sorted(tree.query_pairs((2.0 + GAP_CUT) * a_max)), dtype=np.int64).reshape(-1, 2)
        d = pos[pairs[:, 0]] - pos[pairs[:, 1]]
        for k in range(3):
            if periodic[k]:
                d[:, k] -= lengths[k] * np.rint(d[:, k] / lengths[k])
        r = np.linalg.norm(d, axis=1)
        ai, aj = radii[pairs[:, 0]], radii[pairs[:, 1]]
        abar = 0.5 * (ai + aj)
        gap = (r - ai - aj) / abar
        c = 6 * np.pi * self.mu * abar * 0.5 * corr.pair(gap, species[pairs[:, 0]] + species[pairs[:, 1]])
        keep = c > 0
        self.pairs, self.nvec, self.cpair = pairs[keep], d[keep] / r[keep, None], c[keep]
        self.dpair = d[keep]
        self.gaps = gap[keep]
        kinds = (species[pairs[:, 0]] + species[pairs[:, 1]])[keep]
        # FCM's own relative resistance of these pairs, above free draining (for the preconditioner)
        ai, aj, abar = ai[keep], aj[keep], abar[keep]
        c_fcm = 6 * np.pi * self.mu * abar * 0.5 * corr.pair_fcm(self.gaps, kinds)
        c_free = 6 * np.pi * self.mu / (1.0 / ai + 1.0 / aj)
        self.cpair_fcm = np.maximum(c_fcm - c_free, 0.0)
        self.radii = radii
        if walls:
            lo, hi = pos[:, 1] / radii - 1.0, (lengths[1] - pos[:, 1]) / radii - 1.0
            drag = 6 * np.pi * self.mu * radii
            self.cwall_lo, self.cwall_hi = drag * corr.wall(lo, species), drag * corr.wall(hi, species)
            self.ctan_lo = drag * corr.wall_tangential(lo, species)
            self.ctan_hi = drag * corr.wall_tangential(hi, species)
            self.dwall_lo, self.dwall_hi = pos[:, 1].copy(), lengths[1] - pos[:, 1]
            near = lambda g: np.where(g < GAP_CUT, np.maximum(corr.wall_fcm(g, species) - 1.0, 0.0), 0.0)  # noqa: E731
            self.cwall_fcm = drag * (near(lo) + near(hi))
        else:
            self.cwall_lo = self.cwall_hi = self.ctan_lo = self.ctan_hi = np.zeros(self.n)
            self.dwall_lo = self.dwall_hi = np.zeros(self.n)
            self.cwall_fcm = np.zeros(self.n)

    def preconditioner(self):
        """P = (R~ + R_lub)^-1 R~ for the coupled solve (I - M L) U = M F (right-preconditioned):
        R~ is a sparse near-field model of the FCM resistance (free draining 6 pi mu a_i, plus, for
        each lubricated pair and wall, FCM's own squeeze resistance above free draining, from the
        table), R_lub = -L the lubrication resistance. Where M is close to R~^-1 on the close pairs,
        (I - M L) P is close to the identity. Returns a callable y -> P y on flat (3N,) vectors."""
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        n = self.n
        drag = 6 * np.pi * self.mu * np.repeat(self.radii, 3)
        rows, cols, vals = [], [], []

        def pair_block(coef):
            if not self.pairs.shape[0]:
                return
            nn = coef[:, None, None] * np.einsum("pk,pl->pkl", self.nvec, self.nvec)
            i, j = self.pairs[:, 0], self.pairs[:, 1]
            for a_, b_, sign in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
                for k in range(3):
                    for m in range(3):
                        rows.append(3 * a_ + k)
                        cols.append(3 * b_ + m)
                        vals.append(sign * nn[:, k, m])

        def diagonal(y_coef, xz_coef):
            idx = np.arange(n)
            rows.extend([3 * idx + 1, 3 * idx, 3 * idx + 2])
            cols.extend([3 * idx + 1, 3 * idx, 3 * idx + 2])
            vals.extend([y_coef, xz_coef, xz_coef])

        def assemble(extra):
            m = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                              shape=(3 * n, 3 * n)).tocsc() if vals else sp.csc_matrix((3 * n, 3 * n))
            return m + sp.diags(drag) + extra

        pair_block(self.cpair_fcm)
        diagonal(self.cwall_fcm, np.zeros(n))
        model = assemble(0)
        rows.clear(), cols.clear(), vals.clear()
        pair_block(self.cpair)
        diagonal(self.cwall_lo + self.cwall_hi, self.ctan_lo + self.ctan_hi)
        lub = assemble(-sp.diags(drag))
        solve = splu((model + lub).tocsc()).solve
        return lambda y: solve(model @ y)

    @property
    def active(self):
        return bool(self.pairs.shape[0] or np.any(self.cwall_lo > 0) or np.any(self.cwall_hi > 0)
                    or np.any(self.ctan_lo > 0) or np.any(self.ctan_hi > 0))

    def forces(self, velocities):
        """F_lub (N, 3) for particle velocities (N, 3)."""
        u = np.asarray(velocities, dtype=float).reshape(self.n, 3)
        f = np.zeros((self.n, 3))
        if self.pairs.shape[0]:
            i, j = self.pairs[:, 0], self.pairs[:, 1]
            rel = np.einsum("pk,pk->p", self.nvec, u[i] - u[j])
            fp = -(self.cpair * rel)[:, None] * self.nvec
            np.add.at(f, i, fp)
            np.add.at(f, j, -fp)
        f[:, 1] -= (self.cwall_lo + self.cwall_hi) * u[:, 1]
        for k in (0, 2):
            f[:, k] -= (self.ctan_lo + self.ctan_hi) * u[:, k]
        return f

    def stresslets(self, velocities):
        """The lubrication stress (N, 3, 3) of these velocities, in the contact stress's convention."""
        u = np.asarray(velocities, dtype=float).reshape(self.n, 3)
        s = np.zeros((self.n, 3, 3))
        if self.pairs.shape[0]:
            i, j = self.pairs[:, 0], self.pairs[:, 1]
            rel = np.einsum("pk,pk->p", self.nvec, u[i] - u[j])
            fp = -(self.cpair * rel)[:, None] * self.nvec
            sp = -0.5 * np.einsum("pm,pk->pmk", self.dpair, fp)
            np.add.at(s, i, sp)
            np.add.at(s, j, sp)
        # wall: the force on i is -c u_y e_y; d is the distance to that wall, signed like the contact's
        s[:, 1, 1] -= self.dwall_lo * (-self.cwall_lo * u[:, 1]) - self.dwall_hi * (-self.cwall_hi * u[:, 1])
        for k in (0, 2):
            s[:, 1, k] -= self.dwall_lo * (-self.ctan_lo * u[:, k]) - self.dwall_hi * (-self.ctan_hi * u[:, k])
        return s


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description="make the FCM lubrication table: equal spheres "
                                 "(particles/data/lubrication_fcm.npz) or, with --lam, a bidisperse one")
    ap.add_argument("--make-table", action="store_true")
    ap.add_argument("--lam", type=float, default=None, help="a_S / a_L of a bidisperse table (0 < lam < 1)")
    ap.add_argument("--grid-spacing", type=float, default=1.0 / 3.0, help="FCM grid spacing in a_L (bidisperse)")
    ap.add_argument("--cache", action="store_true", help=f"write the bidisperse table to {cache_dir()} "
                    "(default: particles/data, for committing)")
    args = ap.parse_args(argv)
    if not args.make_table:
        ap.print_help()
        return 0
    if args.lam is not None:
        if not 0.0 < args.lam < 1.0 or not 0.0 < args.grid_spacing <= 1.0:
            ap.error(f"--lam {args.lam:g} --grid-spacing {args.grid_spacing:g}: allowed 0 < lam < 1 and "
                     "0 < grid spacing <= 1")
        path = make_bidisperse_table(args.lam, args.grid_spacing, cache_dir() if args.cache else None)
        t = np.load(path)
        for k, g in enumerate(t["gaps"]):
            print(f"gap {g:.4g}: " + "  ".join(f"{name} FCM {t['pair_fcm'][i, k]:.4f} exact {t['pair_exact'][i, k]:.4f}"
                                              for i, name in enumerate(PAIR_KINDS)))
        print(f"wrote {path}")
        return 0
    path = make_table()
    t = np.load(path)
    for g, p, pe, w, we, wt in zip(t["gaps"], t["pair_fcm"], t["pair_exact"], t["wall_fcm"], t["wall_exact"],
                                   t["wall_parallel_fcm"]):
        print(f"gap {g:.4g}: pair FCM {p:.4f} exact {pe:.4f}   wall FCM {w:.4f} exact {we:.4f}   "
              f"parallel FCM {wt:.4f} GCB {wall_parallel_gcb(g):.4f}")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
