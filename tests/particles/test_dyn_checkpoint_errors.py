"""A damaged checkpoint (or the trajectory it counts frames of) is refused before any work with a
one-line RunError naming the key, what is wrong and what is allowed; the run folder stays byte for
byte as it was. Each case damages a copy of one small run folder made once per module."""

import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from dyn_doubles import FD_CONFIG, free_draining
from particles.motion.dynamics import SimConfig, simulate
from particles.errors import RunError

ROOT = Path(__file__).resolve().parents[2]
CFG = SimConfig(**FD_CONFIG)
STEPS = 30          # two frames; a checkpoint with v_prev, disp_prev, nlist_reference and stresslet_guess


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("fd_run") / "run"
    simulate(CFG, out, steps=STEPS, progress=False, mobility_factory=free_draining)
    return out


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _replace(key, make):
    def damage(f):
        value = make(f[key][()]) if key in f else make(None)
        del f[key]
        if value is not None:
            f[key] = value
    return damage


def _put(key, make):
    def damage(f):
        if key in f:
            del f[key]
        f[key] = make(f["positions"].shape[0])
    return damage


def _attr(key, value):
    def damage(f):
        if value is None:
            del f.attrs[key]
        else:
            f.attrs[key] = value
    return damage


def _at(a, index, value):
    a = np.array(a)
    a[index] = value
    return a


# (case, damage of checkpoint.h5, pattern the one-line message matches: the key and what is allowed)
CASES = [
    ("position_nan", _replace("positions", lambda a: _at(a, (3, 0), np.nan)),
     r"positions is not finite \(nan at \(3, 0\)\); allowed: finite \(\d+, 3\)"),
    ("position_inf", _replace("positions", lambda a: _at(a, (0, 2), np.inf)), r"positions is not finite"),
    ("positions_too_few", _replace("positions", lambda a: a[:10]), r"positions of shape \(10, 3\); allowed: \(\d+, 3\)"),
    ("positions_missing", _replace("positions", lambda a: None), r"array positions is missing"),
    ("positions_integer", _replace("positions", lambda a: a.astype(np.int64)), r"positions of dtype int64; allowed: real"),
    ("positions_one_point", _replace("positions", lambda a: np.full_like(a, 5.0)),
     r"positions has particles 0 and 1 at the same centre .*; allowed: distinct centres"),
    ("position_y_far", _replace("positions", lambda a: _at(a, (3, 1), 1e6)),
     r"positions has y = 1e\+06 \(particle 3\) outside the walls; allowed: 0 <= y <= H_y = 10"),
    ("position_y_below", _replace("positions", lambda a: _at(a, (0, 1), -0.5)), r"positions has y = -0.5 .*allowed: 0 <= y"),
    ("position_x_outside", _replace("positions", lambda a: _at(a, (1, 0), 25.0)),
     r"positions has x = 25 \(particle 1\) outside the box; allowed: 0 <= x <= L_x = 10"),
    ("pair_overlap", _replace("positions", lambda a: _at(a, 1, [(a[0, 0] + 0.6) % 10.0, a[0, 1], a[0, 2]])),
     r"positions: particles 0 and 1 overlap by 1.4 a_L \(centre distance 0.6\); allowed: centre distances "
     r"of at least 0.9 \(a_i \+ a_j\)"),
    ("sphere_in_wall", _replace("positions", lambda a: _at(a, (3, 1), 0.5)),
     r"positions: particle 3 \(y = 0.5, radius 1\) reaches 0.5 a_L into the lower wall; allowed: centre-wall "
     r"distances of at least 0.9 a_i"),
    ("images_shape", _replace("images", lambda a: a[:, :2]), r"images of shape \(\d+, 2\); allowed: \(\d+, 3\)"),
    ("images_float", _replace("images", lambda a: a.astype(np.float64)), r"images of dtype float64; allowed: integer"),
    ("images_y", _replace("images", lambda a: _at(a, (0, 1), 2)), r"images has nonzero y image counts"),
    ("radii_shape", _replace("radii", lambda a: a[:-1]), r"radii of shape"),
    ("species_other", _replace("species", lambda a: a + 1), r"species differ from the scene's composition"),
    ("v_prev_nan", _replace("v_prev", lambda a: _at(a, (2, 2), np.nan)), r"v_prev is not finite"),
    ("v_prev_shape", _replace("v_prev", lambda a: a.T), r"v_prev of shape \(3, \d+\); allowed: \(\d+, 3\)"),
    ("disp_prev_missing", _replace("disp_prev", lambda a: None), r"has v_prev without disp_prev; allowed: both"),
    ("disp_prev_inf", _replace("disp_prev", lambda a: _at(a, (0, 0), -np.inf)), r"disp_prev is not finite"),
    ("nlist_reference_nan", _replace("nlist_reference", lambda a: _at(a, (0, 0), np.nan)), r"nlist_reference is not finite"),
    ("nlist_reference_outside", _replace("nlist_reference", lambda a: _at(a, (4, 2), -3.0)),
     r"nlist_reference has z = -3 \(particle 4\) outside the box"),
    ("stresslet_guess_shape", _put("stresslet_guess", lambda n: np.zeros((n, 5))),
     r"stresslet_guess of shape \(\d+, 5\); allowed: \(\d+, 3, 3\)"),
    ("stresslet_guess_nan", _put("stresslet_guess", lambda n: np.full((n, 3, 3), np.nan)), r"stresslet_guess is not finite"),
    ("lubrication_guess_nan", _put("lubrication_guess", lambda n: np.full((2, n, 3, 3), np.nan)),
     r"lubrication_guess of shape \(2, \d+, 3, 3\), not finite; allowed: \(k, \d+, 3, 3\) finite"),
    ("lubrication_start_shape", _put("lubrication_start", lambda n: np.zeros(5)),
     r"lubrication_start of shape \(5,\); allowed: \(\d+,\) finite"),
    ("warm_reference_alone", _put("warm_reference_stresslets", lambda n: np.zeros((1, n, 5))),
     r"warm_reference_stresslets, _strain, _age, _positions of shapes"),
    ("level_huge", _attr("level", 10**6), r"attribute level = 1000000; allowed: an integer from 0 to max_subdivisions = 8"),
    ("level_negative", _attr("level", -1), r"attribute level = -1; allowed: an integer >= 0"),
    ("strain_missing", _attr("strain", None), r"attribute strain is missing; allowed: a checkpoint with the attributes"),
    ("strain_nan", _attr("strain", np.nan), r"attribute strain = nan; allowed: a finite real number"),
    ("strain_text", _attr("strain", "0.1"), r"attribute strain = '0.1'; allowed: a finite real number"),
    ("step_negative", _attr("step", -5), r"attribute step = -5; allowed: an integer >= 0"),
    ("step_fraction", _attr("step", 3.5), r"attribute step = 3.5; allowed: an integer >= 0"),
    ("step_missing", _attr("step", None), r"attribute step is missing"),
    ("frames_negative", _attr("frames", -1), r"attribute frames = -1; allowed: an integer >= 0"),
    ("frames_above_steps", _attr("frames", STEPS + 2), rf"attribute frames = {STEPS + 2} at step {STEPS}; allowed: at most"),
    ("frames_beyond_trajectory", _attr("frames", STEPS + 1),
     rf"trajectory.h5: particles/all/position/step holds \d+ frames, the checkpoint counts {STEPS + 1}"),
    ("substeps_negative", _attr("substeps", -3), r"attribute substeps = -3; allowed: an integer >= 0"),
    ("time_nan", _attr("time", np.nan), r"attribute time = nan; allowed: a finite real number"),
    ("time_negative", _attr("time", -1.0), r"attribute time = -1.0 at step \d+; allowed: time >= 0"),
    ("dt_prev_zero", _attr("dt_prev", 0.0), r"attribute dt_prev = 0.0 with v_prev; allowed: a step length in \(0, dt"),
    ("dt_prev_above_dt", _attr("dt_prev", 1.0), r"attribute dt_prev = 1.0 with v_prev; allowed"),
    ("next_output_nan", _attr("next_output", np.nan), r"attribute next_output = nan; allowed: a finite real number"),
    ("next_output_far", _attr("next_output", 1e9), r"attribute next_output = 1000000000.0 after trajectory.h5 frame \d+"),
    ("next_output_behind", _attr("next_output", -1.0), r"attribute next_output = -1.0 after .*; allowed: in \("),
    ("next_checkpoint_far", _attr("next_checkpoint", 1e300), r"attribute next_checkpoint = 1e\+300 at strain"),
    ("next_checkpoint_behind", _attr("next_checkpoint", 0.0), r"attribute next_checkpoint = 0.0 at strain"),
    ("strain_not_the_frames", lambda f: [f.attrs.__setitem__(k, v) for k, v in (("step", 0), ("time", 0.0), ("frames", 1))],
     r"attribute strain = .* at step 0, but trajectory.h5 frame 0 .*; allowed: the frame's strain 0.0"),
    ("parameters_not_object", _attr("parameters", "[1, 2]"), r"its parameters are not a JSON object"),
]


def _damage_trajectory(make):
    def damage(folder):
        with h5py.File(folder / "trajectory.h5", "r+") as f:
            make(f)
    return damage


TRAJECTORY_CASES = [
    ("strain_dataset_missing", _damage_trajectory(lambda f: f.__delitem__("observables/strain/value")),
     r"trajectory.h5: observables/strain/value is missing or not a data set"),
    ("velocity_particles", _damage_trajectory(lambda f: (f.__delitem__("particles/all/velocity/value"),
                                                         f.create_dataset("particles/all/velocity/value",
                                                                          data=np.zeros((5, 3, 3))))),
     r"trajectory.h5: particles/all/velocity/value of shape \(5, 3, 3\); allowed: \(frames, \d+, 3\)"),
    ("provenance_garbled", _damage_trajectory(lambda f: f["parameters"].attrs.__setitem__("provenance", "{not json")),
     r"trajectory.h5: parameters/provenance is not a JSON list"),
    ("trajectory_empty", lambda folder: (folder / "trajectory.h5").write_bytes(b""), r"trajectory.h5: missing or not HDF5"),
]


def _copy(run_folder, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(run_folder, folder)
    return folder


def _refused(folder, pattern):
    before = _files(folder)
    with pytest.raises(RunError, match=pattern) as err:
        simulate(CFG, folder, steps=STEPS + 20, progress=False, mobility_factory=free_draining)
    assert "\n" not in str(err.value)
    assert _files(folder) == before, "a refused resume changed the run folder"
    return str(err.value)


@pytest.mark.parametrize("case, damage, pattern", CASES, ids=[c[0] for c in CASES])
def test_a_damaged_checkpoint_is_a_one_line_error_and_changes_nothing(run_folder, tmp_path, case, damage, pattern):
    folder = _copy(run_folder, tmp_path)
    with h5py.File(folder / "checkpoint.h5", "r+") as f:
        damage(f)
    message = _refused(folder, pattern)
    assert str(folder / "checkpoint.h5") in message or "trajectory.h5" in message


@pytest.mark.parametrize("case, damage, pattern", TRAJECTORY_CASES, ids=[c[0] for c in TRAJECTORY_CASES])
def test_a_damaged_trajectory_is_refused_before_it_is_opened(run_folder, tmp_path, case, damage, pattern):
    folder = _copy(run_folder, tmp_path)
    damage(folder)
    assert "allowed" in _refused(folder, pattern)


def test_the_undamaged_copy_resumes(run_folder, tmp_path):
    """The checks refuse nothing a run wrote: the copy resumes, and its resumed checkpoint resumes too."""
    folder = _copy(run_folder, tmp_path)
    lines = simulate(CFG, folder, steps=STEPS + 20, progress=False, mobility_factory=free_draining)
    assert lines[1].startswith(f"resumed at step {STEPS}")
    lines = simulate(CFG, folder, steps=STEPS + 400, progress=False, mobility_factory=free_draining)
    assert lines[1].startswith(f"resumed at step {STEPS + 20}")


# --- through the command line (the fuzzing pass's recipe): exit 2, a single stderr line, nothing changed

@pytest.fixture(scope="module")
def cli_folder(tmp_path_factory):
    from suspflow.cli import main

    out = tmp_path_factory.mktemp("cli_run") / "run"
    assert main(["simulate", str(ROOT / "cases" / "small_mono_fcm.toml"), "-o", str(out), "--steps", "4", "-q"]) == 0
    return out


CLI_CASES = [c for c in CASES if c[0] in ("pair_overlap", "sphere_in_wall", "position_nan", "positions_too_few", "positions_one_point", "position_y_far",
                                          "level_huge", "strain_missing", "strain_nan", "step_negative")]


@pytest.mark.parametrize("case, damage, pattern", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_the_command_line_prints_one_line(cli_folder, tmp_path, capsys, case, damage, pattern):
    from suspflow.cli import main

    folder = _copy(cli_folder, tmp_path)
    with h5py.File(folder / "checkpoint.h5", "r+") as f:
        damage(f)
    before = _files(folder)
    capsys.readouterr()
    code = main(["simulate", str(ROOT / "cases" / "small_mono_fcm.toml"), "-o", str(folder), "--steps", "6", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and str(folder / "checkpoint.h5") in err, err
    assert re.search(pattern, err), err
    assert _files(folder) == before


def test_a_small_sphere_inside_a_large_one_is_refused(tmp_path):
    """Bidisperse: a small sphere moved into a large one's centre region is named as such."""
    cfg = SimConfig(**{**FD_CONFIG, "kind": "bidisperse", "lam": 0.5, "beta": 0.5})
    folder = tmp_path / "bi"
    simulate(cfg, folder, steps=5, progress=False, mobility_factory=free_draining)
    with h5py.File(folder / "checkpoint.h5", "r+") as f:
        radii, pos = f["radii"][()], f["positions"][()]
        big, small = int(np.flatnonzero(radii == 1.0)[0]), int(np.flatnonzero(radii == 0.5)[0])
        pos[small] = pos[big] + [0.2, 0.0, 0.0]
        pos[small, 0] %= cfg.L_x
        f["positions"][...] = pos
    before = _files(folder)
    with pytest.raises(RunError, match=rf"positions: particle {small} \(radius 0.5\) lies inside particle {big} "
                                       r"\(radius 1\) \(centre distance 0.2\); allowed"):
        simulate(cfg, folder, steps=10, progress=False, mobility_factory=free_draining)
    assert _files(folder) == before


def test_a_wisdom_file_is_read_as_data_only(tmp_path):
    """The run folder's fftw_wisdom.pkl is unpickled as plain data: a file naming a function (one
    crafted to run code on loading) or junk is a one-line RunError and nothing of it runs."""
    import os
    import pickle

    from particles.errors import RunError
    from particles.fcm.planning import read_wisdom

    class Crafted:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'ran'}",))

    for name, data, needle in (("crafted.pkl", pickle.dumps(Crafted()), "only a tuple of bytes is allowed"),
                               ("junk.pkl", b"x", "not an FFTW wisdom file"),
                               ("list.pkl", pickle.dumps([b"a"]), "(a list)")):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(RunError, match=re.escape(needle)) as err:
            read_wisdom(tmp_path / name)
        assert "\n" not in str(err.value) and "allowed" in str(err.value)
    assert not (tmp_path / "ran").exists()
    (tmp_path / "good.pkl").write_bytes(pickle.dumps((b"a", b"b", b"")))
    assert read_wisdom(tmp_path / "good.pkl") == (b"a", b"b", b"")
