"""[sbm] stage: scenes, validation before work, outputs; slow paper-size checks."""

from pathlib import Path

import numpy as np
import pytest

from continuum.profiles import Profiles
from continuum.sbm import ChannelSBM, SBMNumerics, SBMParams
from continuum.steady import steady_state
from suspflow.pipeline import run_stage
from suspflow.scenes import load_scene
from suspflow.schema import SceneError

CASES = Path(__file__).resolve().parents[2] / "cases"


@pytest.mark.parametrize("name", ["paper_mono", "paper_bi_beta025", "paper_bi_beta050", "paper_bi_beta075"])
def test_paper_scenes_hold_the_physics_defaults(name):
    scene = load_scene(CASES / f"{name}.toml")
    from suspflow.stages.sbm import build

    p, num, y, gamma = build(scene)
    assert (p.alpha, p.xi, p.K_n, p.phi_m, p.lambda_2, p.H_y, p.phi_B) == (5.0, 1.0, 0.75, 0.68, 0.8, 40.0, 0.4)
    assert gamma[-1] == 400.0
    if p.bidisperse:
        assert p.lam == 0.6 and p.hindrance == "shauly" and (p.eps_ab, p.eps_ba) == (0.0, 0.0)
        assert p.beta == {"paper_bi_beta025": 0.25, "paper_bi_beta050": 0.5, "paper_bi_beta075": 0.75}[name]


def _scene(tmp_path, body, susp='kind = "monodisperse"\nphi_B = 0.4'):
    path = tmp_path / "s.toml"
    path.write_text(f"[channel]\nH_y = 40.0\n[suspension]\n{susp}\n[sbm]\n{body}\n")
    return path


@pytest.mark.parametrize("body, susp, key", [
    ("", 'phi_B = 0.68', "phi_B"),
    ('closure = "boyer"', 'phi_B = 0.6', "phi_B"),
    ("eps_ab = 1.0\neps_ba = 1.0", 'kind = "bidisperse"\nphi_B = 0.4\nlambda = 0.6\nbeta = 0.5', "eps_ba"),
    ("eps_ab = 0.5", 'phi_B = 0.4', "eps_ab"),
    ('hindrance = "shauly"', 'phi_B = 0.4', "hindrance"),
    ("n_y = 1", 'phi_B = 0.4', "n_y"),
    ("xi = -1.0", 'phi_B = 0.4', "xi"),
])
def test_bad_scenes_are_one_line_errors(tmp_path, body, susp, key):
    with pytest.raises(SceneError) as exc:
        load_scene(_scene(tmp_path, body, susp))
    msg = str(exc.value)
    assert "\n" not in msg and key in msg and "s.toml" in msg


def test_stage_writes_profiles_and_png(tmp_path):
    path = _scene(tmp_path, "strain = 40.0\nn_strains = 5\nny_out = 41\nn_y = 16\nclosure = \"boyer\"\nK_s = 0.2",
                  'kind = "bidisperse"\nphi_B = 0.35\nlambda = 0.5\nbeta = 0.3')
    scene = load_scene(path)
    out = tmp_path / "o" / "sbm.h5"
    lines = run_stage(scene, "sbm", out, progress=False)
    assert out.is_file() and out.with_suffix(".png").is_file()
    prof = Profiles.load(out)
    assert prof.shape == (41, 5) and set(prof.species) == {"large", "small", "all"}
    assert prof.attrs["closure"] == "boyer" and prof.attrs["phi_mono_c"] == 0.59 and prof.attrs["lambda"] == 0.5
    assert any("volume drift" in ln for ln in lines)


# ----------------------------------------------------------------------------- slow
@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(), dict(kind="bidisperse", lam=0.6, beta=0.75)])
def test_paper_channel_long_time_limit_equals_steady_state(kw):
    p = SBMParams(**kw)
    st = steady_state(p, y=np.linspace(0, 40, 201))
    s = ChannelSBM(p, SBMNumerics(n_y=128, tol=1e-6))
    out, _, _ = s.integrate(np.array([6400.0]))
    P = s.probes(np.where(st.y > 20, 40 - st.y, st.y))[0]
    phi = np.stack([P @ ph for ph in s.split(out[-1])])
    assert np.max(np.abs(phi - st.phi)) < 1e-4


@pytest.mark.slow
def test_very_fine_mesh_is_stable_and_conservative():
    s = ChannelSBM(SBMParams(), SBMNumerics(n_y=4096, order=2))
    v0 = s.volumes(s.initial_state())
    out, _, _ = s.integrate(np.array([1.0, 100.0, 400.0]))
    assert np.all(np.isfinite(out))
    assert np.max(np.abs(s.volumes(out[-1]) / v0 - 1)) < 1e-10
