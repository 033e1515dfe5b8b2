"""The FCM's hindered-settling measurement (benchmarks/bench_fcm_hindrance.py): its normalisation, its frame
and its body force, on the truth's channel (10 a x 40 a x 10 a, a few spheres) and on a small one (6 x 12 x 6)
for the trend with phi. The full study is the benchmark."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
ENSEMBLE = ROOT / "benchmarks/results/truth_study/dt8e-3"  # committed: 4 members, h = 20 a, phi_B 0.4, to strain 20
TRUTH = (10.0, 40.0, 10.0)
TRUTH_BAND = (10.0, 30.0)
SMALL = (6.0, 12.0, 6.0)
SMALL_BAND = (3.0, 9.0)


@pytest.fixture(scope="module")
def bh():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import bench_fcm_hindrance
    finally:
        sys.path.pop(0)
    return bench_fcm_hindrance


@pytest.fixture(scope="module")
def truth_single(bh):
    box = bh.channel_box(TRUTH)
    return box, bh.single_sphere(box, TRUTH_BAND)


def test_one_sphere_is_f_1_and_two_far_apart_spheres_within_2_percent(bh, truth_single):
    """N = 1 at the centre is the reference, and it does not depend on where in x, z the sphere sits (2e-3); two
    spheres 10 a and 13.3 a apart in y (same x, z) settle at f = 1 within 2 % in the local frame (measured 0.9991, 1.0002), while the band frame gives 0.75-0.8:
    the band's mean flow differs from the one at the spheres (why the study's f is the local frame's)."""
    box, ref = truth_single
    mob1 = bh.mobility(box, 1)
    # moved along the periodic directions (x, z) by a non-grid offset: the same settling up to the grid's
    # discretisation (the reference is not tied to where the sphere sits on the grid)
    again = bh.settling(mob1, box, np.array([[2.37, 20.0, 7.91]]), TRUTH_BAND)
    assert again["U_local"] / ref["U_local"] == pytest.approx(1.0, abs=2e-3)
    assert again["U_settle"] / ref["U_settle"] == pytest.approx(1.0, abs=2e-3)
    # the single sphere settles (U > 0 along -z) at a fraction of the unbounded Stokes velocity: its periodic images
    u_stokes = 1.0 / (6.0 * math.pi)
    assert 0.55 < ref["U_local"] / u_stokes < 0.7 and 0.9 < ref["U_settle"] / u_stokes < 1.0
    mob2 = bh.mobility(box, 2)
    for dy in (10.0, 40.0 / 3.0):
        pos = np.array([[5.0, 20.0 - dy / 2, 5.0], [5.0, 20.0 + dy / 2, 5.0]])
        two = bh.settling(mob2, box, pos, TRUTH_BAND)
        assert two["U_local"] / ref["U_local"] == pytest.approx(1.0, abs=0.02), dy
        assert two["U_settle"] / ref["U_settle"] < 0.85, dy


def test_the_body_force_balances_and_its_mean_flow_is_the_analytic_one(bh, truth_single):
    """The balancing body force is +N/V along z for F_z = -1 (the total force is zero). For one sphere the band's
    mean suspension velocity is the exact mean flow of the box: the sphere's force sheet -F/A at y = H/2 (a
    triangle profile) plus the Poiseuille profile of the body force, averaged over y 10-30: -0.0292 (measured
    within 2 %). It is not small: about 0.57 U_0 here, and in a suspension the configuration's density
    fluctuations in y drive such flows too, so the settling velocity must be taken relative to it."""
    box, ref = truth_single
    forces = np.zeros((3, 3))
    forces[:, 2] = -1.0
    body = bh.balancing_body_force(forces, box)
    assert body[2] == pytest.approx(3.0 / box.volume) and body[0] == body[1] == 0.0
    assert ref["total_force"] == pytest.approx(0.0, abs=1e-12)
    lx, hy, lz = TRUTH
    y = np.linspace(*TRUTH_BAND, 4001)
    sheet = np.minimum(y, hy / 2) * (hy - np.maximum(y, hy / 2)) / hy / (lx * lz)  # Green's function, mu = 1
    poiseuille = y * (hy - y) / 2 / (lx * hy * lz)
    analytic = float(np.mean(-sheet + poiseuille))
    assert analytic == pytest.approx(-0.02916, abs=1e-4)
    assert ref["U_grid"] == pytest.approx(analytic, rel=0.02)
    assert ref["U_mix"] == pytest.approx(ref["U_grid"], rel=0.01)
    assert abs(ref["U_mix"]) > 0.5 * ref["U_settle"]


def test_the_local_frame_ignores_a_pressure_driven_flow(bh):
    """An added pressure-driven flow that moves the spheres by 4.6 times their settling velocity changes the
    local-frame settling velocity by under 2 % (measured 1 %) and the band frame's by under 5 %."""
    box = bh.channel_box(SMALL)
    comp, pos = bh.configuration(0.2, box.lengths, 0)
    mob = bh.mobility(box, comp.n)
    r0 = bh.settling(mob, box, pos, SMALL_BAND)
    r1 = bh.settling(mob, box, pos, SMALL_BAND, extra_body=0.004)
    assert r0["total_force"] == pytest.approx(0.0, abs=1e-12)
    assert (r1["U_p"] - r0["U_p"]) / r0["U_local"] > 4.0
    assert r1["U_local"] / r0["U_local"] == pytest.approx(1.0, abs=0.02)
    assert r1["U_settle"] / r0["U_settle"] == pytest.approx(1.0, abs=0.05)


def test_f_decreases_with_phi_on_a_small_box(bh):
    """Three configurations each at phi 0.1 and 0.3 in the small channel: f between 0 and 1.2 and clearly lower
    at 0.3 (measured means 0.75 and 0.41); every configuration free of overlaps, the solid fraction of the band
    near the composition's phi (above it: the particle-free wall layers)."""
    box = bh.channel_box(SMALL)
    ref = bh.single_sphere(box, SMALL_BAND)
    means = {}
    for phi in (0.1, 0.3):
        runs = bh.measure(phi, 3, box, SMALL_BAND, ref)
        f = np.array([r["f"] for r in runs])
        assert np.all((f > 0.0) & (f < 1.2)), (phi, f)
        s = bh.summary(runs, 1.0 / (6.0 * math.pi))
        assert s["seeds"] == 3 and s["f"] == pytest.approx(f.mean())
        assert 0.8 * phi < s["phi_band"] < 1.5 * phi
        means[phi] = s["f"]
    assert means[0.3] < means[0.1] - 0.2


def test_hard_sphere_monte_carlo_removes_the_random_start_s_contact_pairs(bh):
    """The random start leaves about 5 times the uniform number of neighbours within 2.2 a at phi = 0.05; 1000
    hard-sphere Monte Carlo sweeps bring it to about the uniform number, keep every pair >= 2.01 a and every centre
    >= 1.005 a from the walls."""
    from particles.motion.initial import minimum_gaps

    box = bh.channel_box(TRUTH)
    comp, pos = bh.configuration(0.05, box.lengths, 0)
    uniform = 0.05 * (2.2 ** 3 - 2.01 ** 3)
    assert bh.near_neighbours(pos, box) > 3 * uniform
    hs, acc = bh.hard_sphere_equilibrium(pos, box.lengths, True, 1000, seed=0)
    assert 0.3 < acc < 1.0
    assert bh.near_neighbours(hs, box) < 2.5 * uniform
    pair, wall = minimum_gaps(hs, comp.radii, box.lengths, True)
    assert pair >= 1.005 - 1e-12 and wall >= 1.005 - 1e-12
    again, _ = bh.hard_sphere_equilibrium(pos, box.lengths, True, 1000, seed=0)
    assert np.array_equal(hs, again)


@pytest.mark.skipif(not (ENSEMBLE / "member_0" / "trajectory.h5").exists(), reason="the committed truth ensemble")
def test_the_truth_s_frames_settle_faster_than_richardson_zaki(bh, truth_single):
    """The truth's four members at strain 20 (stresslets, no lubrication, its own sheared microstructure): in the
    band y 10-30, phi_band 0.402: f_S = 0.100 (against F / (6 pi mu a); box-independent at this phi), 1.3 times
    (1 - phi)^5; f = 0.162 against the single sphere in the box, 2.1 times (that normalisation over-corrects at
    high phi). Along y (the migration direction) f_S = 0.110."""
    box, ref = truth_single
    frames, edges = bh.truth_frames(ENSEMBLE, strain_from=20.0)
    assert len(frames) == 4 and np.allclose(edges, TRUTH) and all(f[2].shape == (382, 3) for f in frames)
    u_stokes = 1.0 / (6.0 * math.pi)
    s = bh.summary(bh.measure_configs([p for _, _, p in frames], box, TRUTH_BAND, ref), u_stokes)
    rz5 = (1.0 - s["phi_band"]) ** 5
    assert s["phi_band"] == pytest.approx(0.402, abs=0.005)
    assert s["f_stokes"] == pytest.approx(0.100, abs=0.006) and 1.15 < s["f_stokes"] / rz5 < 1.5
    assert s["f"] == pytest.approx(0.162, abs=0.01) and 1.8 < s["f"] / rz5 < 2.4
    ref_y = bh.single_sphere(box, TRUTH_BAND, axis=1)
    sy = bh.summary(bh.measure_configs([p for _, _, p in frames], box, TRUTH_BAND, ref_y, axis=1), u_stokes)
    assert sy["f_stokes"] == pytest.approx(0.110, abs=0.008)
    # along y the plane-mean v of the FCM field is zero (continuity with walls): no mean flow to remove
    assert abs(ref_y["U_grid"]) < 1e-12 and abs(sy["U_grid"]) < 1e-12


def test_fit_alpha_and_local_alpha_recover_a_power_law(bh):
    phi = np.array([0.05, 0.1, 0.2, 0.3, 0.4])
    assert bh.fit_alpha(phi, (1 - phi) ** 3) == pytest.approx(3.0, rel=1e-12)
    assert bh.local_alpha(0.4, 0.6 ** 2.5) == pytest.approx(2.5, rel=1e-12)
    assert math.isnan(bh.fit_alpha([0.1], [0.0]))


@pytest.mark.parametrize("argv, message", [
    (["--phis", "0.1,0.7"], "--phis 0.1,0.7: allowed: comma-separated volume fractions in (0, 0.64)"),
    (["--phis", "0.3,0.1"], "--phis 0.3,0.1: allowed: increasing"),
    (["--box", "10,40"], "--box 10,40: allowed: L_x,H_y,L_z"),
    (["--band", "25,30"], "--band 25,30: allowed: y0,y1 with 0 <= y0 < y1 <= H_y = 40"),
    (["--seeds", "0"], "--seeds 0: allowed: at least 1"),
    (["--grid", "0.8"], "--grid 0.8: allowed: a spacing in (0, 0.5] a"),
    (["--starts", "random,lattice"], "--starts random,lattice: allowed: comma-separated, each once, from random, hs"),
    (["--truth", "out/no_such_ensemble"], "--truth out/no_such_ensemble: no member_*/trajectory.h5"),
    (["--truth", "benchmarks/results/truth_study/dt8e-3", "--truth-from", "500"],
     "--truth-from 500: no frame at or after it (the members end at strains"),
])
def test_bad_flags_are_one_line_errors(bh, capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        bh.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1]
