"""Lubrication: the near-field resistance that FCM's envelopes do not resolve (paper Sec. 3).

FCM resolves the flow between two spheres, or a sphere and a wall, down to gaps of about half a
radius; below that the squeeze resistance grows as a/gap and FCM's levels off, and the shear
(tangential) resistances grow as ln(a/gap) while FCM's stay nearly flat. The correction added here
is, for each close pair and each sphere near a wall, Delta R(gap) = R_exact(gap) - R_FCM(gap), with

- squeeze (along the line of centres): the exact bispherical solution (Maude 1961, Brenner 1961;
  ``pair_resistance_exact`` for unequal radii), units 6 pi mu abar / 2;
- wall normal: Brenner's (1961) series, units 6 pi mu a;
- the pair's relative tangential modes, sliding and counter-rotation (``tangential_modes``: the
  4 x 4 tangential block restricted to the motions orthogonal to the pair's rigid translation and
  rotation, so the correction puts no net force or torque on the pair): Jeffrey & Onishi's (1984)
  resistance functions from the twin-multipole series (particles.near_field.twosphere), units mu abar;
- the wall's translation-rotation block (U.t, a W.b): Goldman, Cox & Brenner (1967), used where
  GCB minus FCM is positive (its positive semi-definite part; it vanishes before TANGENTIAL_CUT).

R_FCM is the same resistance of this project's FCM (monopoles and rigidity stresslets, support 4 s),
tabulated per size ratio and grid spacing by ``python -m particles.near_field.lubrication --make-table`` (into
the cache directory, or the file ``-o`` names): the equal-sphere table for grid a/3
(particles/near_field/data/lubrication_fcm.npz) and lambda = 0.6 at a_L/3 are committed (rewritten only by
``-o particles/near_field/data/NAME``), others are made on first use into the cache directory. Between table gaps the
corrections are interpolated in log(gap) (cubic); the pair corrections are tapered to zero over
[GAP_TAPER, GAP_CUT] = [0.75, 1] abar, where FCM is within 0.4 % (squeeze) and 0.5 % (sliding) of
exact; below ``GAP_MIN`` = 1e-3 the gap is held at GAP_MIN (the regularisation that keeps the
resistance finite; the contact force acts below 0.01 a anyway). The twisting mode (relative
rotation about the line of centres) is not corrected: its resistance stays finite at contact.

The operator (LubricationOperator) is a sparse symmetric positive semi-definite (6N, 6N) resistance
on (U, W); the coupled solve (Mobility(..., lubrication=True)) finds U and W with F, T = applied +
lubrication. Its stress uses the contact stress's convention (-1/2 d (x) F_i on both spheres of a
pair; -d (x) F for a wall). docs/lubrication.md has the measurements.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numba as nb
import numpy as np

from continuum.files import atomic_path

from ..fcm.box import Box
from ..fcm.fcm_mobility import FCMMobility

TABLE = Path(__file__).parent / "data" / "lubrication_fcm.npz"
GAP_MIN = 1e-3
GAP_CUT = 1.0
GAP_TAPER = 0.75
TANGENTIAL_CUT = 0.3
PRECONDITION_CYCLES = 8
#: preconditioners of the coupled solve (Mobility's ``lubrication_preconditioner``); the first is the default
PRECONDITIONERS = ("chebyshev", "multigrid", "none")
#: A-norm accuracy the Chebyshev preconditioner's polynomial guarantees for (R~ + R_lub)^-1 on its bound
#: interval (more buys no GMRES iteration: degree 20-138 gave the same 4 at N = 1000, docs/lubrication.md)
PRECONDITION_ACCURACY = 0.1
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


# ------------------------------------------------------------------------- the FCM tables
#: Format of the tables; 2 added the tangential pair block and the wall's translation-rotation block.
TABLE_VERSION = 2
#: Pair kinds of a bidisperse suspension, indexed by the sum of the species (0 large, 1 small).
PAIR_KINDS = ("large-large", "large-small", "small-small")
#: Directory of tables made outside the source tree (``--make-table`` without ``-o``); the
#: environment variable overrides it.
CACHE_ENV = "SUSPFLOW_LUBRICATION_TABLES"


def tangential_modes(g):
    """Orthonormal basis (..., 4, 2) of a pair's relative tangential motions at gap ``g`` (units of
    abar), in the coordinates x = (U1.t, U2.t, abar W1.b, abar W2.b) (n from sphere 1 to sphere 2, t
    perpendicular to n, b = n x t): the counter-rotation (0, 0, 1, -1) / sqrt 2 and the sliding mode
    (1, -1, r/2, r/2) / norm (r = 2 + g in units of abar). Both are orthogonal to the pair's rigid
    translation (1, 1, 0, 0) and rigid rotation (-r/2, r/2, 1, 1), so a resistance restricted to them
    puts no net force and no net torque on the pair."""
    g = np.asarray(g, dtype=float)
    r = 2.0 + g
    q = np.zeros(g.shape + (4, 2))
    q[..., 2, 0], q[..., 3, 0] = 1 / math.sqrt(2.0), -1 / math.sqrt(2.0)
    norm = np.sqrt(2.0 + 0.5 * r * r)
    q[..., 0, 1], q[..., 1, 1] = 1.0 / norm, -1.0 / norm
    q[..., 2, 1] = q[..., 3, 1] = 0.5 * r / norm
    return q


def pair_tangential_exact(a1, a2, gap):
    """Exact tangential resistance (4 x 4) of spheres a1, a2 at surface gap ``gap`` (absolute units):
    x = (U1.t, U2.t, abar W1.b, abar W2.b) -> f = (F1.t, F2.t, T1.b / abar, T2.b / abar) in units of
    mu abar, the force and torque needed for the motion (Jeffrey & Onishi's functions,
    particles.near_field.twosphere)."""
    from .twosphere import pair_resistance

    r = pair_resistance(a1, a2, gap)
    idx = [1, 4, 8, 11]               # U1y, U2y, W1z, W2z for n = e_x, t = e_y, b = e_z
    abar = 0.5 * (a1 + a2)
    s = np.array([1.0, 1.0, 1.0 / abar, 1.0 / abar])
    return s[:, None] * r[np.ix_(idx, idx)] * s[None, :] / abar


def wall_tangential_gcb(gap):
    """Goldman, Cox & Brenner (1967), gap << a: the resistance (..., 2, 2) of a sphere translating
    parallel to a plane wall and rotating about b = n x t (n towards the wall, t the direction of
    motion), x = (U.t, a W.b) -> f = (F.t, T.b / a), units mu a: [[6 pi ((8/15) L + 0.9588),
    6 pi ((2/15) L - 0.2526)], [sym., 8 pi ((2/5) L + 0.3817)]], L = ln(a / gap). The coupling is
    positive in these coordinates: a sphere sliding over a wall is turned to roll (this FCM's own
    coupling has the same sign)."""
    big = np.log(1.0 / np.asarray(gap, dtype=float))
    out = np.empty(big.shape + (2, 2))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 1] = gcb_entries(big)
    out[..., 1, 0] = out[..., 0, 1]
    return out


def gcb_entries(big):
    """The (0, 0), (0, 1) = (1, 0) and (1, 1) entries of wall_tangential_gcb at L = ``big``, by
    arithmetic only (NumPy arrays or torch tensors alike: particles.backends.torch_lubrication uses it)."""
    return (6 * math.pi * (8.0 / 15.0 * big + 0.9588), 6 * math.pi * (2.0 / 15.0 * big - 0.2526),
            8 * math.pi * (0.4 * big + 0.3817))


def _psd(m):
    """Positive semi-definite part of symmetric matrices (..., k, k)."""
    w, v = np.linalg.eigh(m)
    return np.einsum("...ik,...k,...jk->...ij", v, np.maximum(w, 0.0), v)


def wall_tangential_resistance(mobility, x, index=0):
    """This mobility's (2 x 2) resistance of sphere ``index`` of positions ``x`` near the lower wall
    (the others held force- and torque-free) for x = (U_x, a W_z) -> f = (F_x, T_z / a) (n = -e_y,
    t = e_x, b = e_z), units mu (dimensional): the force-torque mobility of that plane inverted."""
    a = float(mobility.radii[index])
    m = np.zeros((2, 2))
    for col in range(2):
        f, t = np.zeros((len(x), 3)), np.zeros((len(x), 3))
        if col == 0:
            f[index, 0] = 1.0
        else:
            t[index, 2] = a
        res = mobility.solve(x, f, torques=None if col == 0 else t)
        m[:, col] = [res.velocities[index, 0], a * res.rotations[index, 2]]
    r = np.linalg.inv(m)
    return 0.5 * (r + r.T)


def pair_tangential_resistance(mobility, x, t):
    """This mobility's (4 x 4) tangential resistance of its two spheres at ``x`` (2, 3) in the
    coordinates of ``pair_tangential_exact`` with n from sphere 0 to sphere 1, t perpendicular to n and
    b = n x t, units mu abar: four force-torque solves, the mobility inverted."""
    n = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
    t = np.asarray(t, dtype=float)
    b = np.cross(n, t)
    abar = 0.5 * float(mobility.radii.sum())
    m = np.zeros((4, 4))
    for col in range(4):          # unit f = (F1.t, F2.t, T1.b / abar, T2.b / abar)
        f, tq = np.zeros((2, 3)), np.zeros((2, 3))
        if col < 2:
            f[col] = t
        else:
            tq[col - 2] = abar * b
        res = mobility.solve(x, f, torques=tq)
        m[:, col] = [res.velocities[0] @ t, res.velocities[1] @ t, abar * res.rotations[0] @ b,
                     abar * res.rotations[1] @ b]
    r = np.linalg.inv(m) / abar
    return 0.5 * (r + r.T)


def wall_parallel_resistance(mobility, x):
    """Force / U to translate the sphere at ``x`` along x parallel to the wall without rotating."""
    return float(wall_tangential_resistance(mobility, x)[0, 0])


def fcm_table_data(gaps, lam=1.0, grid_spacing=1.0 / 3.0, box=16.0, height=24.0):
    """This FCM's resistances at ``gaps`` for spheres of radii 1 and ``lam`` (lam = 1: one size) on a
    grid of ``grid_spacing``: two spheres in a periodic box of side ``box`` (the relative modes are
    insensitive to the images), one sphere in a channel of height ``height``. A dict of

    pair_fcm (K, G): the relative squeeze resistance, units 6 pi mu abar / 2, for the K pair kinds
        (PAIR_KINDS; one kind for lam = 1), gaps in units of the pair's abar;
    pair_tangential_fcm (K, G, 4, 4): the tangential block in ``pair_tangential_exact``'s coordinates;
    wall_fcm (S, G): the wall-normal resistance, units 6 pi mu a, gaps in units of a, per species;
    wall_tangential_fcm (S, G, 2, 2): the block of ``wall_tangential_gcb``'s coordinates, units mu a;
    wall_parallel_fcm (S, G): translation without rotation, units 6 pi mu a."""
    radii = (1.0,) if lam == 1.0 else (1.0, float(lam))
    kinds = ((0, 0),) if lam == 1.0 else ((0, 0), (0, 1), (1, 1))
    kw = dict(grid_spacing=grid_spacing, stresslets=True, tol=1e-8, planner="FFTW_ESTIMATE")
    c = np.full(3, 0.5 * box)
    ng = len(gaps)
    out = {"pair_fcm": np.zeros((len(kinds), ng)), "pair_tangential_fcm": np.zeros((len(kinds), ng, 4, 4)),
           "wall_fcm": np.zeros((len(radii), ng)), "wall_tangential_fcm": np.zeros((len(radii), ng, 2, 2)),
           "wall_parallel_fcm": np.zeros((len(radii), ng))}
    for kind, (s, t) in enumerate(kinds):
        a1, a2 = radii[s], radii[t]
        abar = 0.5 * (a1 + a2)
        mob = FCMMobility(Box(box, box, box, walls=False), [a1, a2], **kw)
        for k, g in enumerate(gaps):
            h = g * abar
            x = np.array([c - [a1 + 0.5 * h, 0, 0], c + [a2 + 0.5 * h, 0, 0]])
            res = mob.solve(x, np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
            out["pair_fcm"][kind, k] = 2.0 / (6 * np.pi * abar * (res.velocities[0, 0] - res.velocities[1, 0]))
            out["pair_tangential_fcm"][kind, k] = pair_tangential_resistance(mob, x, (0.0, 1.0, 0.0))
    for s, a in enumerate(radii):
        mob = FCMMobility(Box(box, height, box, walls=True), [a], **kw)
        for k, g in enumerate(gaps):
            x = np.array([[0.5 * box, a * (1.0 + g), 0.5 * box]])
            res = mob.solve(x, np.array([[0.0, -1.0, 0.0]]))
            out["wall_fcm"][s, k] = 1.0 / (6 * np.pi * a * -res.velocities[0, 1])
            r = wall_tangential_resistance(mob, x) / a
            out["wall_tangential_fcm"][s, k] = r
            out["wall_parallel_fcm"][s, k] = r[0, 0] / (6 * np.pi)
    return out


def exact_table_data(gaps, lam=1.0):
    """The exact resistances of ``fcm_table_data``'s pair kinds at ``gaps``: pair_exact (K, G)
    (bispherical), pair_tangential_exact (K, G, 4, 4) (twin multipoles), wall_exact (G,) (Brenner)."""
    radii = (1.0,) if lam == 1.0 else (1.0, float(lam))
    kinds = ((0, 0),) if lam == 1.0 else ((0, 0), (0, 1), (1, 1))
    pair = np.array([[pair_relative_exact(radii[s], radii[t], g * 0.5 * (radii[s] + radii[t])) for g in gaps]
                     for s, t in kinds])
    tang = np.array([[pair_tangential_exact(radii[s], radii[t], g * 0.5 * (radii[s] + radii[t])) for g in gaps]
                     for s, t in kinds])
    return {"pair_exact": pair, "pair_tangential_exact": tang, "wall_exact": wall_normal_exact(gaps)}


def cache_dir() -> Path:
    import os

    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "suspflow" / "lubrication"


def _packaged(lam, grid_spacing):
    return abs(lam - 1.0) < 1e-9 and abs(grid_spacing - 1.0 / 3.0) < 1e-9


def table_name(lam, grid_spacing):
    """File name of the table for a_S / a_L = ``lam`` (1: one size) on a grid of ``grid_spacing`` a_L."""
    if _packaged(lam, grid_spacing):
        return TABLE.name
    return f"lubrication_fcm_lam{lam:.4f}_dx{grid_spacing:.4f}.npz"


#: Most bytes a table's arrays may inflate to (a table is about 30 kB).
TABLE_MAX_BYTES = 64 << 20


def _remedy(path):
    path = Path(path)
    if path.parent == TABLE.parent:
        return ("restore it from the repository (git checkout particles/near_field/data) or make it again with "
                "`python -m particles.near_field.lubrication --make-table`" + ("" if path.name == TABLE.name else
                                                                     " and this table's --lam and --grid-spacing"))
    return "delete it and the next run that needs it makes it again"


def read_table(path):
    """The arrays of the table file ``path`` (gaps in units of abar; K pair kinds, S species, G gaps),
    each checked for presence, numeric type, shape and finite values before use; format 1 tables
    (no ``version``) read as version 1. A file that is not such a table is a one-line ValueError naming
    it, what is wrong and how to have it made again."""
    import zipfile
    import zlib

    def bad(what):
        raise ValueError(f"lubrication: {path}: not a usable table ({what}); {_remedy(path)}")

    try:
        with zipfile.ZipFile(path) as zf:
            size = sum(i.file_size for i in zf.infolist())
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        bad(f"not an .npz archive: {exc}")
    if size > TABLE_MAX_BYTES:
        bad(f"its arrays would inflate to {size} bytes; allowed: at most {TABLE_MAX_BYTES}")
    out = {}
    try:
        with np.load(path, allow_pickle=False) as t:
            for name in t.files:
                out[name] = t[name]
    except ValueError as exc:
        bad("holds object arrays, which are not read" if "allow_pickle" in str(exc) else str(exc).splitlines()[0])
    except (OSError, EOFError, KeyError, MemoryError, zipfile.BadZipFile, zlib.error) as exc:
        bad(f"cannot be read: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
    version = out.get("version", np.array(1))
    if version.shape != () or version.dtype.kind not in "iu":
        bad(f"version has shape {list(version.shape)} and type {version.dtype}; allowed: an integer")
    out["version"] = version
    if int(version) < TABLE_VERSION:
        return out  # an older format, made again by Correction.for_radii
    radii = out.get("radii")
    n_sizes = radii.size if isinstance(radii, np.ndarray) and radii.ndim == 1 and radii.size in (1, 2) else 1
    G = out["gaps"].size if isinstance(out.get("gaps"), np.ndarray) and out["gaps"].ndim == 1 else 0
    K, S = (1, 1) if n_sizes == 1 else (3, 2)
    shapes = {"gaps": (G,), "lam": (), "grid_spacing": (), "radii": (n_sizes,), "pair_fcm": (K, G),
              "pair_exact": (K, G), "pair_tangential_fcm": (K, G, 4, 4), "pair_tangential_exact": (K, G, 4, 4),
              "wall_fcm": (S, G), "wall_exact": (G,), "wall_tangential_fcm": (S, G, 2, 2)}
    for name, shape in shapes.items():
        a = out.get(name)
        if a is None:
            bad(f"no array {name!r}; allowed: a table as `python -m particles.near_field.lubrication --make-table` writes it")
        if a.dtype.kind not in "fiu" or a.shape != shape:
            bad(f"{name} has shape {list(a.shape)} and type {a.dtype}; allowed: numbers of shape {list(shape)}")
        if not np.all(np.isfinite(a)):
            bad(f"{name} holds values that are not finite")
    gaps = out["gaps"]
    if G < 4 or gaps[0] <= 0 or np.any(np.diff(gaps) <= 0):
        bad("gaps are not at least 4 increasing positive values")
    if not (0 < float(out["lam"]) <= 1 and 0 < float(out["grid_spacing"]) <= 1):
        bad(f"lam = {float(out['lam']):g}, grid_spacing = {float(out['grid_spacing']):g}; allowed: both in (0, 1]")
    return out


def _table_matches(path, lam, grid_spacing):
    t = read_table(path)
    return int(t["version"]) >= TABLE_VERSION and \
        abs(float(t["lam"]) - lam) < 1e-6 and abs(float(t["grid_spacing"]) - grid_spacing) < 1e-6


def find_table(lam, grid_spacing):
    """Path of the current table for (lam, grid_spacing), packaged or cached; None if there is none
    (a cached table of an older format counts as none: it is made again)."""
    for d in (TABLE.parent, cache_dir()):
        path = d / table_name(lam, grid_spacing)
        if path.is_file() and _table_matches(path, lam, grid_spacing):
            return path
    return None


def make_command(lam, grid_spacing):
    return (f"python -m particles.near_field.lubrication --make-table --lam {lam:.6g} --grid-spacing {grid_spacing:.6g} "
            "--cache")


def make_table(lam=1.0, grid_spacing=1.0 / 3.0, directory=None, path=None):
    """Write the table (this FCM's and the exact resistances at TABLE_GAPS) for (lam, grid_spacing)
    to ``path``, else into ``directory`` (default: the cache directory; the committed tables in
    the package's data directory are rewritten only when named). Written whole or not at all."""
    gaps = TABLE_GAPS
    data = fcm_table_data(gaps, lam, grid_spacing)
    data.update(exact_table_data(gaps, lam))
    radii = (1.0,) if lam == 1.0 else (1.0, float(lam))
    path = Path(path) if path is not None else Path(directory or cache_dir()) / table_name(lam, grid_spacing)
    path.parent.mkdir(parents=True, exist_ok=True)
    nbytes = sum(np.asarray(v).nbytes for v in data.values()) + gaps.nbytes
    with atomic_path(path, size=nbytes) as tmp:
        np.savez(tmp, gaps=gaps, lam=float(lam), grid_spacing=float(grid_spacing), support=4.0,
                 radii=np.array(radii), version=TABLE_VERSION, **data)
    return path


class Correction:
    """Delta R(gap) of the pair and wall modes, from a committed (or cached) table.

    ``Correction()`` is the equal-sphere table (gaps in units of a, grid a/3);
    ``Correction.for_radii(radii, grid_spacing)`` picks the table of (a_S / a_L, grid_spacing / a_L).
    Pair methods take ``kind`` (0, 1, 2: PAIR_KINDS), wall methods ``species`` (0 large, 1 small);
    gaps scalars or arrays. The squeeze and normal modes are scalars (units 6 pi mu abar / 2 and
    6 pi mu a), the tangential modes 2 x 2 matrices: the pair's in the basis ``tangential_modes``
    (units mu abar), the wall's in ``wall_tangential_gcb``'s coordinates (units mu a).
    """

    def __init__(self, path=TABLE):
        from scipy.interpolate import CubicSpline

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the lubrication table is missing; make it with "
                                    "`python -m particles.near_field.lubrication --make-table`")
        t = read_table(path)
        if int(t["version"]) < TABLE_VERSION:
            raise ValueError(f"{path}: lubrication table of format {int(t['version'])}; "
                             f"allowed: format {TABLE_VERSION} (make it again with `python -m particles.near_field.lubrication "
                             "--make-table`)")
        gaps = t["gaps"]
        x = np.log(gaps)
        self.lam = float(t["lam"])
        self.grid_spacing = float(t["grid_spacing"])
        self.path = path
        radii = t["radii"]
        kinds = ((0, 0),) if radii.size == 1 else ((0, 0), (0, 1), (1, 1))
        self._pair = [CubicSpline(x, e - f) for e, f in zip(t["pair_exact"], t["pair_fcm"])]
        self._pair_fcm = [CubicSpline(x, f) for f in t["pair_fcm"]]
        self._wall = [CubicSpline(x, t["wall_exact"] - f) for f in t["wall_fcm"]]
        self._wall_fcm = [CubicSpline(x, f) for f in t["wall_fcm"]]
        q = tangential_modes(gaps)
        proj = lambda m: np.einsum("gki,gkl,glj->gij", q, m, q)  # noqa: E731
        self._tan, self._tan_fcm = [], []
        for (s, u), ex, fcm in zip(kinds, t["pair_tangential_exact"], t["pair_tangential_fcm"]):
            a1, a2 = radii[s], radii[u]
            abar = 0.5 * (a1 + a2)
            free = np.diag([6 * np.pi * a1 / abar, 6 * np.pi * a2 / abar, 8 * np.pi * (a1 / abar) ** 3,
                            8 * np.pi * (a2 / abar) ** 3])
            self._tan.append(CubicSpline(x, proj(ex - fcm)))
            self._tan_fcm.append(CubicSpline(x, proj(fcm - free[None])))
        self._wall_tan_fcm = [CubicSpline(x, f) for f in t["wall_tangential_fcm"]]

    @classmethod
    def for_radii(cls, radii, grid_spacing, make=True):
        """The correction of a suspension of these radii on a grid of ``grid_spacing`` (None: a/3 of the
        smallest): the table of (a_S / a_L, grid_spacing / a_L), packaged, cached, or (``make``) made
        now into the cache directory (10-60 s; a file lock keeps concurrent runs from making it twice).
        A one-line ValueError for more than two sizes, or a missing table with ``make=False``."""
        radii = np.asarray(radii, dtype=float)
        sizes = np.unique(np.round(radii / radii.max(), 9)) * radii.max() if radii.size else np.ones(1)
        if sizes.size > 2:
            raise ValueError(f"lubrication: {sizes.size} particle sizes; allowed: one or two sizes "
                             "(mono- or bidisperse)")
        if grid_spacing is None:
            grid_spacing = sizes[0] / 3.0
        lam, dx = float(sizes[0] / sizes[-1]), float(grid_spacing / sizes[-1])
        if sizes.size == 1:
            lam = 1.0
        path = find_table(lam, dx)
        if path is None and make:
            from ..fcm.planning import file_lock

            target = cache_dir() / table_name(lam, dx)
            with file_lock(target):
                path = find_table(lam, dx)
                if path is None:
                    print(f"lubrication: making the FCM table for radius ratio {lam:.4g}, grid {dx:.4g} a_L "
                          f"into {target.parent}", file=sys.stderr, flush=True)
                    path = make_table(lam, dx, target.parent)
        if path is None:
            raise ValueError(f"lubrication: no table for radius ratio {lam:.4g} on a grid of {dx:.4g} a_L; make it "
                             f"with `{make_command(lam, dx)}`, or leave out 'lubrication'")
        return cls(path)

    @staticmethod
    def _taper(g):
        s = np.clip((GAP_CUT - g) / (GAP_CUT - GAP_TAPER), 0.0, 1.0)
        return s * s * (3.0 - 2.0 * s)

    @staticmethod
    def _by(splines, which, fn, g, tail=()):
        g = np.asarray(g, dtype=float)
        which = np.broadcast_to(np.asarray(which), g.shape)
        out = np.zeros(g.shape + tail)
        for k, spline in enumerate(splines):
            m = which == k
            if np.any(m):
                out[m] = fn(spline, g[m])
        return out if g.ndim or tail else float(out)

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

    def pair_tangential(self, gap, kind=0):
        """Exact minus FCM for the relative tangential modes (..., 2, 2), its positive semi-definite
        part, tapered like the squeeze mode; zero from GAP_CUT on."""
        g = np.maximum(np.asarray(gap, dtype=float), GAP_MIN)
        val = self._by(self._tan, kind, lambda sp, x: _psd(sp(np.log(np.minimum(x, GAP_CUT))))
                       * self._taper(x)[:, None, None], np.atleast_1d(g), (2, 2))
        val[np.atleast_1d(g) >= GAP_CUT] = 0.0
        return val if g.ndim else val[0]

    def pair_tangential_fcm(self, gap, kind=0):
        """FCM's own relative tangential resistance above free draining (PSD part; preconditioner)."""
        g = np.atleast_1d(np.clip(np.asarray(gap, dtype=float), GAP_MIN, GAP_CUT))
        return self._by(self._tan_fcm, kind, lambda sp, x: _psd(sp(np.log(x))), g, (2, 2))

    def wall_tangential(self, gap, species=0):
        """Goldman-Cox-Brenner minus FCM for translation parallel to a wall and rotation (..., 2, 2), its
        positive semi-definite part below TANGENTIAL_CUT (it vanishes before: FCM is the better of the
        two from gaps of about 0.2 a on), zero above."""
        g = np.atleast_1d(np.maximum(np.asarray(gap, dtype=float), GAP_MIN))
        gl = np.minimum(g, TANGENTIAL_CUT)
        val = self._by(self._wall_tan_fcm, species, lambda sp, x: _psd(wall_tangential_gcb(x) - sp(np.log(x))),
                       gl, (2, 2))
        val[g >= TANGENTIAL_CUT] = 0.0
        return val if np.ndim(gap) else val[0]

    def wall_tangential_fcm(self, gap, species=0):
        """FCM's own wall block above free draining (PSD part; preconditioner), zero from GAP_CUT on."""
        g = np.atleast_1d(np.maximum(np.asarray(gap, dtype=float), GAP_MIN))
        free = np.diag([6 * np.pi, 8 * np.pi])
        val = self._by(self._wall_tan_fcm, species, lambda sp, x: _psd(sp(np.log(np.minimum(x, GAP_CUT))) - free),
                       g, (2, 2))
        val[g >= GAP_CUT] = 0.0
        return val


# ------------------------------------------------------------------------- the resistance operator
def preconditioner_kind(kind):
    """The coupled solve's preconditioner name (one of PRECONDITIONERS; True and False mean
    "chebyshev" and "none"), or a one-line ValueError naming what is allowed."""
    if kind is True or kind is False:
        return PRECONDITIONERS[0] if kind else "none"
    if kind not in PRECONDITIONERS:
        raise ValueError(f"lubrication_preconditioner {kind!r} is not known; allowed: "
                         f"{', '.join(PRECONDITIONERS)} (or True, False)")
    return kind


def chebyshev_degree(kappa, accuracy=PRECONDITION_ACCURACY):
    """Smallest degree k of the Chebyshev iteration whose A-norm error bound
    2 c^k / (1 + c^2k), c = (sqrt(kappa) - 1) / (sqrt(kappa) + 1), is at most ``accuracy`` for a
    symmetric positive definite matrix of condition number at most ``kappa``."""
    if not kappa > 1.0 + 1e-12:
        return 1
    c = (math.sqrt(kappa) - 1.0) / (math.sqrt(kappa) + 1.0)
    k = 1
    while 2.0 * c ** k / (1.0 + c ** (2 * k)) > accuracy:
        k += 1
    return k


def chebyshev_solve(matvec, b, lo, hi, degree):
    """x = p(A) b ~ A^-1 b by ``degree`` steps of the Chebyshev iteration on [lo, hi] from x = 0
    (Saad 2003, Alg. 12.1): a fixed polynomial in A, so a fixed linear map (as right preconditioning
    of GMRES needs), symmetric when A is. Only ``matvec``, additions and scalings: ``b`` may be a
    NumPy array or a torch tensor (on any device). Eigenvalues in (0, lo) converge more slowly but
    never diverge; hi must bound the spectrum from above."""
    if not hi - lo > 1e-12 * hi:
        return b / hi
    theta, delta = 0.5 * (hi + lo), 0.5 * (hi - lo)
    sigma = theta / delta
    rho = 1.0 / sigma
    x = b / theta
    if degree < 2:
        return x
    r = b - matvec(x)
    step = x
    for i in range(degree - 1):
        rho_next = 1.0 / (2.0 * sigma - rho)
        step = (rho_next * rho) * step + (2.0 * rho_next / delta) * r
        rho = rho_next
        x = x + step
        if i < degree - 2:                  # the last residual is not needed: degree - 1 products
            r = r - matvec(step)
    return x


def species_of(radii, correction):
    """(largest radius, species (N,): 0 large, 1 small) of these radii, or a one-line ValueError
    where they are unequal and ``correction`` is the equal-sphere table."""
    a_max = float(radii.max()) if radii.size else 1.0
    species = (radii < a_max * (1 - 1e-9)).astype(np.int64)
    if species.any() and correction.lam == 1.0:
        raise ValueError("lubrication: unequal radii need the bidisperse table (Correction.for_radii); "
                         "allowed: a Correction made for these radii")
    return a_max, species


def candidate_pairs(positions, a_max, lengths, walls):
    """The pairs (P, 2) of centres closer than (2 + GAP_CUT) a_max (minimum image along the periodic
    axes: x and z, and y without walls), sorted by (i, j) with i < j: a k-d tree query (27 ms at
    N = 6875 from a dense start), which both the host and the device operator start from."""
    from scipy.spatial import cKDTree

    pos = np.asarray(positions, dtype=float)
    lengths = np.asarray(lengths, dtype=float)
    periodic = Box.from_lengths(lengths, walls).periodic
    box = np.where(periodic, lengths, 10.0 * lengths.max() + 10.0)
    tree = cKDTree(np.where(periodic, pos % np.where(periodic, lengths, np.inf), pos), boxsize=box)
    pairs = tree.query_pairs((2.0 + GAP_CUT) * a_max, output_type="ndarray").astype(np.int64).reshape(-1, 2)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def multigrid_preconditioner(model, full):
    """y -> d * (PRECONDITION_CYCLES V-cycles on A = D full D)(d * model y), d = diag(full)^-1/2:
    smoothed-aggregation algebraic multigrid (pyamg, Gauss-Seidel smoothing) of scipy sparse
    matrices R~ (``model``) and R~ + R_lub (``full``), on flat (6N,) NumPy vectors (host only)."""
    import pyamg
    import scipy.sparse as sp

    model, full = model.tocsr(), full.tocsr()
    d = 1.0 / np.sqrt(full.diagonal())
    # 'local' (Gershgorin) weighting of the prolongation smoother: pyamg's default estimates a
    # spectral radius from a random vector, which would make runs differ in the last bits
    ml = pyamg.smoothed_aggregation_solver((sp.diags(d) @ full @ sp.diags(d)).tocsr(), symmetry="symmetric",
                                           smooth=("jacobi", {"weighting": "local"}), max_coarse=500)
    zero = np.zeros(full.shape[0])
    return lambda y: d * ml.solve(d * (model @ y), x0=zero, tol=1e-300, maxiter=PRECONDITION_CYCLES, cycle="V")


@nb.njit(cache=True)
def _add_tangential_blocks(out, d, n, length, mu, perm):
    """Dimensional resistance blocks of tangential matrices d (P, k, k) (k = 4 for a pair in
    x = (U1.t, U2.t, l W1.b, l W2.b), k = 2 for a wall in x = (U.t, l W.b)), with n (P, 3) from sphere 1
    to sphere 2 (or to the wall) and l = ``length`` (P,), added to ``out`` (P, k', k', 3, 3) at the slots
    ``perm`` (P, k): block (a, b) maps body slot b's vector (U or W) to slot a's force or torque, summed
    over the two directions t perpendicular to n: U-U P_perp, U-W -l [n]x, W-U l [n]x, W-W l^2 P_perp
    (times mu l d_ab)."""
    k = d.shape[1]
    prod = np.empty((2, 2, 3, 3))
    for p in range(d.shape[0]):
        l = length[p]
        for i in range(3):
            for j in range(3):
                perp = (1.0 if i == j else 0.0) - n[p, i] * n[p, j]
                prod[0, 0, i, j] = perp
                prod[1, 1, i, j] = (l ** 2) * perp
        # l [n]x
        c = np.zeros((3, 3))
        c[0, 1], c[0, 2] = -n[p, 2], n[p, 1]
        c[1, 0], c[1, 2] = n[p, 2], -n[p, 0]
        c[2, 0], c[2, 1] = -n[p, 1], n[p, 0]
        for i in range(3):
            for j in range(3):
                lc = l * c[i, j]
                prod[0, 1, i, j] = -lc
                prod[1, 0, i, j] = lc
        ml = mu * l
        for a in range(k):
            ka = 0 if a < k // 2 else 1
            for b in range(k):
                kb = 0 if b < k // 2 else 1
                f = ml * d[p, a, b]
                pa, pb = perm[p, a], perm[p, b]
                for i in range(3):
                    for j in range(3):
                        out[p, pa, pb, i, j] += f * prod[ka, kb, i, j]


@nb.njit(cache=True)
def _scatter_rows(out, slot, vals):
    """out[slot[e]] += vals[e] for every row e, in order."""
    for e in range(vals.shape[0]):
        r = slot[e]
        for c in range(vals.shape[1]):
            out[r, c] += vals[e, c]


class LubricationOperator:
    """The linear map (U, W) -> (F_lub, T_lub) of the pairs and walls within GAP_CUT at given positions
    (gaps in units of the pair's abar, or of the sphere's radius at a wall): the squeeze and wall-
    normal modes along the line of centres and the wall normal; the relative tangential modes of
    each pair (sliding and counter-rotation, no net force or torque on the pair) and the
    translation-rotation block at a wall. Held as a sparse (6N, 6N) resistance ``matrix`` on
    x = (U.ravel(), W.ravel()); F_lub, T_lub = -matrix @ x."""

    def __init__(self, positions, radii, lengths, walls, mu=1.0, correction=None):
        radii = np.asarray(radii, dtype=float)
        self.mu = float(mu)
        n = self.n = radii.size
        corr = correction or Correction()
        a_max, species = species_of(radii, corr)
        pos = np.asarray(positions, dtype=float)
        lengths = np.asarray(lengths, dtype=float)
        pairs = candidate_pairs(pos, a_max, lengths, walls)
        d = Box.from_lengths(lengths, walls).minimum_image(pos[pairs[:, 0]] - pos[pairs[:, 1]], copy=False)
        r = np.linalg.norm(d, axis=1)
        ai, aj = radii[pairs[:, 0]], radii[pairs[:, 1]]
        abar = 0.5 * (ai + aj)
        gap = (r - ai - aj) / abar
        kinds = species[pairs[:, 0]] + species[pairs[:, 1]]
        keep = gap < GAP_CUT
        pairs, d, r, ai, aj, abar, gap, kinds = (v[keep] for v in (pairs, d, r, ai, aj, abar, gap, kinds))
        self.pairs, self.dpair, self.gaps, self.radii = pairs, d, gap, radii
        self.nvec = d / r[:, None] if len(r) else d
        self.cpair = 6 * np.pi * self.mu * abar * 0.5 * corr.pair(gap, kinds)
        # the table's sphere 1 is the large one: n from sphere 1 to sphere 2
        swap = species[pairs[:, 0]] > species[pairs[:, 1]]          # i small, j large: sphere 1 is j
        n12 = np.where(swap[:, None], self.nvec, -self.nvec)
        self._pair_data = (corr, abar, ai, aj, gap, kinds, swap, n12)
        blocks = self._pair_blocks(False)
        self.pair_blocks = blocks
        # the spheres within GAP_CUT of a wall, and their blocks: lower, upper wall; slots (U, W)
        if walls and n:
            dist = np.stack([pos[:, 1], lengths[1] - pos[:, 1]])
            self.wall_idx = np.flatnonzero((dist / radii - 1.0).min(axis=0) < GAP_CUT)
        else:
            self.wall_idx = np.zeros(0, dtype=np.int64)
        m = len(self.wall_idx)
        self.dwall = np.zeros((2, m))
        if m:
            self.dwall[:] = dist[:, self.wall_idx]
        self._wall_data = (corr, species)
        self.wall_blocks = self._wall_blocks(False)
        self._has_walls = bool(np.any(self.wall_blocks))
        self._pattern_cache = None
        self.matrix = self._assemble(blocks, self.wall_blocks)
        self._active = bool(np.any(self.matrix.data))
        # FCM's own near-field blocks, made when a preconditioner first asks (a coupled solve that keeps
        # its start needs none): the model R~ of near_field
        self._model_blocks = lambda: (self._pair_blocks(True), self._wall_blocks(True))

    def _pair_blocks(self, fcm):
        """(P, 4, 4, 3, 3) blocks, slots (U_i, U_j, W_i, W_j): the lubrication's, or (fcm) FCM's own
        resistance above free draining in the same modes (the preconditioner's model)."""
        corr, abar, ai, aj, gap, kinds, swap, n12 = self._pair_data
        npair = len(gap)
        out = np.zeros((npair, 4, 4, 3, 3))
        if not npair:
            return out
        nn = np.einsum("pi,pj->pij", self.nvec, self.nvec)
        if fcm:
            c = 6 * np.pi * self.mu * abar * 0.5 * corr.pair_fcm(gap, kinds)
            c = np.maximum(c - 6 * np.pi * self.mu / (1.0 / ai + 1.0 / aj), 0.0)   # above free draining
        else:
            c = self.cpair
        for a_, b_, sign in ((0, 0, 1.0), (1, 1, 1.0), (0, 1, -1.0), (1, 0, -1.0)):
            out[:, a_, b_] = sign * c[:, None, None] * nn
        q = tangential_modes(gap)
        perm = np.where(swap[:, None], np.array([[1, 0, 3, 2]]), np.array([[0, 1, 2, 3]]))
        core = corr.pair_tangential_fcm(gap, kinds) if fcm else corr.pair_tangential(gap, kinds)
        # (1, 2) slots -> (i, j) slots
        _add_tangential_blocks(out, np.ascontiguousarray(np.einsum("pki,pij,plj->pkl", q, core, q)),
                               np.ascontiguousarray(n12), np.ascontiguousarray(abar), self.mu, perm)
        return out

    def _wall_blocks(self, fcm):
        """(2, M, 2, 2, 3, 3) blocks of the spheres ``wall_idx`` at the lower and upper wall, slots (U, W):
        the lubrication's, or (fcm) FCM's own resistance above free draining (the preconditioner's)."""
        corr, species = self._wall_data
        m = len(self.wall_idx)
        out = np.zeros((2, m, 2, 2, 3, 3))
        if not m:
            return out
        a, sp_ = self.radii[self.wall_idx], species[self.wall_idx]
        drag = 6 * np.pi * self.mu * a
        ey = np.zeros((m, 3))
        ey[:, 1] = 1.0
        eyy = np.einsum("pi,pj->pij", ey, ey)
        for side, sign in ((0, -1.0), (1, 1.0)):               # n towards the wall: -e_y below, +e_y above
            g = self.dwall[side] / a - 1.0
            if fcm:
                normal = np.where(g < GAP_CUT, np.maximum(corr.wall_fcm(g, sp_) - 1.0, 0.0), 0.0)
                tangential = corr.wall_tangential_fcm(g, sp_)
            else:
                normal, tangential = corr.wall(g, sp_), corr.wall_tangential(g, sp_)
            out[side, :, 0, 0] = (drag * normal)[:, None, None] * eyy
            _add_tangential_blocks(out[side], np.ascontiguousarray(tangential), sign * ey, a, self.mu,
                                   np.zeros((m, 2), dtype=np.int64) + np.arange(2))
        return out

    def _pattern(self):
        """The 3 x 3 block structure shared by R_lub, R~ and R~ + R_lub (block rows and columns
        0..N-1 for U, N..2N-1 for W): the blocks of every pair (16) and wall sphere (4) and every
        diagonal block, sorted by (row, column); made once per operator. Returns (order, starts,
        indptr, indices, slot): entries in the order pair blocks, wall blocks, diagonal blocks sorted by
        ``order`` and summed over the runs beginning at ``starts`` give the BSR data; ``slot``: the
        stored block each entry adds to."""
        if self._pattern_cache is None:
            n, nb_ = self.n, 2 * self.n
            i, j = self.pairs[:, 0], self.pairs[:, 1]
            base = np.stack([i, j, n + i, n + j], axis=1)                                 # (P, 4)
            wall = np.stack([self.wall_idx, n + self.wall_idx], axis=1)                  # (M, 2)
            rows = np.concatenate([np.repeat(base, 4, axis=1).ravel(), np.repeat(wall, 2, axis=1).ravel(),
                                   np.arange(nb_)])
            cols = np.concatenate([np.tile(base, (1, 4)).ravel(), np.tile(wall, (1, 2)).ravel(), np.arange(nb_)])
            key = rows.astype(np.int64) * nb_ + cols
            order = np.argsort(key, kind="stable")
            ks = key[order]
            starts = np.flatnonzero(np.concatenate([[True], ks[1:] != ks[:-1]]))
            uniq = ks[starts]
            indptr = np.searchsorted(uniq // nb_, np.arange(nb_ + 1)).astype(np.int64)
            # the stored block of each entry
            slot = np.empty(len(key), dtype=np.int64)
            slot[order] = np.cumsum(np.concatenate([[True], ks[1:] != ks[:-1]])) - 1 if len(key) else 0
            self._pattern_cache = (order, starts, indptr, (uniq % nb_).astype(np.int64), slot)
        return self._pattern_cache

    def _assemble(self, pair_blocks, wall_blocks, diagonal=None):
        """Sparse (6N, 6N) BSR matrix (3 x 3 blocks) of pair blocks (P, 4, 4, 3, 3) of the
        operator's pairs, wall blocks (2, M, 2, 2, 3, 3) of the spheres ``wall_idx`` and, if given,
        the diagonal (6N,) added to it."""
        import scipy.sparse as sp

        n = self.n
        order, starts, indptr, indices, slot = self._pattern()
        diag = np.zeros((2 * n, 3, 3))
        if diagonal is not None:
            diag[:, np.arange(3), np.arange(3)] = np.asarray(diagonal).reshape(2 * n, 3)
        data = np.zeros((len(indices), 9))
        # entries in the pattern's order: pair blocks, wall blocks, diagonal blocks, each added to its block
        # in that order (the sums of np.add.reduceat over the sorted entries, bit for bit)
        start = 0
        for vals in (pair_blocks.reshape(-1, 9), wall_blocks.sum(axis=0).reshape(-1, 9), diag.reshape(-1, 9)):
            _scatter_rows(data, slot[start:start + len(vals)], np.ascontiguousarray(vals))
            start += len(vals)
        return sp.bsr_matrix((data.reshape(-1, 3, 3), indices, indptr), shape=(6 * n, 6 * n))

    def _free_draining(self):
        a = self.radii
        return np.concatenate([np.repeat(6 * np.pi * self.mu * a, 3), np.repeat(8 * np.pi * self.mu * a ** 3, 3)])

    def near_field(self):
        """(R~, R~ + R_lub, free) as scipy sparse (BSR) matrices and the free-draining diagonal:
        R~ the sparse near-field model of the FCM resistance (free draining 6 pi mu a and
        8 pi mu a^3, plus, for each lubricated pair and wall, FCM's own resistance above free
        draining from the table: squeeze, wall normal, relative tangential modes, wall tangential
        block). All three share one block pattern."""
        import scipy.sparse as sp

        free = self._free_draining()
        model = self._assemble(*self._model_blocks(), free)
        full = sp.bsr_matrix((model.data + self.matrix.data, model.indices, model.indptr), shape=model.shape)
        return model, full, free

    def chebyshev_parts(self, accuracy=PRECONDITION_ACCURACY):
        """What the Chebyshev preconditioner needs, for either array kind: (R~ (BSR), d, A (BSR), lo,
        hi, degree) with d = diag(R~ + R_lub)^-1/2 and A = D (R~ + R_lub) D, whose spectrum lies in
        [lo, hi]: hi is Gershgorin's bound (largest absolute row sum), lo = min_i free_i d_i^2 (R~ +
        R_lub is free draining plus positive semi-definite blocks, so x^T A x >= lo |x|^2). The degree
        makes the polynomial's A-norm error at most ``accuracy`` at condition number hi / lo."""
        import scipy.sparse as sp

        model, full, free = self.near_field()
        indptr, indices = self._pattern()[2:4]
        nb_ = 2 * self.n
        rows = np.repeat(np.arange(nb_), np.diff(indptr))
        diag = full.data[indices == rows][:, np.arange(3), np.arange(3)].ravel()     # every diagonal block is stored
        d = 1.0 / np.sqrt(diag)
        db = d.reshape(nb_, 3)
        data = full.data * db[rows][:, :, None] * db[indices][:, None, :]
        scaled = sp.bsr_matrix((data, indices, indptr), shape=full.shape)
        row_sums = np.add.reduceat(np.abs(data).sum(axis=2), indptr[:-1], axis=0) if len(data) else np.zeros((1, 3))
        hi = float(row_sums.max())
        lo = float((free / diag).min())
        return model, d, scaled, lo, hi, chebyshev_degree(hi / lo, accuracy)

    def preconditioner(self, kind="chebyshev"):
        """P = (R~ + R_lub)^-1 R~ for the coupled solve (I - M L) x = M f (right-preconditioned),
        x = (U, W): R~ the near-field model of the FCM resistance (:meth:`near_field`), R_lub the
        lubrication resistance. Where M is close to R~^-1 on the close pairs, (I - M L) P is close
        to the identity. Both inverses are fixed linear maps, as GMRES needs, on the diagonally
        scaled A = D (R~ + R_lub) D:

        - "chebyshev" (default): the Chebyshev polynomial of :meth:`chebyshev_parts` (sparse
          products only, no set-up beyond one pass over the matrix, the same on a GPU);
        - "multigrid": PRECONDITION_CYCLES V-cycles of smoothed-aggregation algebraic multigrid
          (pyamg, Gauss-Seidel smoothing; host only);
        - "none": P = I.

        (A sparse LU of the same matrix fills in: 98 s at N = 6875 from a dense start.) Returns a
        callable y -> P y on flat (6N,) NumPy vectors."""
        kind = preconditioner_kind(kind)
        if kind == "none":
            return lambda y: y
        if kind == "chebyshev":
            model, d, scaled, lo, hi, degree = self.chebyshev_parts()
            return lambda y: d * chebyshev_solve(scaled.dot, d * (model @ y), lo, hi, degree)
        return multigrid_preconditioner(*self.near_field()[:2])

    @property
    def active(self):
        return self._active

    def _split(self, velocities, rotations):
        u = np.asarray(velocities, dtype=float).reshape(self.n, 3)
        w = np.zeros((self.n, 3)) if rotations is None else np.asarray(rotations, dtype=float).reshape(self.n, 3)
        return u, w

    def apply(self, velocities, rotations=None):
        """(F_lub, T_lub), each (N, 3), for particle velocities and rotation rates (N, 3)."""
        u, w = self._split(velocities, rotations)
        ft = -(self.matrix @ np.concatenate([u.ravel(), w.ravel()]))
        return ft[: 3 * self.n].reshape(self.n, 3), ft[3 * self.n:].reshape(self.n, 3)

    def forces(self, velocities, rotations=None):
        """F_lub (N, 3) for particle velocities and rotation rates (N, 3; None: zero)."""
        return self.apply(velocities, rotations)[0]

    def stresslets(self, velocities, rotations=None):
        """The lubrication stress (N, 3, 3) of these velocities and rotation rates, in the contact
        stress's convention: -1/2 d (x) F_i on both spheres of a pair (d = x_i - x_j, F_i the pair's
        force on i; F_j = -F_i), -d (x) F for a wall (d from the wall to the centre)."""
        u, w = self._split(velocities, rotations)
        s = np.zeros((self.n, 3, 3))
        if len(self.pairs):
            i, j = self.pairs[:, 0], self.pairs[:, 1]
            v = np.stack([u[i], u[j], w[i], w[j]], axis=1)                              # (P, 4, 3)
            fi = -np.einsum("pbkm,pbm->pk", self.pair_blocks[:, 0], v)
            sp = -0.5 * np.einsum("pm,pk->pmk", self.dpair, fi)
            np.add.at(s, i, sp)
            np.add.at(s, j, sp)
        if self._has_walls:
            k = self.wall_idx
            v = np.stack([u[k], w[k]], axis=1)
            f_lo, f_hi = (-np.einsum("pbkm,pbm->pk", self.wall_blocks[side, :, 0], v) for side in range(2))
            # the wall's force on i, times its distance from that wall, signed like the contact's
            s[k, 1, :] -= self.dwall[0][:, None] * f_lo - self.dwall[1][:, None] * f_hi
        return s


def main(argv=None):
    """``python -m particles.near_field.lubrication --make-table [--lam L] [--grid-spacing DX] [-o FILE]``."""
    import argparse

    prog = "python -m particles.near_field.lubrication"
    ap = argparse.ArgumentParser(prog=prog, description="make the FCM lubrication table for a size ratio and grid "
                                 f"spacing, into the cache directory ({cache_dir()}) or the file -o names; the "
                                 "committed tables (particles/near_field/data/) are rewritten only when -o names them")
    ap.add_argument("--make-table", action="store_true", help="compute and write the table")
    ap.add_argument("--lam", type=float, default=1.0, help="a_S / a_L (0 < lam <= 1; 1: one size)")
    ap.add_argument("--grid-spacing", type=float, default=1.0 / 3.0, help="FCM grid spacing in a_L")
    ap.add_argument("-o", "--output", help="table file (.npz) to write (default: the cache directory); "
                    f"-o {TABLE.relative_to(TABLE.parents[2])} rewrites the committed equal-sphere table")
    ap.add_argument("--cache", action="store_true", help="write into the cache directory (the default)")
    args = ap.parse_args(argv)

    def fail(msg):
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2

    if not args.make_table:
        ap.print_help()
        return 0
    if not 0.0 < args.lam <= 1.0 or not 0.0 < args.grid_spacing <= 1.0:
        return fail(f"--lam {args.lam:g} --grid-spacing {args.grid_spacing:g}: allowed 0 < lam <= 1 and "
                    "0 < grid spacing <= 1")
    out = None
    if args.output is not None:
        out = Path(args.output)
        if args.cache:
            return fail(f"-o {out} with --cache: allowed: one of the two")
        if out.suffix != ".npz":
            return fail(f"-o {out}: allowed: a file name ending in .npz")
        if not out.parent.is_dir():
            return fail(f"-o {out}: the folder {out.parent} does not exist; allowed: a file in an existing folder")
        if out.is_dir():
            return fail(f"-o {out}: is a folder; allowed: a file name ending in .npz")
    path = make_table(args.lam, args.grid_spacing, path=out)
    t = np.load(path)
    kinds = PAIR_KINDS if args.lam < 1.0 else ("pair",)
    q = tangential_modes(t["gaps"])
    for k, g in enumerate(t["gaps"]):
        line = [f"{name} squeeze FCM {t['pair_fcm'][i, k]:.4f} exact {t['pair_exact'][i, k]:.4f}, sliding FCM "
                f"{q[k, :, 1] @ t['pair_tangential_fcm'][i, k] @ q[k, :, 1]:.4f} exact "
                f"{q[k, :, 1] @ t['pair_tangential_exact'][i, k] @ q[k, :, 1]:.4f}" for i, name in enumerate(kinds)]
        line.append(f"wall FCM {t['wall_fcm'][0, k]:.4f} exact {t['wall_exact'][k]:.4f}, parallel FCM "
                    f"{t['wall_parallel_fcm'][0, k]:.4f} GCB {float(wall_parallel_gcb(g)):.4f}")
        print(f"gap {g:.4g}: " + "; ".join(line))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
