"""Two-sphere resistance functions (particles.near_field.twosphere, Jeffrey & Onishi 1984) against independent
references: the bispherical solution for X^A, the Rotne-Prager-Yamakawa far field, the reciprocal
theorem, JO's lubrication forms, the wall limit (Brenner; Goldman-Cox-Brenner) and exact contact
values (Jeffery's X^C, Stimson-Jeffery, JO's tables). All in JO's normalisation; xi, gaps in units
of the mean radius abar unless said otherwise."""

import time

import numpy as np
import pytest
from scipy.special import zeta

from particles.near_field import twosphere as ts
from particles.near_field.lubrication import pair_resistance_exact, wall_normal_exact

GAPS = [1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0]
I3 = np.eye(3)
D = np.array([1.0, 0.0, 0.0])                     # sphere 2 sits at +r e_x in pair_resistance
EPS_D = np.array([[0.0, D[2], -D[1]], [-D[2], 0.0, D[0]], [D[1], -D[0], 0.0]])   # eps_ijk d_k


def pair(lam, gap):
    """pair_resistance for a1 = 1, a2 = lam at gap ``gap`` abar."""
    return ts.pair_resistance(1.0, lam, gap * (1 + lam) / 2)


# ------------------------------------------------------------------------- 1. X^A: bispherical
@pytest.mark.parametrize("lam", [1.0, 0.6, 1 / 0.6, 0.3])
def test_xa_against_the_bispherical_solution(lam):
    """pair_resistance_exact's F = R V has forces and velocities along the line of centres; flipping
    that axis flips both, so its R is the along-line block of ours whichever sphere is on its positive
    side: R11 = 6 pi a1 X11A, R12 = 3 pi (a1 + a2) X12A, R21 = ... X21A = X12A(1/lam), R22 = 6 pi a2 X11A(1/lam).
    Measured: <= 4e-8 relative (1e-9 at 1e-4 abar, 1e-8 to 4e-8 at 1e-2, round-off from 0.1 on)."""
    a1, a2 = 1.0, lam
    ab = (a1 + a2) / 2
    for gap in GAPS:
        exact = pair_resistance_exact(a1, a2, gap * ab)
        r = pair(lam, gap)
        ours = r[np.ix_([0, 3], [0, 3])]
        assert np.allclose(ours, exact, rtol=1e-7, atol=0), (gap, ours, exact)
        f = ts.resistance_scalars(lam, 2 + gap)
        assert f["X11A"] == pytest.approx(exact[0, 0] / (6 * np.pi * a1), rel=1e-7)
        assert f["X12A"] == pytest.approx(exact[0, 1] / (3 * np.pi * (a1 + a2)), rel=1e-7)


# ------------------------------------------------------------------------- 2. reciprocity
def direct_resistance(lam, gap):
    """R assembled column by column from the solves at lam alone (no lam -> 1/lam relations): the forces
    due to rotations from their own solves (the '~' functions), not as B^T; a1 = 1, a2 = lam."""
    a = {1: 1.0, 2: lam}
    b = 1.0 + lam
    f = {k: float(v(np.array([gap]))[0]) for k, v in ts._functions(lam, ts.TERMS).items()}
    dd = np.outer(D, D)
    ca = lambda i, j: 6 * np.pi * a[i] if i == j else 3 * np.pi * b
    cb = lambda i, j: 4 * np.pi * a[i] ** 2 if i == j else np.pi * b ** 2
    cc = lambda i, j: 8 * np.pi * a[i] ** 3 if i == j else np.pi * b ** 3
    r = np.zeros((12, 12))
    for i in (1, 2):
        for j in (1, 2):
            ij = f"{i}{j}"
            fi, ti = slice(3 * i - 3, 3 * i), slice(3 * i + 3, 3 * i + 6)
            uj, wj = slice(3 * j - 3, 3 * j), slice(3 * j + 3, 3 * j + 6)
            r[fi, uj] = ca(i, j) * (f[f"X{ij}A"] * dd + f[f"Y{ij}A"] * (I3 - dd))
            r[ti, uj] = cb(i, j) * f[f"Y{ij}B"] * EPS_D
            r[fi, wj] = cb(j, i) * f[f"Y{j}{i}B~"] * EPS_D.T          # F_i from W_j = (B_ji)^T W_j
            r[ti, wj] = cc(i, j) * (f[f"X{ij}C"] * dd + f[f"Y{ij}C"] * (I3 - dd))
    return r


@pytest.mark.parametrize("lam", [1.0, 0.6])
def test_resistance_is_symmetric_and_positive_definite(lam):
    """Measured: R - R^T below 1e-15 of max|R| for pair_resistance and for the column-by-column R,
    whose 12 and 21 blocks, B and B~ come from independent solves; the two agree to 3e-12."""
    for gap in GAPS[1:]:
        r = pair(lam, gap)
        scale = np.abs(r).max()
        assert np.abs(r - r.T).max() <= 1e-12 * scale
        assert np.linalg.eigvalsh(r).min() > 0
        rd = direct_resistance(lam, gap)
        assert np.abs(rd - rd.T).max() <= 1e-12 * scale
        assert np.abs(rd - r).max() <= 1e-10 * scale


# ------------------------------------------------------------------------- 3. far field
def rpy_mobility(a1, a2, r):
    """Rotne-Prager-Yamakawa pair mobility, viscosity 1, sphere 2 at r D. Rotation-translation: the
    rotlet of a torque T at sphere 1 moves sphere 2 with T x (r D) / (8 pi r^3) = (eps.d) T / (8 pi r^2),
    and sphere 1 with -(eps.d) T2 / (8 pi r^2) for a torque T2 at sphere 2 (the other side)."""
    dd = np.outer(D, D)
    m = np.zeros((12, 12))
    m[0:3, 0:3], m[3:6, 3:6] = I3 / (6 * np.pi * a1), I3 / (6 * np.pi * a2)
    s2 = a1 ** 2 + a2 ** 2
    m[0:3, 3:6] = m[3:6, 0:3] = ((1 + s2 / (3 * r * r)) * I3 + (1 - s2 / (r * r)) * dd) / (8 * np.pi * r)
    m[6:9, 6:9], m[9:12, 9:12] = I3 / (8 * np.pi * a1 ** 3), I3 / (8 * np.pi * a2 ** 3)
    m[6:9, 9:12] = m[9:12, 6:9] = -(I3 - 3 * dd) / (16 * np.pi * r ** 3)
    m[3:6, 6:9] = EPS_D / (8 * np.pi * r * r)
    m[0:3, 9:12] = -EPS_D / (8 * np.pi * r * r)
    m[6:9, 3:6], m[9:12, 0:3] = m[3:6, 6:9].T, m[0:3, 9:12].T
    return m


BLOCKS = {  # name: (rows, cols, the power of abar/r by which the error relative to 1/(8 pi r^2) etc. falls)
    "tt11": (slice(0, 3), slice(0, 3), 4), "tt22": (slice(3, 6), slice(3, 6), 4),
    "tt12": (slice(0, 3), slice(3, 6), 6), "rt11": (slice(6, 9), slice(0, 3), 5),
    "rt12": (slice(6, 9), slice(3, 6), 8), "rt21": (slice(9, 12), slice(0, 3), 8),
    "rr11": (slice(6, 9), slice(6, 9), 6), "rr22": (slice(9, 12), slice(9, 12), 6),
    "rr12": (slice(6, 9), slice(9, 12), 6)}


@pytest.mark.parametrize("lam", [1.0, 0.6])
def test_far_field_mobility_is_rotne_prager_yamakawa(lam):
    """R^-1 against RPY at r = 20 and 40 abar. Errors, relative to the block's RPY size (the
    rotation-translation self block relative to the pair's 1/(8 pi r^2)), fall as (abar/r)^p with
    p = 4 (translation self: the first reflection RPY lacks), 6 (translation pair, rotations), 5
    (rotation-translation self), 8 (rotation-translation pair); measured at lam = 1:
    2.3e-5, 2.0e-7, 1.0e-6, 9.8e-11, 5.9e-8 ... at r = 20. The coupling's sign is physical: with it
    flipped, the error is 2 (relative)."""
    a1, a2 = 1.0, lam
    ab = (a1 + a2) / 2
    errors = {}
    for rr in (20.0, 40.0):
        r = rr * ab
        m = np.linalg.inv(ts.pair_resistance(a1, a2, r - a1 - a2))
        ref = rpy_mobility(a1, a2, r)
        coupling = 1 / (8 * np.pi * r * r)
        for name, (i, j, p) in BLOCKS.items():
            scale = coupling if name == "rt11" else np.abs(ref[i, j]).max()
            err = np.abs(m[i, j] - ref[i, j]).max() / scale
            assert err < 30 * (ab / r) ** p, (name, rr, err)
            errors.setdefault(name, []).append(err)
        flipped = ref.copy()
        flipped[3:6, 6:9], flipped[6:9, 3:6] = -ref[3:6, 6:9], -ref[6:9, 3:6]
        assert np.abs(m[3:6, 6:9] - flipped[3:6, 6:9]).max() / coupling > 1.9
    for name, (i, j, p) in BLOCKS.items():
        e20, e40 = errors[name]
        assert np.log2(e20 / e40) > p - 0.3, (name, e20, e40)


# ------------------------------------------------------------------------- 4. near contact
def jo_log_coefficients(lam):
    """JO's lubrication terms as the brief states them, Y12C corrected (see the module docstring): in
    C12 = pi mu (a1 + a2)^3 Y12C its log coefficient is 8/(1+l)^3 l^2/(10 (1+l)) = 4 l^2/(5 (1+l)^4)."""
    l, L = lam, 1 + lam
    return {"X11A": (2 * l ** 2 / L ** 3, l * (1 + 7 * l + l ** 2) / (5 * L ** 3)),
            "Y11A": (0.0, 4 * l * (2 + l + 2 * l ** 2) / (15 * L ** 3)),
            "Y11B": (0.0, -l * (4 + l) / (5 * L ** 2)),
            "Y11C": (0.0, 2 * l / (5 * L)),
            "Y12C": (0.0, 4 * l ** 2 / (5 * L ** 4))}


@pytest.mark.parametrize("lam", [1.0, 0.6, 0.3])
def test_log_coefficients_measured_from_the_values(lam):
    """g1 / xi + g2 ln(1/xi) + c + c' xi fitted to the values at xi = 1e-4, 2e-4, 5e-4, 1e-3, less
    JO's g3 xi ln(1/xi): g1 as JO's to 1e-11 absolute, g2 to 1.3e-6 relative (measured). The values
    carry these terms by construction; the next test shows that they are the series' own."""
    xi = np.array([1e-4, 2e-4, 5e-4, 1e-3])
    f = ts.resistance_scalars(lam, 2 + xi)
    for name, (g1, g2) in jo_log_coefficients(lam).items():
        parity, pref, g = ts.singular_part(name, lam)
        y = f[name] - pref * g[2] * xi * np.log(1 / xi)
        fit = np.linalg.solve(np.stack([1 / xi, np.log(1 / xi), np.ones(4), xi], 1), y)
        assert fit[0] == pytest.approx(g1, rel=1e-6, abs=1e-9), name
        assert fit[1] == pytest.approx(g2, rel=5e-6), name


@pytest.mark.parametrize("lam", [1.0, 0.6, 0.3, 1 / 0.6, 1 / 0.3])
def test_singular_terms_are_those_of_the_series(lam):
    """The raw series' coefficients a_k (k <= 300) against JO's singular forms: with g1, g2, g3
    removed the coefficients fall as k^-3 (max k^3 |r_k| over k in [150, 300] is 13-19; a g2 off by
    delta adds 2 delta k^2, a g3 off by delta adds 4 delta k), and g2 fitted to the coefficients
    (with g1 fixed) is within 2.1e-3 of JO's. The brief's Y12C log coefficient l^2/(10 (1+l)) taken
    in C12 = pi mu (a1+a2)^3 Y12C leaves k^3 |r_k| ~ 4000 at l = 0.6: it is (1+l)^3 Y12C / 8's."""
    n = ts.TERMS
    raw = ts._raw_series(lam, n)
    k = np.arange(n + 1)
    for name in ts.NAMES:
        parity, pref, g = ts.singular_part(name, lam)
        basis = ts._singular_coefficients(parity, n)
        window = (k % 2 == parity) & (k >= n // 2)
        rest = raw[name] - pref * (np.array(g) @ basis[:3])
        assert np.max(np.abs(rest[window]) * k[window] ** 3.0) < 30, name
        if g[1]:
            y = raw[name] / pref - g[0] * basis[0]
            g2 = np.linalg.lstsq(basis[1:3, window].T, y[window], rcond=None)[0][0]
            assert g2 == pytest.approx(g[1], rel=5e-3), name
    if lam == 0.6:
        parity, pref, g = ts.singular_part("Y12C", lam)
        basis = ts._singular_coefficients(parity, n)
        rest = raw["Y12C"] - np.array(g) @ basis[:3]          # without the 8/(1+l)^3
        window = (k % 2 == parity) & (k >= n // 2)
        assert np.max(np.abs(rest[window]) * k[window] ** 3.0) > 1000


@pytest.mark.parametrize("lam", [1.0, 0.6])
def test_converged_in_the_number_of_terms(lam):
    """300 against 450 terms: below 1e-5 absolute near contact (measured at most 4.7e-6, Y11C at
    xi = 1e-4; 8e-7 at 1e-2, 4e-13 at 0.1), to round-off where the power series alone is used
    (xi >= 0.3)."""
    xi = np.array([1e-4, 1e-3, 1e-2, 0.1, 0.3, 1.0, 10.0])
    a = ts.resistance_scalars(lam, 2 + xi)
    b = ts.resistance_scalars(lam, 2 + xi, terms=450)
    for name in ts.NAMES:
        assert np.allclose(a[name][:4], b[name][:4], rtol=1e-8, atol=1e-5), name
        assert np.allclose(a[name][4:], b[name][4:], rtol=1e-12, atol=1e-14), name


# ------------------------------------------------------------------------- 5. the wall limit
def test_small_sphere_next_to_a_large_one_approaches_the_wall():
    """Sphere 1 (radius a1) next to sphere 2 of radius lam a1, lam = 20 and 40; gap h = delta a1, so
    xi = 2 delta / (1 + lam). The finite size of sphere 2 changes the values by O(1/lam) (e.g. the
    log coefficient of Y11A is 0.473 at lam = 20, 8/15 at a wall), so the wall is reached by
    extrapolation in 1/lam: f_wall ~ 2 f(40) - f(20), whose error is O(ln(lam)/lam^2), ~ 0.5 %.
    X11A -> Brenner's exact wall resistance within 0.5 % (measured 0.27-0.32 %) at delta = 0.01-0.1,
    the error of f(lam) itself falling as 1/lam. Y11A, Y11C, Y11B: their contact constants in wall
    units, c(lam) + g2(lam) ln((1 + lam) / 2), extrapolate to 0.9545, 0.3732, 0.3847 (measured),
    against Goldman-Cox-Brenner's 0.9588, 0.3817 and 6 x 0.2526 / 4 = 0.3789 (the coupling, in
    JO's units 4 pi mu a^2; Y11B = -(1/5) ln(a/h) + 0.3789: T.b > 0 for a sliding sphere, b = n x t,
    n towards the wall, it is turned to roll): within 0.012 (the extrapolation's own uncertainty,
    from lam = 20/40/80, is ~0.002; GCB's constants are asymptotic-matching values of 1967). Their
    values at delta = 0.01 ... 0.1 are within 0.012 + delta ln(1/delta) of GCB's forms, whose
    neglected terms are O(delta ln delta)."""
    deltas = np.array([0.01, 0.02, 0.05, 0.1])
    big = np.log(1 / deltas)
    vals, consts = {}, {}
    for lam in (20.0, 40.0):
        vals[lam] = ts.resistance_scalars(lam, 2 + 2 * deltas / (1 + lam))
        c, g = ts.contact_constants(lam), ts._g(lam)
        consts[lam] = {n: c[n] + g[n][2][1] * np.log((1 + lam) / 2) for n in ("Y11A", "Y11C", "Y11B")}
    ext = {n: 2 * vals[40.0][n] - vals[20.0][n] for n in ts.NAMES}
    brenner = wall_normal_exact(deltas)
    assert np.allclose(ext["X11A"], brenner, rtol=5e-3, atol=0)
    e20, e40 = brenner - vals[20.0]["X11A"], brenner - vals[40.0]["X11A"]
    assert np.all(e20 > 0) and np.allclose(e20 / e40, 2.0, rtol=0.1)
    gcb = {"Y11A": (8 / 15, 0.9588), "Y11C": (2 / 5, 0.3817), "Y11B": (-1 / 5, 6 * 0.2526 / 4)}
    for name, (slope, const) in gcb.items():
        assert ts._g(1e6)[name][2][1] == pytest.approx(slope, rel=1e-5)
        assert 2 * consts[40.0][name] - consts[20.0][name] == pytest.approx(const, abs=0.012), name
        tol = 0.012 + deltas * big
        assert np.all(np.abs(ext[name] - (slope * big + const)) < tol), (name, ext[name], slope * big + const)
    assert np.all(ext["Y11B"] < 0) and np.all(vals[40.0]["Y11B"] < 0)


# ------------------------------------------------------------------------- 6. exact contact values
@pytest.mark.parametrize("lam", [1.0, 0.6, 0.3, 3.0])
def test_rotation_about_the_line_of_centres_at_contact(lam):
    """Jeffery (1915) / JO: X11C(contact) = l^3 zeta(3, l/(1+l)) / (1+l)^3 and X12C(contact) =
    -8/(1+l)^3 l^3 zeta(3) / (1+l)^3 (7 zeta(3)/8, -zeta(3)/8 at l = 1); measured within 8e-7."""
    c = ts.contact_constants(lam)
    L = 1 + lam
    assert c["X11C"] == pytest.approx(lam ** 3 * zeta(3, lam / L) / L ** 3, abs=2e-6)
    assert c["X12C"] == pytest.approx(-8 / L ** 3 * lam ** 3 * zeta(3, 1) / L ** 3, abs=2e-6)


def test_equal_spheres_near_contact_constants():
    """JO's tabulated constants for equal spheres (4 decimals), and Stimson & Jeffery's (1926) 0.645 for
    each of two touching spheres translating along their line of centres, X11A + X12A at contact."""
    c = ts.contact_constants(1.0)
    table = {"X11A": 0.9954, "X12A": -0.3502, "Y11A": 0.9983, "Y12A": -0.2737, "Y11C": 0.7028, "Y12C": -0.0274}
    for name, value in table.items():
        assert c[name] == pytest.approx(value, abs=6e-5), name
    assert c["X11A"] + c["X12A"] == pytest.approx(0.645, abs=1e-3)


# ------------------------------------------------------------------------- timing and API
def test_evaluation_is_fast_once_the_coefficients_are_made():
    ts.resistance_scalars(0.6, 3.0)                     # coefficients (cached)
    s = 2 + np.geomspace(1e-4, 10, 1000)
    t0 = time.perf_counter()
    out = ts.resistance_scalars(0.6, s)
    elapsed = time.perf_counter() - t0
    assert elapsed < 1.0, elapsed                      # measured ~5 ms
    assert set(out) == set(ts.NAMES) and all(v.shape == (1000,) for v in out.values())
    one = ts.resistance_scalars(0.6, float(s[10]))
    assert all(isinstance(v, float) and v == pytest.approx(out[k][10], rel=1e-14) for k, v in one.items())
    assert ts.pair_resistance(1.0, 0.6, 0.1, mu=2.5) == pytest.approx(2.5 * ts.pair_resistance(1.0, 0.6, 0.1))
    with pytest.raises(ValueError):
        ts.resistance_scalars(0.6, 2.0)
