"""The phi-only route through the command line and scenes: import -> flux --from phi -> recover, calibrate,
plot --reference, the phi_only_mono scene, and its bad inputs (one line, exit 2, nothing written)."""

import hashlib
import tomllib
from pathlib import Path

import numpy as np
import pytest

from continuum.profiles import Profiles
from continuum.synthetic import noisy_measurement, sbm_measurement
from app_cli import ROOT, run_cli


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    """Truth and a noisy phi-only measurement (white, rms 0.009) on a 96 x 64 Gauss-Legendre grid, as files."""
    d = tmp_path_factory.mktemp("phi")
    truth = sbm_measurement(shape=(96, 64), tol=1e-6, n_y=128)
    truth.save(d / "truth.h5")
    meas = noisy_measurement(truth, ("phi",), 0.009, 0.0, seed=5)
    meas.save(d / "phi.h5")
    meas.to_csv(d / "phi.csv")
    # a user's own table: the same numbers without the channel-data columns that export writes
    rows = [line.split(",") for line in (d / "phi.csv").read_text().splitlines()]
    keep = [i for i, name in enumerate(rows[0]) if name in ("y", "gamma", "phi")]
    (d / "phi_bare.csv").write_text("".join(",".join(r[i] for i in keep) + "\n" for r in rows))
    return d, truth


def digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(Path(folder).iterdir()) if p.is_file()}


def test_table_import_flux_recover_against_the_truth(measured, tmp_path, capsys):
    """A user's CSV of phi on Gauss-Legendre points: flux from phi alone, recovery with the closure's g."""
    d, truth = measured
    code, out, err = run_cli(["import", d / "phi_bare.csv", "-o", tmp_path / "m.h5", "--H-y", 40, "--f-D", 0.0288],
                             capsys)
    assert code == 0, err
    code, out, err = run_cli(["flux", tmp_path / "m.h5", "--from", "phi", "-o", tmp_path / "j.h5", "-q"], capsys)
    assert code == 0, err
    assert "centreplane" in out and "closure" in out  # the bare table carries no U_z series: closure U_z
    # the exported table keeps the measured U_z series (and H_y, f_D): no flags needed
    code, out2, err = run_cli(["import", d / "phi.csv", "-o", tmp_path / "m2.h5"], capsys)
    assert code == 0, err
    code, out2, err = run_cli(["flux", tmp_path / "m2.h5", "--from", "phi", "-o", tmp_path / "j2.h5", "-q"], capsys)
    assert code == 0 and "the data's series" in out2, err
    j = Profiles.load(tmp_path / "j.h5")
    assert j.has("phi_smoothed") and j.attrs["flux_source"]["species"]["all"]["anchor"] == "symmetry"
    code, out, err = run_cli(["recover", tmp_path / "j.h5", "-o", tmp_path / "r.h5", "--window", "5,35,20,200",
                              "--boundary-stress", "closure", "--reference", d / "truth.h5", "-q"], capsys)
    assert code == 0, err
    rec = Profiles.load(tmp_path / "r.h5").attrs["recovery"]
    assert rec["rel_rms_sigma22_all"] < 0.15 and rec["sign_errors_all"] == 0
    assert rec["phi_field"] == "phi_smoothed"


def test_strain_tables_for_bulk_velocity_and_boundary_stress(measured, tmp_path, capsys):
    d, truth = measured
    U = np.asarray(truth.attrs["bulk_velocity"])
    g = truth.field("sigma22")[0]
    np.savetxt(tmp_path / "U.txt", np.column_stack([truth.gamma, U]), header="gamma U_z")
    np.savetxt(tmp_path / "g.csv", np.column_stack([truth.gamma, g]), delimiter=",")
    code, out, err = run_cli(["flux", d / "phi.h5", "--from", "phi", "-o", tmp_path / "j.h5", "-q",
                              "--bulk-velocity", tmp_path / "U.txt"], capsys)
    assert code == 0, err
    np.testing.assert_allclose(Profiles.load(tmp_path / "j.h5").attrs["bulk_velocity"], U, rtol=1e-6)
    code, out, err = run_cli(["recover", tmp_path / "j.h5", "-o", tmp_path / "r.h5", "-q", "--window",
                              "5,35,20,200", "--boundary-stress", tmp_path / "g.csv", "--reference", d / "truth.h5"],
                             capsys)
    assert code == 0, err
    assert Profiles.load(tmp_path / "r.h5").attrs["recovery"]["rel_rms_sigma22_all"] < 0.15


def test_calibrate_writes_a_scene_that_runs(measured, tmp_path, capsys):
    d, truth = measured
    code, out, err = run_cli(["calibrate", d / "phi.h5", "--fit", "K_n,xi", "-o", tmp_path / "fit.toml", "-q"],
                             capsys)
    assert code == 0, err
    scene = tomllib.loads((tmp_path / "fit.toml").read_text())
    assert abs(scene["sbm"]["K_n"] / 0.75 - 1) < 0.2 and abs(scene["sbm"]["xi"] - 1) < 0.4
    assert "+-" in (tmp_path / "fit.toml").read_text()  # the report is in the comments
    code, out, err = run_cli(["check", tmp_path / "fit.toml"], capsys)
    assert code == 0, err
    code, out, err = run_cli(["forward", tmp_path / "fit.toml", "-o", tmp_path / "model.h5", "-q"], capsys)
    assert code == 0, err


def test_plot_reference_overlays_and_error_panel(measured, tmp_path, capsys):
    d, truth = measured
    code, out, err = run_cli(["plot", d / "phi.h5", "-o", tmp_path / "cmp.png", "--fields", "phi",
                              "--reference", d / "truth.h5"], capsys)
    assert code == 0, err
    assert (tmp_path / "cmp.png").stat().st_size > 20_000
    code, out, err = run_cli(["plot", d / "phi.h5", "-o", tmp_path / "no.png", "--fields", "phi",
                              "--reference", d / "phi.h5", "--species", "all"], capsys)
    assert code == 0
    code, out, err = run_cli(["plot", d / "truth.h5", "-o", tmp_path / "bad.png", "--fields", "flux",
                              "--reference", d / "phi.h5"], capsys)
    assert code == 2 and "'flux' is not in the reference" in err and not (tmp_path / "bad.png").exists()


def _bad_cases(d, tmp):
    short = tmp / "short.txt"
    np.savetxt(short, np.column_stack([np.linspace(0, 100, 11), np.full(11, 1.2)]))
    narrow = Profiles.load(d / "phi.h5")
    keep = narrow.y < 15
    Profiles(narrow.y[keep], narrow.gamma, {"all": {"phi": narrow.field("phi")[keep]}}, narrow.attrs).save(
        tmp / "narrow.h5")
    return [
        (["flux", tmp / "narrow.h5", "--from", "phi", "-o", tmp / "o.h5"], "contain neither"),
        (["flux", d / "phi.h5", "--from", "phi", "--asymmetric", "-o", tmp / "o.h5"], "declared asymmetric"),
        (["flux", d / "phi.h5", "--from", "phi", "--bulk-velocity", short, "-o", tmp / "o.h5"],
         "covers strains [0, 100]"),
        (["flux", d / "phi.h5", "--from", "phi", "--bulk-velocity", "fast", "-o", tmp / "o.h5"], "--bulk-velocity"),
        (["recover", d / "truth.h5", "--boundary-stress", short, "-o", tmp / "o.h5"], "covers strains [0, 100]"),
        (["calibrate", d / "phi.h5", "--fit", "eps_ab", "-o", tmp / "o.toml"], "no parameter 'eps_ab'"),
        (["calibrate", d / "phi.h5", "--fit", "K_n", "--model", "howard", "-o", tmp / "o.toml"], "bidisperse"),
        (["calibrate", d / "phi.h5", "--fit", "K_n", "-o", tmp / "o.h5"], "allowed file types: .toml"),
        (["flux", d / "phi.h5", "--from", "phi", "--smoother", "fe", "--selection", "discrepancy",
          "--lam", "-1", "-o", tmp / "o.h5"], "--lam -1.0"),
    ]


def test_bad_phi_route_inputs_are_one_line_errors_that_write_nothing(measured, tmp_path, capsys):
    """Item 6: windows without an anchor, tables that miss strains, fits the model cannot do."""
    d, _ = measured
    work = tmp_path / "work"
    work.mkdir()
    cases = _bad_cases(d, work)
    before_d, before_w = digest(d), digest(work)
    for args, needle in cases:
        code, out, err = run_cli(args, capsys)
        assert code == 2, (args, err)
        assert err.count("\n") == 1 and err.startswith("suspflow: error: ") and needle in err, (needle, err)
        assert "Traceback" not in err
    assert digest(d) == before_d and digest(work) == before_w


SCENE_HEAD = "[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n"


@pytest.mark.parametrize("body,needle", [
    ("[data]\nsource = 'sbm'\nwindow = [5.0, 50.0, 1.0, 200.0]\n", "window"),
    ("[data]\nsource = 'sbm'\nfields = ['flux']\n", "includes \"phi\""),
    ("[data]\nsource = 'sbm'\n[flux]\nbulk_velocity = 'nosuch.txt'\n", "bulk_velocity"),
    ("[data]\nsource = 'sbm'\n[flux]\nprior = 'calibrated'\n", "only with a [calibrate] stage"),
    ("[data]\nsource = 'sbm'\n[calibrate]\nfit = ['eps_ab']\n", "no such parameter"),
    ("[data]\nsource = 'sbm'\n[calibrate]\nfit = ['K_n', 'K_n']\n", "distinct"),
    ("[data]\n[recover]\nreference = 'truth'\n", "only after a [data] stage with source = \"sbm\""),
    ("[data]\nsource = 'sbm'\n[recover]\nboundary_stress = 'sometimes'\n", "boundary_stress"),
])
def test_bad_phi_route_scenes(tmp_path, capsys, body, needle):
    scene = tmp_path / "bad.toml"
    scene.write_text(SCENE_HEAD + body)
    code, out, err = run_cli(["run", scene, "-o", tmp_path / "out"], capsys)
    assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "out").exists()


def test_phi_only_scene_runs_end_to_end(tmp_path, capsys):
    """The shipped scene: measurement -> calibrate -> flux -> FE and GNN recovery, judged against the truth."""
    code, out, err = run_cli(["run", ROOT / "cases" / "phi_only_mono.toml", "-o", tmp_path / "po", "-q"], capsys)
    assert code == 0, err
    rec = Profiles.load(tmp_path / "po" / "recover.h5").attrs["recovery"]
    assert rec["judged_against"] == "reference"
    assert rec["rel_rms_sigma22_all"] < 0.15 and rec["sign_errors_all"] == 0
    assert "FE vs GNN" in out
    assert (tmp_path / "po" / "recover.png").stat().st_size > 20_000
    assert (tmp_path / "po" / "calibrate.toml").is_file() and (tmp_path / "po" / "data_truth.h5").is_file()
