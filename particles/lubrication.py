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

Not yet: the tangential (shear) mode between two spheres (Jeffrey-Onishi Y functions), the
rotation modes at a wall, and unequal radii (the table is for equal spheres; refused with a
one-line error instead of being left out silently).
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


class Correction:
    """Delta R(gap) for the pair squeeze and the wall normal modes, from the committed table."""

    def __init__(self, path=TABLE):
        from scipy.interpolate import CubicSpline

        if not Path(path).is_file():
            raise FileNotFoundError(f"{path}: the lubrication table is missing; make it with "
                                    "`python -m particles.lubrication --make-table`")
        t = np.load(path)
        x = np.log(t["gaps"])
        self._pair = CubicSpline(x, t["pair_exact"] - t["pair_fcm"])
        self._wall = CubicSpline(x, t["wall_exact"] - t["wall_fcm"])
        self._tang_fcm = CubicSpline(x, t["wall_parallel_fcm"])
        self.grid_spacing = float(t["grid_spacing"])

    @staticmethod
    def _taper(g):
        s = np.clip((GAP_CUT - g) / (GAP_CUT - GAP_TAPER), 0.0, 1.0)
        return s * s * (3.0 - 2.0 * s)

    def pair(self, gap):
        g = np.maximum(np.asarray(gap, dtype=float), GAP_MIN)
        return np.where(g < GAP_CUT, self._pair(np.log(np.minimum(g, GAP_CUT))) * self._taper(g), 0.0)

    def wall(self, gap):
        g = np.maximum(np.asarray(gap, dtype=float), GAP_MIN)
        return np.where(g < GAP_CUT, self._wall(np.log(np.minimum(g, GAP_CUT))) * self._taper(g), 0.0)

    def wall_tangential(self, gap):
        """Goldman-Cox-Brenner minus FCM for translation parallel to a wall: positive below the gap
        (~0.19 a) where the two cross, zero above (FCM is the better of the two there)."""
        g = np.maximum(np.asarray(gap, dtype=float), GAP_MIN)
        gl = np.minimum(g, TANGENTIAL_CUT)
        return np.where(g < TANGENTIAL_CUT, np.maximum(wall_parallel_gcb(gl) - self._tang_fcm(np.log(gl)), 0.0), 0.0)


# ------------------------------------------------------------------------- the resistance operator
class LubricationOperator:
    """The linear map U -> F_lub (N, 3) of the pairs and walls within GAP_CUT at given positions."""

    def __init__(self, positions, radii, lengths, walls, mu=1.0, correction=None):
        radii = np.asarray(radii, dtype=float)
        if np.ptp(radii) > 1e-12:
            raise ValueError("lubrication: unequal radii are not supported yet (the FCM table is for equal "
                             "spheres); allowed: monodisperse suspensions")
        self.a = float(radii[0])
        self.mu = float(mu)
        self.n = radii.size
        corr = correction or Correction()
        pos = np.asarray(positions, dtype=float) / self.a       # gaps in units of a
        lengths = np.asarray(lengths, dtype=float) / self.a
        periodic = np.array([True, not walls, True])
        from scipy.spatial import cKDTree

        box = np.where(periodic, lengths, 10.0 * lengths.max() + 10.0)
        tree = cKDTree(np.where(periodic, pos % np.where(periodic, lengths, np.inf), pos), boxsize=box)
        pairs = np.array(sorted(tree.query_pairs(2.0 + GAP_CUT)), dtype=np.int64).reshape(-1, 2)
        d = pos[pairs[:, 0]] - pos[pairs[:, 1]]
        for k in range(3):
            if periodic[k]:
                d[:, k] -= lengths[k] * np.rint(d[:, k] / lengths[k])
        r = np.linalg.norm(d, axis=1)
        gap = r - 2.0
        c = 6 * np.pi * self.mu * self.a * 0.5 * corr.pair(gap)
        keep = c > 0
        self.pairs, self.nvec, self.cpair = pairs[keep], d[keep] / r[keep, None], c[keep]
        self.dpair = d[keep] * self.a
        self.gaps = gap[keep]
        if walls:
            lo, hi = pos[:, 1] - 1.0, lengths[1] - pos[:, 1] - 1.0
            self.cwall_lo = 6 * np.pi * self.mu * self.a * corr.wall(lo)
            self.cwall_hi = 6 * np.pi * self.mu * self.a * corr.wall(hi)
            self.ctan_lo = 6 * np.pi * self.mu * self.a * corr.wall_tangential(lo)
            self.ctan_hi = 6 * np.pi * self.mu * self.a * corr.wall_tangential(hi)
            self.dwall_lo, self.dwall_hi = pos[:, 1] * self.a, (lengths[1] - pos[:, 1]) * self.a
        else:
            self.cwall_lo = self.cwall_hi = self.ctan_lo = self.ctan_hi = np.zeros(self.n)
            self.dwall_lo = self.dwall_hi = np.zeros(self.n)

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

    ap = argparse.ArgumentParser(description="make the FCM lubrication table (particles/data/lubrication_fcm.npz)")
    ap.add_argument("--make-table", action="store_true")
    args = ap.parse_args(argv)
    if args.make_table:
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
