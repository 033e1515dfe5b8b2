"""The truth study's statistics (suspflow.truth_study): folding, window averages, the Welch
statistic's null distribution, verdicts, costs and the variants' scenes."""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from app_cli import bench_module
from continuum.profiles import Profiles
from suspflow import truth_study as ts
from suspflow.scenes import load_scene

ROOT = Path(__file__).resolve().parents[2]
H = 40.0


def _grid(ny=160):
    return (np.arange(ny) + 0.5) * H / ny


def test_fold_separates_even_and_odd_parts():
    y = _grid()
    f = 2.0 + 0.3 * (y - H / 2) + 0.1 * np.cos(y)          # cos(y) is not symmetric about 20: check its part
    d, even = ts.fold(y, f, H, +1)
    _, odd = ts.fold(y, f, H, -1)
    assert d.max() < H / 2 and np.allclose(d, y[: y.size // 2])
    cos_even = 0.5 * (np.cos(d) + np.cos(H - d))
    cos_odd = 0.5 * (np.cos(d) - np.cos(H - d))
    np.testing.assert_allclose(even, 2.0 + 0.1 * cos_even, atol=1e-13)
    np.testing.assert_allclose(odd, 0.3 * (d - H / 2) + 0.1 * cos_odd, atol=1e-13)


def test_fold_on_a_non_uniform_grid_and_refusal_of_half_a_gap():
    y = np.sort(np.concatenate([np.linspace(0.2, 39.8, 90), [13.3, 27.1]]))
    f = 1.0 + 0.01 * (y - H / 2) ** 2 + 0.5 * (y - H / 2)
    d, even = ts.fold(y, f, H, +1)
    np.testing.assert_allclose(even, 1.0 + 0.01 * (d - H / 2) ** 2, atol=1e-9)
    with pytest.raises(ValueError, match="mirror image"):
        ts.fold(np.linspace(0.1, 25.0, 50), np.ones(50), H, 1)


def test_binned_means_are_bin_averages():
    d = (np.arange(80) + 0.5) * 0.25                      # 0.125 .. 19.875
    c, m = ts.binned(d, d, 1.0, 20.0)
    assert c.size == 20
    np.testing.assert_allclose(c, np.arange(20) + 0.5)
    np.testing.assert_allclose(m, np.arange(20) + 0.5)     # mean of 4 points centred in each bin


def _member(rng, shift=0.0, noise=0.01, gammas=np.arange(0.0, 21.0)):
    y = _grid()
    fields = {}
    for name in ts.STUDY_FIELDS:
        base = (0.4 + 0.05 * np.cos(np.pi * y / H) ** 2) if name == "phi" else np.sin(np.pi * y / H)
        if ts.PARITY[name] < 0:
            base = (y - H / 2) / H
        fields[name] = base[:, None] + shift + noise * rng.standard_normal((y.size, gammas.size))
    return Profiles(y, gammas.astype(float), {"all": fields}, {"H_y": H})


def test_member_profile_uses_only_the_window():
    rng = np.random.default_rng(0)
    prof = _member(rng, noise=0.0)
    prof.fields["all"]["phi"][:, prof.gamma > 10] += 1.0   # outside the window: must not count
    res, centres, nf = ts.member_profile(prof, (5.0, 10.0))
    assert nf == 6 and centres.size == 20
    assert res["phi"].max() < 0.5
    with pytest.raises(ValueError, match="window"):
        ts.member_profile(prof, (30.0, 40.0))


def _ensemble(seed, shift, m=4, noise=0.01):
    rng = np.random.default_rng(seed)
    return ts.ensemble_profile([ts.member_profile(_member(rng, shift, noise), (5.0, 20.0))[0] for _ in range(m)])


def test_null_pvalue_is_calibrated():
    """Under the null the p-values of the Welch statistic are uniform: 5 % fall below 0.05."""
    rng = np.random.default_rng(3)
    ps = []
    for _ in range(200):
        a, b = rng.standard_normal((20, 4)), rng.standard_normal((20, 4))
        ta = {"x": (a.mean(1), a.std(1, ddof=1) / 2, 4)}
        tb = {"x": (b.mean(1), b.std(1, ddof=1) / 2, 4)}
        ps.append(ts.compare(ta, tb, draws=2000)["x"]["p"])
    frac = np.mean(np.array(ps) < 0.05)
    assert 0.02 < frac < 0.09, frac
    # E[T] = nu / (nu - 2) for Welch t^2 with few members, not 1
    stat = np.mean([ts.compare({"x": (a.mean(1), a.std(1, ddof=1) / 2, 4)},
                               {"x": (b.mean(1), b.std(1, ddof=1) / 2, 4)}, draws=10)["x"]["T"]
                    for a, b in (rng.standard_normal((2, 20, 4)) for _ in range(300))])
    assert 1.2 < stat < 2.0, stat


def test_verdicts_find_a_shift_of_a_few_standard_errors():
    ref = _ensemble(1, 0.0)
    same = _ensemble(2, 0.0)
    # the standard error of a member's window mean over 16 frames and 2 x 4 points per bin
    se = 0.01 / np.sqrt(16 * 8) / np.sqrt(4)
    shifted = _ensemble(2, 6 * se)
    assert ts.verdict(ts.compare(same, ref)) == "indistinguishable"
    cmp = ts.compare(shifted, ref)
    assert ts.verdict(cmp) == "different"
    assert 3.0 < cmp["phi"]["rms_diff_over_se"] < 9.0


def test_member_cost_from_a_run_summary():
    log = ("particles: N = 382, phi = 0.400029\nrandom start, inflation over 1000 steps in 1.5 s\n"
           "steps: 104000 (this run 104000, substeps 104000), time 416.0, strain 20.0010, U_z 0.9541\n"
           "CG iterations per solve: 0.24\nparticle-steps/s: 22736.7 (backend numba (cpu, float64))\n")
    n, rate, steps, strain = ts.member_cost(log)
    assert (n, rate, steps) == (382, 22736.7, 104000)
    assert ts.seconds_per_strain(n, rate, steps, strain) == pytest.approx(382 * 104000 / 20.001 / 22736.7)
    assert ts.member_cost("no summary") is None


@pytest.mark.parametrize("v", ts.VARIANTS, ids=lambda v: v.name)
def test_every_variant_is_a_valid_scene(v, tmp_path):
    base = tomllib.loads((ROOT / "cases" / "gap_mono_fcm.toml").read_text())
    path = tmp_path / f"{v.name}.toml"
    path.write_text(ts.scene_text(base, v.changes, header=v.why))
    scene = load_scene(path)
    for section, keys in v.changes.items():
        for k, val in keys.items():
            assert scene[section][k] == val


def test_paired_comparison_sees_a_shift_the_member_noise_hides():
    """Members of the same seeds share most of their noise: the paired test finds a shift of a tenth of
    the member scatter that the independent test cannot, and keeps its null when there is none."""
    rng = np.random.default_rng(7)
    ref = [{"x": rng.standard_normal(20)} for _ in range(4)]
    twin = [{"x": r["x"] + 0.01 * rng.standard_normal(20)} for r in ref]
    shifted = [{"x": r["x"] + 0.1 + 0.01 * rng.standard_normal(20)} for r in ref]
    assert ts.verdict(ts.compare_paired(twin, ref, draws=4000)) == "indistinguishable"
    assert ts.verdict(ts.compare_paired(shifted, ref, draws=4000)) == "different"
    assert ts.verdict(ts.compare(ts.ensemble_profile(shifted), ts.ensemble_profile(ref), draws=4000)) != "different"


def test_running_mean_is_exact_for_linear_profiles_on_non_uniform_grids_and_removes_sub_width_wiggles():
    rng = np.random.default_rng(3)
    y = np.sort(np.concatenate([[0.0, H], rng.uniform(0, H, 300)]))
    lin = 0.7 - 0.02 * y
    m = ts.running_mean(y, lin, 1.0)
    ok = np.isfinite(m)
    assert ok.sum() > 250 and not ok[0] and not ok[-1]          # no window past the walls
    np.testing.assert_allclose(m[ok], lin[ok], atol=1e-13)
    u = np.linspace(0.0, H, 161)                               # window ends on nodes: exact
    np.testing.assert_allclose(ts.running_mean(u, 0.7 - 0.02 * u, 1.0)[4:-4], (0.7 - 0.02 * u)[4:-4], atol=1e-14)
    wiggle = np.cos(2 * np.pi * u / 1.0)                       # period = window: averages to ~0
    assert np.nanmax(np.abs(ts.running_mean(u, wiggle, 1.0))) < 2e-3


def test_balance_deviation_sees_a_real_imbalance_and_not_the_sub_radius_wiggles():
    u = np.linspace(0.0, H, 161)
    sw, h = 0.576, H / 2
    expected = sw * (1 - u / h)
    rng = np.random.default_rng(0)
    wiggle = 0.07 * sw * np.cos(2 * np.pi * u / 0.5)           # layering-scale mismatch, 7 % of sigma_w
    members = expected + wiggle + 0.002 * sw * rng.standard_normal((4, u.size))
    res = ts.balance_deviation(u, members, expected, sw, H)
    assert res["raw_max"] > 0.06 and res["max"] < 0.005 and res["members"] == 4
    shifted = members + 0.05 * sw * np.exp(-((u - 10.0) / 2.0) ** 2)   # a 5 % imbalance at y = 10a
    res = ts.balance_deviation(u, shifted, expected, sw, H)
    assert res["max"] == pytest.approx(0.05, abs=0.004) and abs(res["where"] - 10.0) < 0.3
    assert 0 < res["stderr"] < 0.002
    with pytest.raises(ValueError, match="more than 30"):
        ts.balance_deviation(u, members, expected, sw, H, margin=30.0)


def test_the_recovery_report_says_what_the_members_ran_from_their_history():
    """bench_fcm_recovery described every ensemble as monopole FCM in an h = 5a channel."""
    from types import SimpleNamespace

    bfr = bench_module("bench_fcm_recovery")
    stress = SimpleNamespace(attrs={"H_y": 40.0, "history": [{"config": {"effects": ["walls", "contact", "stresslets"]}}]})
    mono = SimpleNamespace(attrs={"H_y": 10.0, "history": [{"config": {"effects": ["walls", "contact"]}}]})
    assert "with stresslets" in bfr.dynamics_text(stress) and "monopole" not in bfr.dynamics_text(stress)
    assert "monopole" in bfr.dynamics_text(mono)
    assert "not recorded" in bfr.dynamics_text(SimpleNamespace(attrs={"H_y": 40.0}))
    assert "paper's gap" in bfr.channel_text(stress) and "h = 5 a" in bfr.channel_text(mono)
    assert "4 times" in bfr.channel_text(mono)


def test_the_recovery_report_shows_the_truths_noise_beside_each_rmse():
    from types import SimpleNamespace

    bfr = bench_module("bench_fcm_recovery")
    y, g = np.linspace(0, 40, 81), np.arange(0.0, 21.0)
    se = {"sigma22_stderr": np.full((y.size, g.size), 0.02), "flux_stderr": np.where(y[:, None] < 10, 1e-3, 3e-3) + 0 * g}
    prof = SimpleNamespace(y=y, gamma=g, species=("all",), attrs={"ensemble": {"members": 4}},
                           field=lambda name, sp: se[name])
    noise = bfr.truth_noise(prof, (5, 20, 5, 20))
    assert noise["M"] == 4 and noise["se"][("sigma22", "all")] == pytest.approx(0.02)
    inside = y[(y >= 5) & (y <= 20)]
    assert noise["se"][("flux", "all")] == pytest.approx(np.sqrt(np.mean(np.where(inside < 10, 1e-6, 9e-6))))
    assert bfr.noise_of(noise, "ensemble", "sigma22", "all") == "0.02"
    assert bfr.noise_of(noise, "member 0", "sigma22", "all") == "0.04"
    assert bfr.noise_of(noise, "ensemble", "sigma22", "large") == "-"


@pytest.mark.parametrize("argv,line", [
    (["--window", "5"], "--window 5: allowed: two strains G0,G1 with 0 <= G0 < G1"),
    (["--window", "a,b"], "--window a,b: allowed: two strains G0,G1 with 0 <= G0 < G1"),
    (["--window", "20,5"], "--window 20,5: allowed: two strains G0,G1 with 0 <= G0 < G1"),
    (["--width", "-1"], "--width -1: allowed: a running-mean width >= 0 (in a)"),
    ([], "trajectory.h5: missing; allowed: the folder of a member run with its trajectory"),
], ids=["one-strain", "words", "reversed", "negative-width", "no-trajectory"])
def test_bookkeeping_refuses_bad_input_in_one_line(tmp_path, capsys, argv, line):

    study_truth = bench_module("study_truth")
    (tmp_path / "ref" / "member_0").mkdir(parents=True)
    assert study_truth.main(["bookkeeping", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("study_truth.py: error: ") and err.endswith(line)


def test_bookkeeping_record_keeps_one_row_per_ensemble_window_and_width(tmp_path, monkeypatch, capsys):
    """--record: the result goes to benchmarks/results/truth_bookkeeping.{md,json} (here a temporary folder), a
    second run of the same ensemble, window and width replaces its row, others add rows, and a damaged record is
    refused in one line before any work."""
    from types import SimpleNamespace

    study_truth = bench_module("study_truth")
    monkeypatch.setattr(study_truth, "HERE", tmp_path)
    r = dict(members=4, margin=2.5, sigma_w=0.576, max=0.0116, where=2.875, stderr=0.0018, raw_max=0.043)
    args = SimpleNamespace(variant="gap_mono", width=1.0)
    study_truth.record_bookkeeping(tmp_path / "truth", args, (20.0, 72.0), r, study_truth.bookkeeping_entries())
    study_truth.record_bookkeeping(tmp_path / "truth", args, (20.0, 72.0), dict(r, max=0.0312),
                                   study_truth.bookkeeping_entries())
    study_truth.record_bookkeeping(tmp_path / "truth", args, (20.0, 200.0), r, study_truth.bookkeeping_entries())
    entries = study_truth.bookkeeping_entries()
    assert [(e["window"], e["max"], e["within"]) for e in entries] == [([20.0, 72.0], 0.0312, False),
                                                                      ([20.0, 200.0], 0.0116, True)]
    md = (tmp_path / "results" / "truth_bookkeeping.md").read_text()
    assert md.count("| ") > 0 and "| 3.12 | 2.88 | 0.18 | 4.30 | no |" in md and "| 1.16 | 2.88 |" in md
    assert "--window 20,200 --width 1 --record" in entries[1]["command"]
    (tmp_path / "results" / "truth_bookkeeping.json").write_text("{not json")
    (tmp_path / "ref" / "member_0").mkdir(parents=True)
    assert study_truth.main(["bookkeeping", "--out", str(tmp_path), "--record"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "truth_bookkeeping.json: not a bookkeeping record; allowed:" in err
