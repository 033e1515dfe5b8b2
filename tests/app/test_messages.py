"""What the commands tell a user: up-front cost, progress in logs, errors that say what to do next,
and the command line's own conventions (help, --version, -q, flag names)."""

import math

import numpy as np
import pytest

from app_cli import ROOT, run_cli


# ----------------------------------------------------------------------------- cost up front
def test_cost_estimate_of_the_paper_scene(capsys):
    """The paper-sized FCM scene says its size and wall time at `check`, from the stated rate."""
    from particles.planning import STRESSLET_RATE, estimate_cost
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
    from particles.planning import estimate_cost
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
    import suspflow.pipeline as pipeline

    started = []

    def fake_stage(scene, name, out, progress=True, **kw):
        started.append(capsys.readouterr().err)      # what was printed before any work
        return []
    monkeypatch.setattr(pipeline, "run_stage", fake_stage)
    args = [command, _tiny_scene(tmp_path), "-o", tmp_path / "o"] + (["--steps", "5"] if command == "simulate" else [])
    code, out, err = run_cli(args, capsys)
    assert code == 0 and started
    first = started[0].splitlines()[0]
    assert first.startswith("particles: cost estimate: N = 24 particles, ")
    if command == "simulate":
        assert "5 steps (the step limit; strain about 0.00384)" in first
    else:
        assert "about 1303 steps to strain 1" in first
    assert "an estimate" in started[0]
    code, out, err = run_cli(args + ["-q"], capsys)
    assert code == 0 and "cost estimate" not in started[-1]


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
