"""[particles] stage: one-line errors for bad scenes before any work, and a tiny run."""

from pathlib import Path

import pytest

from suspflow.scenes import load_scene
from suspflow.schema import SceneError

BASE = """
[channel]
H_y = {H_y}
L_x = 10.0
L_z = 10.0
f_D = 0.1152
walls = {walls}

[suspension]
{suspension}

[particles]
{particles}
"""
MONO = 'kind = "monodisperse"\nphi_B = 0.4'


def scene(tmp_path, suspension=MONO, particles='effects = ["walls", "contact"]', H_y=10.0, walls="true"):
    path = tmp_path / "s.toml"
    path.write_text(BASE.format(suspension=suspension, particles=particles, H_y=H_y, walls=walls))
    return path


@pytest.mark.parametrize("kw,match", [
    (dict(particles='dt = 0.02'), r"\[particles\] dt = 0.02: allowed <= 0.00868"),
    (dict(suspension='kind = "monodisperse"\nphi_B = 0.6'), r"\[suspension\] phi_B = 0.6: allowed <= 0.54"),
    (dict(suspension='kind = "bidisperse"\nphi_B = 0.4\nlambda = 1.5\nbeta = 0.5'), r"\[suspension\] lambda = 1.5"),
    (dict(suspension='kind = "bidisperse"\nphi_B = 0.4\nlambda = 0.0\nbeta = 0.5'), r"\[suspension\] lambda = 0.0"),
    (dict(particles='effects = ["contact"]'), r"'walls' in effects exactly when"),
    (dict(particles='effects = ["contact", "friction"]'), r"\[particles\] effects"),
    (dict(particles='stepz = 3'), r"unknown key 'stepz'"),
    (dict(particles='contact_scheme = "implicit"'), r"\[particles\] contact_scheme = .implicit.: allowed .*imex"),
    (dict(particles='planner = "fast"'), r"\[particles\] planner = .fast.: allowed .*wisdom.*estimate.*measure"),
])
def test_bad_scenes_are_one_line_errors(tmp_path, kw, match):
    with pytest.raises(SceneError, match=match) as exc:
        load_scene(scene(tmp_path, **kw))
    assert "\n" not in str(exc.value)
    assert str(tmp_path / "s.toml") in str(exc.value)
    assert not (tmp_path / "out").exists()


def test_shipped_scenes_validate():
    cases = sorted(Path(__file__).parents[2].joinpath("cases").glob("*_fcm.toml"))
    names = {c.stem for c in cases}
    assert {"paper_mono_fcm", "paper_bi_beta025_fcm", "paper_bi_beta050_fcm", "paper_bi_beta075_fcm",
            "small_mono_fcm", "small_bi_fcm"} <= names
    for c in cases:
        load_scene(c)


def test_stage_run_writes_profiles(tmp_path):
    from suspflow.pipeline import run_stage

    s = load_scene(scene(tmp_path, particles='effects = ["walls", "contact"]\noutput_every = 0.005\ndt = 4e-3'))
    lines = run_stage(s, "particles", tmp_path / "particles", progress=False, steps=40)
    assert any(l.startswith("particle-steps/s: ") for l in lines)
    assert (tmp_path / "particles" / "profiles.h5").exists()
    from continuum.profiles import Profiles
    prof = Profiles.load(tmp_path / "particles" / "profiles.h5")
    assert prof.field("phi").shape[1] >= 2
