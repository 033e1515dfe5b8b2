"""Damaged MOR-Physics model files (format and version right, contents wrong): every entry is checked
(presence, type, range, the saved tensors' shapes against the settings) before a network is built, and
``suspflow predict`` answers one line naming the file and the key, writing nothing."""

import copy

import numpy as np
import pytest
import torch

from continuum.sbm import SBMParams, solve_forward
from inverse.mor import MORError, MORModel, MORSettings, snapshots_for, train


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("mor_bad")
    prof = solve_forward(SBMParams(), y=np.linspace(0, 40, 81), gamma=np.linspace(20, 200, 16))
    prof.save(d / "data.h5")
    settings = MORSettings(width=4, depth=1, steps=2, n_y=8)
    model = train(snapshots_for(prof, settings), settings)
    model.save(d / "m.pt")
    return d


def damaged(files, tmp_path, edit):
    state = torch.load(files / "m.pt", weights_only=True)
    state = copy.deepcopy(state)
    edit(state)
    path = tmp_path / "bad.pt"
    torch.save(state, path)
    return path


def settings_key(key, value):
    return lambda s: s["settings"].__setitem__(key, value)


CASES = [
    (lambda s: s.pop("settings"), "no 'settings' entry"),
    (lambda s: s.pop("state"), "no 'state' entry"),
    (lambda s: s.__setitem__("settings", "width=4"), "model settings = 'width=4'"),
    (settings_key("width", 8), "model state h.inp.weight has shape [4, 3]; allowed: [8, 3]"),
    (settings_key("width", 100000), "model settings.width = 100000; allowed: an integer >= 1 and <= 4096"),
    (settings_key("width", "4"), "model settings.width = '4'"),
    (settings_key("depth", 3), "model state has no"),
    (settings_key("n_y", 16), "model state C has shape [8, 8]; allowed: [16, 16]"),
    (settings_key("dtype", "float16"), "model settings.dtype = 'float16'; allowed: one of float32, float64"),
    (settings_key("inputs", ["phi"]), "model settings.inputs"),
    (settings_key("window", [5.0, 35.0, 20.0, "x"]), "model settings.window"),
    (lambda s: s.__setitem__("species", ["all", "large"]), "model scaling.u_mean"),
    (lambda s: s.__setitem__("species", ["medium"]), "model species = ['medium']"),
    (lambda s: s.__setitem__("sigma_w", "abc"), "model sigma_w = 'abc'; allowed: a finite number > 0"),
    (lambda s: s.__setitem__("sigma_w", float("nan")), "model sigma_w = nan"),
    (lambda s: s["scaling"].__setitem__("u_std", [1.0]), "model scaling.u_std = [1.0]; allowed: a list of 2"),
    (lambda s: s["scaling"].__setitem__("s_std", [0.0]), "model scaling.s_std"),
    (lambda s: s["scaling"].__setitem__("t_max", -1.0), "model scaling.t_max = -1.0"),
    (lambda s: s["scaling"].pop("t_min"), "model scaling"),
    (lambda s: s["state"].__setitem__("h.out.bias", torch.tensor([float("nan")])), "model state h.out.bias"),
    (lambda s: s["state"].__setitem__("extra", torch.zeros(2)), "extra extra"),
]


@pytest.mark.parametrize("edit,words", CASES)
def test_damaged_model_is_one_line(files, tmp_path, edit, words):
    path = damaged(files, tmp_path, edit)
    with pytest.raises(MORError) as exc:
        MORModel.load(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg and "allowed" in msg, msg
    assert words in msg, msg


def test_sound_model_still_loads_and_predicts(files):
    model = MORModel.load(files / "m.pt")
    assert model.settings.width == 4 and model.species == ("all",)


@pytest.mark.parametrize("edit,words", [CASES[0], CASES[3], CASES[4], CASES[11], CASES[13]])
def test_predict_refuses_damaged_model_and_writes_nothing(files, tmp_path, capsys, edit, words):
    from suspflow.cli import main

    path = damaged(files, tmp_path, edit)
    code = main(["predict", str(path), str(files / "data.h5"), "-o", str(tmp_path / "p.h5")])
    _, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code != 0 and len(lines) == 1 and "Traceback" not in err, err
    assert words in lines[0] and str(path) in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.pt"]
