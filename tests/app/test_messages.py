"""What the commands tell a user: up-front cost, progress in logs, errors that say what to do next,
and the command line's own conventions (help, --version, -q, flag names)."""

import math

import numpy as np
import pytest

from app_cli import ROOT, run_cli, snapshot


# ----------------------------------------------------------------------------- cost up front
def test_cost_estimate_of_the_paper_scene(capsys):
    """The paper-sized FCM scene says its size and wall time at `check`, from the stated rate."""
    from particles.fcm.planning import STRESSLET_RATE, estimate_cost
    from suspflow.scenes import load_scene
    from suspflow.stages.particles import config_from_scene

    cfg = config_from_scene(load_scene(ROOT / "cases" / "paper_mono_fcm.toml"))
    est = estimate_cost(cfg)
    u = 0.0288 * 40.0 ** 2 / 12 / (1 + 2.5 * 0.4 + 5.2 * 0.16)
    assert est.particles == 6875
    assert est.steps == math.ceil(600 * 20 / (4e-3 * u))
    assert est.seconds == pytest.approx(6875 * est.steps / STRESSLET_RATE)
    code, out, err = run_cli(["check", ROOT / "cases" / "paper_mono_fcm.toml"], capsys)
    assert code == 0
    lines = out.splitlines()
    assert lines[1].startswith("particles: cost estimate: N = 6875 particles, about 2.21e6 steps to strain 600")
    assert "wall time about 7.7 days" in lines[1] and "on one thread" in lines[1]
    assert "an estimate" in lines[2] and "2.3e4 particle-steps/s measured with stresslets" in lines[2]


def test_cost_estimate_scales_with_the_model():
    from particles.fcm.planning import estimate_cost
    from suspflow.scenes import load_scene
    from suspflow.stages.particles import config_from_scene
    import dataclasses

    cfg = config_from_scene(load_scene(ROOT / "cases" / "gap_mono_fcm.toml"))
    stress = estimate_cost(cfg)
    mono = estimate_cost(dataclasses.replace(cfg, effects=("walls", "contact")))
    lub = estimate_cost(dataclasses.replace(cfg, effects=("walls", "contact", "stresslets", "lubrication")))
    assert stress.particles == 382
    # monopoles: mu_r = 1, so the strain grows faster (fewer steps) and each step costs half
    assert mono.steps == pytest.approx(stress.steps / (1 + 2.5 * 0.4 + 5.2 * 0.16), rel=1e-4)
    assert mono.rate == pytest.approx(2 * stress.rate)
    assert lub.rate == pytest.approx(stress.rate / 4.5)
    assert estimate_cost(cfg, steps=10).steps == 10


def test_check_of_a_scene_without_particles_prints_no_estimate(capsys):
    code, out, _ = run_cli(["check", ROOT / "cases" / "quickstart.toml"], capsys)
    assert code == 0 and "cost estimate" not in out


def _tiny_scene(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text("[channel]\nH_y = 10.0\nL_x = 10.0\nL_z = 10.0\nf_D = 0.1152\n[suspension]\nphi_B = 0.1\n"
                     "[particles]\neffects = [\"walls\", \"contact\"]\ndt = 4e-3\nstrain = 1.0\n")
    return scene


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_run_and_simulate_say_the_cost_before_starting(command, tmp_path, capsys, monkeypatch):
    """The estimate comes first on stderr, just before the run's progress (after every check has
    passed: a command refused by its stage stays one line)."""
    import sys

    import suspflow.pipeline as pipeline
    from suspflow.schema import SceneError

    def fake_stage(scene, name, out, progress=True, **kw):
        if "refuse" in str(out):
            raise SceneError("refused by the stage")
        sys.stderr.write("progress 0%\n")
        return []
    monkeypatch.setattr(pipeline, "run_stage", fake_stage)
    args = [command, _tiny_scene(tmp_path), "-o", tmp_path / "o"] + (["--steps", "5"] if command == "simulate" else [])
    code, out, err = run_cli(args, capsys)
    assert code == 0
    lines = err.splitlines()
    assert lines[0].startswith("particles: cost estimate: N = 24 particles, ")
    if command == "simulate":
        assert "5 steps (the step limit; strain about 0.00384)" in lines[0]
    else:
        assert "about 1303 steps to strain 1" in lines[0]
    assert "an estimate" in lines[1] and lines[2] == "progress 0%"
    code, out, err = run_cli(args + ["-q"], capsys)
    assert code == 0 and "cost estimate" not in err
    args[3] = tmp_path / "refuse"
    code, out, err = run_cli(args, capsys)
    assert code == 2 and err == "suspflow: error: refused by the stage\n"


# ----------------------------------------------------------------------------- progress in logs
def test_a_log_gets_no_line_per_postfix():
    """MOR-Physics sets the loss as postfix at each validation: off a terminal that is no line of its own."""
    import io

    from continuum.progress import progress_bar

    log = io.StringIO()
    bar = progress_bar(200, stream=log, desc="MOR-Physics", unit="step")
    for i in range(200):
        bar.set_postfix(loss=f"{1.0 / (i + 1):.2e}")
        bar.set_postfix_str(f"step {i}")
        bar.update(1)
    bar.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and "0/200" in lines[0] and "200/200" in lines[1] and "step 199" in lines[1]


def test_learn_logs_a_start_and_an_end_line_not_one_per_validation(tmp_path, capsys):
    from continuum.sbm import SBMParams, solve_forward

    data = tmp_path / "a.h5"
    solve_forward(SBMParams(phi_B=0.4), y=np.linspace(0, 40, 41), gamma=np.linspace(20, 200, 8)).save(data)
    code, out, err = run_cli(["learn", "mor", data, "-o", tmp_path / "m.pt", "--width", 8, "--depth", 2,
                              "--steps", 60, "--validate-every", 2], capsys)
    assert code == 0, err
    bar = [ln for ln in err.splitlines() if ln.startswith("MOR-Physics")]
    assert len(bar) == 2 and "0/60" in bar[0] and "60/60" in bar[1] and "validation=" in bar[1]


class _FakeGNN:
    estimates = [2.14]

    def __init__(self, tol):
        self.report = {"stopped": dict(bases=1, of=3, early=True, rel_energy_error=3.98e-5),
                       "bases": [dict(rel_energy_error=3.98e-5)]}


def test_gnn_bar_finishes_when_tol_is_met_and_names_the_relative_energy_error(monkeypatch, capsys):
    import inverse.gnn
    from suspflow.stages import recover

    def fake(problem, progress=None, **kw):
        progress(dict(basis=1, width=20, estimate=2.14, rel_energy_error=3.98e-5, seconds=1.0, n_bases=3))
        return _FakeGNN(kw["tol"])
    monkeypatch.setattr(inverse.gnn, "recover_gnn", fake)
    recover._recover_gnn(None, {"n_bases": 3, "tol": 1e-3, "epochs": 10}, progress=True)
    err = capsys.readouterr().err
    bar = [ln for ln in err.splitlines() if ln.startswith("GNN bases")]
    assert "relative energy error 3.98e-05" in bar[1] and "2.14" not in err
    assert "100%" in bar[-1] and "1/1" in bar[-1] and "met tol = 0.001 after 1 of 3 bases" in bar[-1]
    assert "33%" not in bar[-1]


def test_gnn_summary_reports_what_tol_is_compared_with():
    from suspflow.stages.recover import _gnn_stop, report_lines

    report = {"method": "gnn", "species": ["all"], "window": [5, 35, 20, 200], "hindrance": "richardson-zaki",
              "estimates": [2.14], "n_bases": 1, "rel_energy_errors": [3.98e-5], "tol": 1e-3,
              "gnn_stopped": dict(bases=1, of=3, early=True, rel_energy_error=3.98e-5)}
    text = "\n".join(report_lines(report))
    assert "GNN: relative energy error 3.98e-05 after 1 of 3 bases (met tol = 0.001)" in text
    assert "per-basis relative energy errors (what tol is compared with): 3.98e-05" in text
    assert _gnn_stop(report) == "relative energy error 3.98e-05 after 1 of 3 bases (met tol = 0.001)"
    report["gnn_stopped"] = dict(bases=3, of=3, early=False, rel_energy_error=0.002)
    assert _gnn_stop(report) == "relative energy error 0.002 after 3 of 3 bases (the full schedule; tol = 0.001 not met)"


def test_quickstart_compare_line_has_no_absolute_estimate_beside_tol():
    import types

    from suspflow.stages.recover import compare_lines

    class Sol:
        def __init__(self, v):
            self.v = v

        def evaluate(self, Y, G):
            return np.full(Y.shape, self.v)
    res = types.SimpleNamespace(y=np.linspace(5, 35, 4), gamma=np.linspace(20, 200, 3))
    fe = {"method": "fe", "wall_time": 0.4}
    gnn = {"method": "gnn", "wall_time": 19.0, "estimates": [2.14], "n_bases": 1, "tol": 1e-3,
           "gnn_stopped": dict(bases=1, of=3, early=True, rel_energy_error=3.98e-5)}
    text = "\n".join(compare_lines(res, fe, Sol(1.0), gnn, Sol(1.001)))
    assert "gnn: relative energy error 3.98e-05 after 1 of 3 bases (met tol = 0.001)" in text
    assert "final error estimate" not in text and "2.14" not in text


# ----------------------------------------------------------------------------- errors that say what to do next
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Profiles with every field, a phi-only file, its table, a phi + flux file, a trajectory."""
    from continuum.profiles import Profiles

    d = tmp_path_factory.mktemp("msg")
    y, g = np.linspace(0.0, 40.0, 41), np.linspace(0.0, 200.0, 21)
    Y, G = np.meshgrid(y, g, indexing="ij")
    phi = 0.4 + 0.05 * np.cos(np.pi * Y / 40.0) * (1 - np.exp(-G / 50.0))
    attrs = {"H_y": 40.0, "f_D": 0.0288, "sigma_w": 0.576}
    Profiles(y, g, {"all": {"phi": phi}}, dict(attrs)).save(d / "phi.h5")
    Profiles(y, g, {"all": {"phi": phi}}, dict(attrs)).to_csv(d / "phi.csv")
    Profiles(y, g, {"all": {"phi": phi, "flux": 0 * phi}}, dict(attrs)).save(d / "flux.h5")
    # phi only, measured inside y in [6, 34]: the default MOR window [5, 35] is not covered
    yi = np.linspace(6.0, 34.0, 29)
    Profiles(yi, g, {"all": {"phi": np.full((29, 21), 0.4)}}, dict(attrs)).save(d / "inner.h5")
    import h5py

    (d / "run").mkdir()
    with h5py.File(d / "run" / "trajectory.h5", "w") as f:
        f.create_group("h5md")
        f.create_group("particles")
    return d


def _error(args, capsys):
    code, out, err = run_cli(args, capsys)
    assert code == 2 and out == "" and len(err.splitlines()) == 1, err
    assert err.startswith("suspflow: error: ")
    return err.strip()


def test_a_table_where_profiles_are_expected_names_import(files, tmp_path, capsys):
    err = _error(["recover", files / "phi.csv", "-o", tmp_path / "r.h5"], capsys)
    assert "phi.csv: not an HDF5 file: it is a table" in err
    assert f"`suspflow import {files / 'phi.csv'} -o phi.h5`" in err
    err = _error(["export", files / "phi.csv", "-o", tmp_path / "r.xdmf"], capsys)
    assert "suspflow import" in err


def test_a_scene_input_that_is_a_table_names_data_and_import(files, tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(f'[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[recover]\ninput = "{files / "phi.csv"}"\n')
    err = _error(["check", scene], capsys)
    assert "it is a table: name it in a [data] section" in err and "suspflow import" in err


def test_recover_on_phi_only_data_names_flux_from_phi_and_the_file(files, tmp_path, capsys):
    err = _error(["recover", files / "phi.h5", "-o", tmp_path / "r.h5"], capsys)
    assert err == (f"suspflow: error: {files / 'phi.h5'}: has phi but no flux (all; fields: phi); allowed: profiles "
                   f"with phi and flux: make the flux from phi first, `suspflow flux {files / 'phi.h5'} --from phi -o "
                   f"{files / 'phi_flux.h5'}`, then recover that file")


def test_a_scenes_recover_stage_on_phi_only_data_says_the_same(files, tmp_path, capsys):
    """The scene path gives the command line's message, in the scene's words (not 'no field all/flux')."""
    scene = tmp_path / "s.toml"
    scene.write_text(f'[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[recover]\ninput = "{files / "phi.h5"}"\n')
    before = snapshot(tmp_path)
    code, _, err = run_cli(["run", scene, "-o", tmp_path / "out", "-q"], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith("suspflow: error: "), err
    assert f"{files / 'phi.h5'}: has phi but no flux (all; fields: phi)" in err
    assert f"`suspflow flux {files / 'phi.h5'} --from phi -o {files / 'phi_flux.h5'}`" in err
    assert "[flux] stage with source = 'phi'" in err
    assert snapshot(tmp_path) == before


def test_recover_without_stress_data_offers_the_closure(files, tmp_path, capsys):
    for extra in ([], ["--boundary-stress", "data"]):
        err = _error(["recover", files / "flux.h5", "-o", tmp_path / "r.h5"] + extra, capsys)
        assert "has no sigma22 for" in err and "--boundary-stress data" in err
        assert "allowed: --boundary-stress closure" in err
    assert not (tmp_path / "r.h5").exists()


def test_learn_on_phi_only_data_names_the_missing_fields_not_the_window(files, tmp_path, capsys):
    err = _error(["learn", "mor", files / "inner.h5", "-o", tmp_path / "m.pt"], capsys)
    assert "inner.h5: has no u_z and no sigma22 (fields: phi)" in err and "window" not in err


def test_window_in_the_form_the_help_shows_is_accepted():
    from suspflow.cli import build_parser

    p = build_parser()
    args = p.parse_args(["learn", "mor", "a.h5", "-o", "m.pt", "--window", "[5, 35, 20, 200]"])
    assert args.window == [5.0, 35.0, 20.0, 200.0]
    args = p.parse_args(["recover", "a.h5", "-o", "r.h5", "--window", "(5, 35, 20, 200)", "--mesh", "[32x16]"])
    assert args.window == [5.0, 35.0, 20.0, 200.0] and args.mesh == [32, 16]


def test_export_of_a_trajectory_points_to_the_profiles(files, tmp_path, capsys):
    err = _error(["export", files / "run" / "trajectory.h5", "-o", tmp_path / "t.csv"], capsys)
    assert "it is an FCM trajectory (H5MD)" in err and "profiles.h5" in err
    (files / "run" / "profiles.h5").write_bytes((files / "phi.h5").read_bytes())
    err = _error(["export", files / "run" / "trajectory.h5", "-o", tmp_path / "t.csv"], capsys)
    assert f"use {files / 'run' / 'profiles.h5'}, the run's averaged profiles" in err


def test_argument_errors_have_one_prefix(capsys):
    err = _error(["recover", "a.h5", "-o", "r.h5", "--mesh", "3xb"], capsys)
    assert err == ("suspflow: error: recover: argument --mesh: '3xb': allowed: x-separated int values, e.g. 64x32")
    err = _error(["learn", "mor", "a.h5", "-o", "m.pt", "--window", "5,a"], capsys)
    assert err.count("suspflow") == 1 and err.startswith("suspflow: error: learn: argument --window")


# ----------------------------------------------------------------------------- the command line's conventions
def test_version(capsys):
    from importlib import metadata

    with pytest.raises(SystemExit) as exc:
        run_cli(["--version"], capsys)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"suspflow {metadata.version('suspflow')} (") and "suspflow)" in out


def test_bare_suspflow_shows_the_help_and_exits_0(capsys):
    code, out, err = run_cli([], capsys)
    assert code == 0 and err == ""
    assert out.startswith("usage: suspflow") and "recover" in out and "suspflow COMMAND --help" in out


def test_every_command_has_a_description_and_q(capsys):
    from suspflow.cli import COMMANDS, build_parser

    sub = build_parser()._subparsers._group_actions[0].choices
    assert set(sub) == set(COMMANDS)
    for name, parser in sub.items():
        text = parser.format_help()
        assert parser.description and len(parser.description) > 60, name
        assert "-q, --quiet" in text, name


def test_plot_of_a_table_or_a_trajectory_says_what_to_use(tmp_path, capsys):
    (tmp_path / "t.csv").write_text("y,gamma,phi\n0,0,0.4\n1,0,0.4\n0,1,0.4\n1,1,0.4\n")
    code, _, err = run_cli(["plot", tmp_path / "t.csv", "-o", tmp_path / "p.png"], capsys)
    assert code == 2 and err.count("\n") == 1 and "suspflow import" in err, err
    assert not (tmp_path / "p.png").exists()


def test_q_on_check_leaves_the_verdict_only(capsys):
    code, out, err = run_cli(["check", ROOT / "cases" / "paper_mono_fcm.toml", "-q"], capsys)
    assert code == 0 and out.splitlines() == [f"{ROOT / 'cases' / 'paper_mono_fcm.toml'}: valid; stages: particles"]


def test_distinct_flag_names_and_old_spellings_as_hidden_aliases():
    from suspflow.cli import build_parser

    p = build_parser()
    sub = p._subparsers._group_actions[0].choices
    cases = [("recover", "--first-basis-width", "--width", "width0", "8"),
             ("recover", "--model-scene", "--model", "model", "FIT.toml"),
             ("flux", "--first-basis-width", "--width0", "width0", "8"),
             ("flux", "--model-scene", "--model", "model", "FIT.toml"),
             ("flux", "--h-y", "--H-y", "H_y", "40"),
             ("calibrate", "--closure", "--model", "model", "boyer"),
             ("calibrate", "--phi-b", "--phi-B", "phi_B", "0.4"),
             ("learn", "--hidden-width", "--width", "width", "8"),
             ("import", "--h-y", "--H-y", "H_y", "40"),
             ("import", "--f-d", "--f-D", "f_D", "0.0288")]
    base = {"recover": ["recover", "a.h5", "-o", "r.h5"], "flux": ["flux", "a.h5", "-o", "r.h5", "--from", "phi"],
            "calibrate": ["calibrate", "a.h5", "-o", "f.toml", "--fit", "alpha"],
            "learn": ["learn", "mor", "a.h5", "-o", "m.pt"], "import": ["import", "t.csv", "-o", "o.h5"]}
    for command, new, old, dest, value in cases:
        help_text = sub[command].format_help()
        assert new in help_text and f"{old} " not in help_text.replace(new, ""), (command, new, old)
        default = getattr(p.parse_args(base[command]), dest)
        got = [getattr(p.parse_args(base[command] + [flag, value]), dest) for flag in (new, old)]
        assert got[0] == got[1] != default and str(got[0]).rstrip("0").rstrip(".") == value, (command, got)


@pytest.mark.parametrize("flag,value,shown", [("--h-y", "-40", "--h-y -40"), ("--H-y", "-40", "--H-y -40"),
                                              ("--f-d", "nan", "--f-d nan"), ("--f-D", "nan", "--f-D nan")])
def test_errors_name_the_flag_as_typed(flag, value, shown, tmp_path, capsys):
    table = tmp_path / "t.csv"
    table.write_text("y,gamma,phi\n0,0,0.4\n1,0,0.4\n0,1,0.4\n1,1,0.4\n")
    extra = ["--h-y", "40"] if flag.lower() == "--f-d" else []
    err = _error(["import", table, "-o", tmp_path / "o.h5", flag, value] + extra, capsys)
    assert err.startswith(f"suspflow: error: {shown}") and ": allowed" in err
