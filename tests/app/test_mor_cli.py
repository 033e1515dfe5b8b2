"""MOR-Physics through the command line and scenes: learn -> predict, the [learn] stage, one-line errors."""

import hashlib

import numpy as np
import pytest

from continuum.profiles import Profiles
from continuum.sbm import SBMParams, solve_forward
from app_cli import ROOT, run_cli


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("mor")
    for name, phi_B in (("a", 0.38), ("b", 0.42)):
        solve_forward(SBMParams(phi_B=phi_B), y=np.linspace(0, 40, 161), gamma=np.linspace(20, 200, 46)).save(d / f"{name}.h5")
    return d


def test_learn_then_predict(files, tmp_path, capsys):
    code, out, err = run_cli(["learn", "mor", files / "a.h5", files / "b.h5", "-o", tmp_path / "m.pt", "--width", 16,
                              "--depth", 3, "--steps", 400, "--test", files / "a.h5", "-q"], capsys)
    assert code == 0, err
    assert "RMSE / sigma_w" in out and "held out" in out
    assert (tmp_path / "m.png").stat().st_size > 20_000
    code, out, err = run_cli(["predict", tmp_path / "m.pt", files / "b.h5", "-o", tmp_path / "p.h5"], capsys)
    assert code == 0, err
    p = Profiles.load(tmp_path / "p.h5")
    e = np.sqrt(np.mean((p.field("sigma22_predicted") - p.field("sigma22")) ** 2)) / p.attrs["sigma_w"]
    assert e < 0.05 and p.y[0] >= 5 - 1e-9 and p.gamma[0] >= 20 - 1e-9


def test_bad_learn_and_predict_inputs(files, tmp_path, capsys):
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files.iterdir()}
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"xx")
    for args, needle in [
        (["learn", "mor", files / "a.h5", "-o", tmp_path / "m.h5"], "allowed file types: .pt"),
        (["learn", "mor", files / "nosuch.h5", "-o", tmp_path / "m.pt"], "no such file"),
        (["learn", "mor", files / "a.h5", "-o", tmp_path / "m.pt", "--depth", "-2"], "depth"),
        (["learn", "mor", files / "a.h5", "-o", tmp_path / "m.pt", "--split", "0.9,0.2,0.1"], "split"),
        (["learn", "mor", files / "a.h5", "-o", tmp_path / "m.pt", "--window", "0,45,20,200"], "do not cover"),
        (["predict", junk, files / "a.h5", "-o", tmp_path / "p.h5"], "not a readable"),
        (["predict", tmp_path / "none.pt", files / "a.h5", "-o", tmp_path / "p.h5"], "no such model file"),
    ]:
        code, out, err = run_cli(args, capsys)
        assert code == 2 and err.count("\n") == 1 and needle in err, (args, err)
        assert not (tmp_path / "m.pt").exists() and not (tmp_path / "p.h5").exists()
    assert before == {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files.iterdir()}


def test_learn_stage_of_a_scene(tmp_path, capsys):
    text = (ROOT / "cases" / "mor_sbm_bi.toml").read_text().replace("steps = 2000", "steps = 300").replace(
        "n_strains = 181", "n_strains = 61")
    scene = tmp_path / "mor.toml"
    scene.write_text(text)
    code, out, err = run_cli(["run", scene, "-o", tmp_path / "out", "-q"], capsys)
    assert code == 0, err
    assert (tmp_path / "out" / "learn.pt").is_file() and "large/small" not in err
    assert "RMSE / sigma_w (large, small)" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("depth = 4", "depth = -4"))
    code, out, err = run_cli(["check", bad], capsys)
    assert code == 2 and "[learn] depth" in err
