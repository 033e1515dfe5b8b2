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
