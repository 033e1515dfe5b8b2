"""The inverse table on the FCM truth (benchmarks/bench_truth_inverse.py, issue 29 item 4): its noise floor,
its MOR scoring on the paper's split, its calibration and its refusals. The full runs are benchmarks."""

from pathlib import Path

import numpy as np
import pytest

from app_cli import bench_module
from continuum.profiles import Profiles

ROOT = Path(__file__).resolve().parents[2]
ENSEMBLE = ROOT / "benchmarks/results/truth_study/dt8e-3"  # committed: 4 members to strain 20, h = 20a

SCENE = """[channel]
H_y = 40.0
L_x = 10.0
L_z = 10.0
f_D = 0.0288

[suspension]
kind = "monodisperse"
phi_B = 0.4
"""


@pytest.fixture(scope="module")
def bti():
    return bench_module("bench_truth_inverse")


@pytest.mark.parametrize("y", [np.linspace(0, 40, 81), 20 + 20 * np.sin(np.linspace(-np.pi / 2, np.pi / 2, 61))],
                         ids=["uniform", "non-uniform"])
def test_the_noise_floor_is_the_mirror_averaged_mean_s_standard_error(bti, y):
    """A constant se c of both halves gives c / sqrt 2 for their average; a se that differs between the halves
    (c1 below the centre, c2 above) gives sqrt((c1^2 + c2^2) / 4) away from the centreplane."""
    g = np.arange(0.0, 11.0)
    c = np.full((y.size, g.size), 0.02)
    prof = Profiles(y, g, {"all": {"sigma22": 0 * c, "sigma22_stderr": c}}, {"H_y": 40.0})
    assert bti.noise_floor(prof, "sigma22", "all", (5, 15, 0, 10)) == pytest.approx(0.02 / np.sqrt(2), rel=1e-6)
    two = np.where(y[:, None] < 20, 0.01, 0.03) + 0 * g
    prof = Profiles(y, g, {"all": {"sigma22": 0 * c, "sigma22_stderr": two}}, {"H_y": 40.0})
    assert bti.noise_floor(prof, "sigma22", "all", (5, 15, 0, 10)) == pytest.approx(np.sqrt((1e-4 + 9e-4) / 4), rel=1e-3)
    assert bti.noise_floor(prof, "flux", "all", (5, 15, 0, 10)) is None


def test_windows_are_cut_to_the_data_and_bad_windows_named(bti):
    prof = Profiles(np.linspace(0, 40, 5), np.arange(0.0, 122.0), {"all": {"phi": np.zeros((5, 122))}})
    assert bti.clip((5, 35, 20, 200), prof) == (5, 35, 20, 121)
    assert bti.clip((5, 35, 130, 200), prof) is None
    assert bti.parse_window("--mor-window", "5,35,20,200") == ((5, 35, 20, 200), None)
    for text in ("5,35,20", "a,b,c,d", "35,5,20,200", "5,35,200,20"):
        w, err = bti.parse_window("--mor-window", text)
        assert w is None and err == f"--mor-window {text}: allowed: y0,y1,gamma0,gamma1 with y0 < y1 and gamma0 < gamma1"


def test_mor_is_scored_per_test_strain_on_the_split_train_used(bti):
    """The per-strain RMSEs over the test strains pool to train's own test RMSE over the test points (same split,
    same model): the table scores what MOR was tested on, in the paper's Eq. 12 form."""
    out = bti.mor_job((str(ENSEMBLE / "profiles.h5"), (5.0, 35.0, 5.0, 20.0), 0, 30))
    per = np.asarray(out["per_strain"])  # (test strains, species)
    assert per.shape == (3, 1) and len(out["test_gamma"]) == 3
    pooled = np.sqrt(np.mean(per[:, 0] ** 2)) / 0.576
    assert pooled == pytest.approx(out["test_rmse_over_points"][0], rel=1e-6)  # float32 networks


def test_calibration_on_model_data_finds_its_parameter_and_calls_it_determined(bti):
    """Noise-free balance-model phi with K_n = 0.9 (the default 0.75): the fit finds it, the phi RMSE is
    ~0 and K_n is determined; the parameters come from the scene the data carry."""
    from continuum.sbm import SBMParams, solve_forward

    truth = solve_forward(SBMParams(H_y=40.0, f_D=0.0288, phi_B=0.4, K_n=0.9), y=np.linspace(0, 40, 81),
                          gamma=np.arange(0.0, 41.0, 2.0))
    truth.attrs["scene"] = SCENE
    res, cal = bti.part_calibrate(None, truth, truth, ["K_n"], (5.0, 20.0, 2.0, 40.0), 20)
    (p,) = cal["params"]
    assert p["name"] == "K_n" and p["value"] == pytest.approx(0.9, rel=2e-3) and p["determined"]
    assert res["all"]["rmse"] < 1e-3


def test_the_paper_s_numbers_stand_beside_the_methods_they_belong_to(bti):
    assert bti.PAPER["mono"]["eq11"]["all"] == (2.99e-4, 4.94e-5)
    assert bti.PAPER["mono"]["gnn"]["all"] == (0.0423, 0.0185) and bti.PAPER["mono"]["mor"]["all"] == (0.0221, 0.005)
    assert bti.PAPER["bi"]["gnn"] == {"large": (0.0205, 0.0063), "small": (0.0519, 0.0175)}


@pytest.mark.parametrize("argv,line", [
    (["--ensemble", "nowhere"], "--ensemble nowhere: no profiles.h5; allowed: a `suspflow ensemble` output folder"),
    (["--ensemble", str(ENSEMBLE), "--parts", "eq11,fft"], "--parts eq11,fft: fft; allowed: eq11, fe, gnn, mor, mor-members, calibrate, noise, hindrance"),
    (["--ensemble", str(ENSEMBLE), "--mor-window", "5,35,300,400"],
     "--mor-window 5,35,300,400: no strain of the data (gamma 0-20) in it; allowed: a window that overlaps the data"),
    (["--ensemble", str(ENSEMBLE), "--eq11-window", "5,20"],
     "--eq11-window 5,20: allowed: y0,y1,gamma0,gamma1 with y0 < y1 and gamma0 < gamma1"),
    (["--ensemble", str(ENSEMBLE), "--gnn-quadrature", "64"],
     "--gnn-quadrature 64: allowed: NYxNG, two whole numbers >= 2 (e.g. 64x32)"),
    (["--ensemble", str(ENSEMBLE), "--mor-seeds", "0"], "--mor-seeds 0: allowed: a whole number >= 1"),
    (["--ensemble", str(ENSEMBLE), "--fit", "K_x"],
     "--fit K_x: K_x; allowed: distinct names from K_n, lambda_2, xi, phi_B, phi_m, K_s, alpha"),
], ids=["no-ensemble", "bad-part", "window-outside", "short-window", "quadrature", "no-seeds", "unknown-fit"])
def test_bad_arguments_are_one_line(bti, argv, line, capsys):
    with pytest.raises(SystemExit) as exc:
        bti.main(argv)
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith(line)


def test_the_noise_fit_separates_a_method_s_own_error_from_the_truth_s_noise(bti):
    sizes = np.array([1, 2, 3, 4])
    a, b, se = bti.noise_fit(sizes, 0.03 ** 2 + 0.05 ** 2 / sizes)
    assert (a, b) == pytest.approx((0.03 ** 2, 0.05 ** 2), rel=1e-10) and se < 1e-12
    a, b, se = bti.noise_fit(sizes, 0.03 ** 2 + 0.05 ** 2 / sizes + np.array([1, -1, 1, -1]) * 1e-5)
    assert se > 1e-6 and abs(a - 0.03 ** 2) < 5 * se


def test_the_all_member_subset_is_the_ensemble_and_its_rmse_the_table_s(bti):
    """The subsets of the noise part are the ensemble's own averaging: all members reproduce the committed
    ensemble mean (mirror-averaged) and so the main table's Eq. 11 RMSE."""
    raw = Profiles.load(ENSEMBLE / "profiles.h5")
    whole = bti.subset_profiles(ENSEMBLE, [0, 1, 2, 3], raw)
    ref = bti.rec.symmetrised(raw)
    for name in ("phi", "flux", "sigma22"):
        assert np.allclose(whole.field(name), ref.field(name), rtol=0, atol=1e-12)
    w = (5.0, 20.0, 5.0, 20.0)
    assert bti.rec.eq11(whole, w, "polyfit")["all"][0] == pytest.approx(bti.rec.eq11(ref, w, "polyfit")["all"][0], rel=1e-10)
    one = bti.subset_profiles(ENSEMBLE, [2], raw)
    member = Profiles.load(ENSEMBLE / "member_2" / "profiles.h5")
    k = int(np.argmin(np.abs(member.gamma - 10.0)))
    assert abs(member.gamma[k] - 10.0) < 0.01  # a frame within a step of the nominal strain
    assert np.allclose(one.field("phi")[:, 10], bti.rec.symmetrised(member).field("phi")[:, k], atol=2e-3)


@pytest.mark.parametrize("alpha", [5.0, 3.0])
def test_the_hindrance_check_finds_the_exponent_the_data_obey(bti, alpha):
    """Balance-model data obey Eq. 11 with their own Richardson-Zaki exponent: against the phi route's flux
    the measured flux has gain 1, Eq. 11's flux at the model's alpha = 5 gain 1 for alpha = 5 data and
    ~ <(1 - phi)^2> for alpha = 3 data, and the exponent of gain 1 is the data's (to 1e-2)."""
    from continuum.sbm import SBMParams, solve_forward

    prof = bti.rec.symmetrised(solve_forward(SBMParams(H_y=40.0, f_D=0.0288, phi_B=0.4, alpha=alpha),
                                             y=np.linspace(0, 40, 161), gamma=np.arange(0.0, 61.0, 1.0)))
    phi_prof = bti.rec.phi_flux(prof)
    w = (5.0, 20.0, 5.0, 60.0)
    gain, measured = bti.eq11_gain(prof, phi_prof, w)["all"]
    assert measured == pytest.approx(1.0, abs=2e-3)
    assert gain == pytest.approx(1.0 if alpha == 5.0 else 0.36, abs=0.02)
    assert bti.alpha_of_unit_gain(prof, phi_prof, w, "all") == pytest.approx(alpha, abs=1e-2)


BI_SCENE = SCENE.replace('kind = "monodisperse"', 'kind = "bidisperse"') + "lambda = 0.6\nbeta = 0.5\n"


@pytest.fixture(scope="module")
def noisy_bidisperse_ensemble(tmp_path_factory):
    """Four 'members': Howard bidisperse balance-model profiles (lambda 0.6, beta 0.5) with independent white noise
    of rms S in each species' flux, averaged as `suspflow ensemble` does."""
    from continuum.sbm import SBMParams, solve_forward
    from suspflow.ensemble import average

    base = solve_forward(SBMParams(kind="bidisperse", lam=0.6, beta=0.5, H_y=40.0, f_D=0.0288, phi_B=0.4),
                         y=np.linspace(0, 40, 161), gamma=np.arange(0.0, 41.0, 1.0))
    folder = tmp_path_factory.mktemp("bi_ensemble")
    paths = []
    for k in range(4):
        rng = np.random.default_rng(k)
        fields = {sp: dict(fs) for sp, fs in base.fields.items()}
        for sp in ("large", "small"):
            fields[sp]["flux"] = fields[sp]["flux"] + NOISE * rng.standard_normal(fields[sp]["flux"].shape)
        attrs = dict(base.attrs, scene=BI_SCENE)
        (folder / f"member_{k}").mkdir()
        paths.append(folder / f"member_{k}" / "profiles.h5")
        Profiles(base.y, base.gamma, fields, attrs).save(paths[-1])
    average(paths, {"output_every": 1.0, "kind": "test"}).save(folder / "profiles.h5")
    return folder


NOISE = 4e-4


def test_on_both_species_the_noise_part_finds_the_noise_that_was_put_in(bti, noisy_bidisperse_ensemble, tmp_path,
                                                                        monkeypatch):
    """Eq. 11 from the clean sigma22 scored against a flux with white noise of rms S: per species the noise part's
    sqrt(b / M) is the noise of M members' mirror-averaged flux, S / sqrt(2 M), and the noiseless part ~ 0; the
    main table's Eq. 11 RMSE is the two in quadrature."""
    monkeypatch.setattr(bti, "RESULTS", tmp_path)
    values = bti.main(["--ensemble", str(noisy_bidisperse_ensemble), "--parts", "eq11,noise", "--name", "bi_test",
                       "--eq11-window", "5,20,5,40", "--recovery-window", "5,20,5,40"])
    eq = {r["species"]: r for r in values["noise"] if r["method"].startswith("Eq. 11")}
    assert set(eq) == {"large", "small"}
    for sp, r in eq.items():
        assert r["sizes"] == [1, 2, 3, 4] and r["subsets"] == [4, 6, 4, 1]
        assert r["noise_at_m"] == pytest.approx(NOISE / np.sqrt(2 * 4), rel=0.1)
        assert r["intrinsic"] < 0.2 * r["noise_at_m"]
        assert r["rms"][-1] == pytest.approx(np.hypot(r["intrinsic"], r["noise_at_m"]), rel=0.05)
        main = next(v for v in values["rows"] if v["key"] == "eq11" and v["species"] == sp)
        assert main["rmse"] == pytest.approx(r["rms"][-1], rel=0.1)  # mean of the per-strain RMSEs ~ their rms
    assert (tmp_path / "truth_inverse_bi_test.md").is_file()


def test_mor_scored_on_other_members_uses_their_sigma22_at_the_same_strains(bti, tmp_path):
    """Trained on members 0-1, scored against members 2-3: the per-strain RMSE is against the second half's
    sigma22 (not the training data's), at the training split's test strains."""
    raw = Profiles.load(ENSEMBLE / "profiles.h5")
    res, runs, na, nb = bti.part_mor_members(ENSEMBLE, raw, (5.0, 35.0, 5.0, 20.0), 1, 20, 1, tmp_path)
    assert (na, nb) == (2, 2) and runs[0]["held_out"]
    # the expected score: the operator trained on the first half (same seed, same steps: the same model) against
    # the second half's sigma22 at the test strains
    import torch

    from inverse.mor import MORSettings, snapshots_for, split_indices, train

    torch.set_num_threads(1)
    st = MORSettings(window=(5.0, 35.0, 5.0, 20.0), seed=0, steps=20)
    first = snapshots_for(Profiles.load(tmp_path / "mor_members_first.h5"), st)
    second = snapshots_for(Profiles.load(tmp_path / "mor_members_second.h5"), st)
    te = split_indices(first.x.shape[0], st.split, st.seed)[2]
    pred = train(first, st).predict_snapshots(first.x[te], first.gamma[te])
    expected = np.sqrt(np.mean((pred - second.sigma[te]) ** 2, axis=1))
    assert runs[0]["test_gamma"] == first.gamma[te].tolist()
    assert np.allclose(runs[0]["per_strain"], expected, rtol=1e-6)
    own = np.sqrt(np.mean((pred - first.sigma[te]) ** 2, axis=1))
    assert not np.allclose(own, expected, rtol=1e-2)  # scored against the other members, not the training data


def test_only_the_windows_of_the_parts_asked_for_must_overlap_the_data(bti, tmp_path, monkeypatch):
    """A strain-20 ensemble with the default MOR window (gamma 20-200, no strain inside but 20): Eq. 11 alone runs."""
    monkeypatch.setattr(bti, "RESULTS", tmp_path)
    values = bti.main(["--ensemble", str(ENSEMBLE), "--parts", "eq11", "--name", "t", "--mor-window", "5,35,30,200",
                       "--eq11-window", "5,20,5,20"])
    (row,) = values["rows"]
    assert row["key"] == "eq11" and row["window"] == [5.0, 20.0, 5.0, 20.0] and 0 < row["rmse"] < 1e-3



def test_bidisperse_defaults_fit_what_the_howard_model_has_and_the_hindrance_part_reports_gains_only(
        bti, noisy_bidisperse_ensemble, tmp_path, monkeypatch):
    """The bidisperse model has no alpha or phi_m (Eq. 18 packing, Shauly hindrance): the default --fit is its own,
    a monodisperse name is refused in one line before anything runs, and the hindrance part gives each species'
    gain (about 1 for balance-model data: they obey their own Eq. 11) without an exponent fit."""
    monkeypatch.setattr(bti, "RESULTS", tmp_path)
    with pytest.raises(SystemExit):
        bti.main(["--ensemble", str(noisy_bidisperse_ensemble), "--parts", "calibrate", "--fit", "alpha,K_n"])
    values = bti.main(["--ensemble", str(noisy_bidisperse_ensemble), "--parts", "hindrance", "--name", "bi_h",
                       "--eq11-window", "5,20,5,40", "--recovery-window", "5,20,5,40"])
    for sp in ("large", "small"):
        r = values["hindrance"][sp]
        assert r["hindrance"] == "shauly" and "folds" not in r
        assert r["gain"] == pytest.approx(1.0, abs=0.1) and r["gain_measured"] == pytest.approx(1.0, abs=0.1)
        assert len(r["member_gains"]) == 4



def test_the_calibration_s_noise_model_is_the_members_own(bti, tmp_path):
    """Members whose phi carries noise correlated along gamma (AR(1), correlation length 5 strain units, rms 0.01,
    independent in y): the correlation length comes back from the members' deviations, and the calibration uses
    the members' standard error as its noise, not the data's roughness."""
    from continuum.sbm import SBMParams, solve_forward
    from suspflow.ensemble import average

    base = solve_forward(SBMParams(H_y=40.0, f_D=0.0288, phi_B=0.4), y=np.linspace(0, 40, 161),
                         gamma=np.arange(0.0, 61.0, 1.0))
    rho = np.exp(-1.0 / 5.0)
    paths = []
    for k in range(4):
        rng = np.random.default_rng(10 + k)
        e = np.empty(base.shape)
        e[:, 0] = rng.standard_normal(base.y.size)
        for j in range(1, base.gamma.size):
            e[:, j] = rho * e[:, j - 1] + np.sqrt(1 - rho ** 2) * rng.standard_normal(base.y.size)
        fields = {sp: dict(fs) for sp, fs in base.fields.items()}
        fields["all"]["phi"] = fields["all"]["phi"] + 0.01 * e
        (tmp_path / f"member_{k}").mkdir()
        paths.append(tmp_path / f"member_{k}" / "profiles.h5")
        attrs = {k: base.attrs[k] for k in ("H_y", "sigma_w", "bulk_velocity")}
        Profiles(base.y, base.gamma, fields, dict(attrs, scene=SCENE)).save(paths[-1])
    raw = average(paths, {"output_every": 1.0, "kind": "test"})
    w = (5.0, 20.0, 5.0, 60.0)
    assert bti.gamma_correlation(tmp_path, raw, "phi", "all", w) == pytest.approx(5.0, rel=0.2)
    res, cal = bti.part_calibrate(tmp_path, raw, bti.rec.symmetrised(raw), ["K_n"], w, 10)
    assert "noise rms 0.00" in cal["noise"]["all"] and "the members' standard error" in cal["noise"]["all"]
    assert float(cal["noise"]["all"].split()[2].rstrip(",")) == pytest.approx(bti.noise_floor(raw, "phi", "all", w), rel=2e-3)
    assert cal["y_every"] == pytest.approx(1.0)
