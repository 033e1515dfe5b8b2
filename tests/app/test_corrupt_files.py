"""The corrupted-file catalogue: 4 KiB blocks of zeros and of random bytes written at offsets spread
over every kind of file the project writes (profiles, trajectory and checkpoint .h5, MOR-Physics
and GNN .pt), then read by the command that reads that kind: ``export``, ``recover``, ``plot`` and
``predict`` (profiles), ``simulate`` resuming its run folder (trajectory, checkpoint), ``predict``
(MOR model). Each must end within 10 s in one line on stderr with exit status 2 and write nothing,
unless the damage left everything the file holds as it was (a block in unused bytes): then the
command may also succeed. The GNN file, which no command reads, is checked at the API
(``GNNResult.load``): an exception or the same networks, within 10 s, never a hang.

Every case runs in a forked child with a time limit, so that a library caught in a loop fails its
case instead of stopping the suite. The default suite runs a few offsets per kind; the slow one 20.
"""

from __future__ import annotations

import contextlib
import io
import multiprocessing
import os
import shutil
import subprocess
import sys
import time
import traceback

import h5py
import numpy as np
import pytest
import torch
from app_cli import ROOT, snapshot

from continuum.sbm import SBMParams, solve_forward
from suspflow.cli import main

BLOCK = 4096
LIMIT_S = 10.0
FCM_SCENE = ("[channel]\nH_y = 8.0\nL_x = 8.0\nL_z = 8.0\n[suspension]\nphi_B = 0.3\n"
             "[particles]\nstrain = 0.01\noutput_every = 0.005\ncheckpoint_every = 0.01\ninflation_steps = 2\n")


# ------------------------------------------------------------------------------ the files
MOR_MODEL = []      # the sound MOR-Physics model (set by the fixture), which predict reads profiles with


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """One sound file of each kind (and what reading it needs), written by suspflow itself."""
    d = tmp_path_factory.mktemp("sound")
    from inverse.gnn import BasisNetwork, GNNResult
    from inverse.mor import MORSettings, snapshots_for, train

    data = solve_forward(SBMParams(), y=np.linspace(0, 40, 81), gamma=np.linspace(20, 200, 16))
    data.save(d / "data.h5")
    shutil.copy(d / "data.h5", d / "profiles.h5")
    settings = MORSettings(width=4, depth=1, steps=2, n_y=8)
    train(snapshots_for(data, settings), settings).save(d / "mor.pt")
    MOR_MODEL[:] = [d / "mor.pt"]
    window = (5.0, 35.0, 20.0, 200.0)
    GNNResult([BasisNetwork(8, 1, window), BasisNetwork(6, 1, window)], [1.0, 0.5], species=("all",),
              window=window, estimates=[0.1, 0.01], errors=[1.0, 0.1, 0.01]).save(d / "gnn.pt")
    # a real run folder, made in another process: numba's threads are never started in this one,
    # so that the forked cases can run them
    (d / "fcm.toml").write_text(FCM_SCENE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    res = subprocess.run([sys.executable, "-m", "suspflow.cli", "simulate", str(d / "fcm.toml"), "-o",
                          str(d / "run"), "-q"], capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr
    with h5py.File(d / "run" / "checkpoint.h5", "r") as f:
        step = int(f.attrs["step"])
    # each command once on the sound files, so that the forked cases find their modules imported
    import particles.motion.dynamics  # noqa: F401  (imported, nothing compiled or started)

    (d / "warm").mkdir()
    with contextlib.redirect_stdout(io.StringIO()):
        for name in ("export", "recover", "predict"):
            assert main([str(a) for a in PROFILE_COMMANDS[name](d / "profiles.h5", d / "warm")]) == 0
            for f in (d / "warm").iterdir():
                f.unlink()
    return d, step


def _content(path):
    """Everything a reader can get from ``path``, for comparing a damaged file with the sound one:
    HDF5: every object's attributes (but variable-length ones) and data; .pt: the loaded objects."""
    if str(path).endswith(".pt"):
        state = torch.load(path, map_location="cpu", weights_only=True)

        def plain(x):
            if isinstance(x, torch.Tensor):
                return ("tensor", x.dtype, tuple(x.shape), x.numpy().tobytes())
            if isinstance(x, dict):
                return {k: plain(v) for k, v in x.items()}
            if isinstance(x, (list, tuple)):
                return [plain(v) for v in x]
            return x
        return plain(state)
    out = {}
    with h5py.File(path, "r", locking=False) as f:
        def visit(name, obj):
            attrs = {}
            for key in obj.attrs:
                dt = obj.attrs.get_id(key).dtype
                if h5py.check_vlen_dtype(dt) is None and dt.kind != "O":
                    value = np.asarray(obj.attrs[key])
                    if not value.dtype.hasobject:          # object references differ between openings
                        attrs[key] = value.tobytes()
            data = obj[()].tobytes() if isinstance(obj, h5py.Dataset) and obj.dtype.kind != "O" else None
            out[name] = (type(obj).__name__, attrs, data)
        visit("/", f)
        f.visititems(visit)
    return out


def _damage(path, offset, kind, seed):
    raw = bytearray(path.read_bytes())
    n = min(BLOCK, len(raw) - offset)
    raw[offset:offset + n] = bytes(n) if kind == "zeros" else np.random.default_rng(seed).bytes(n)
    path.write_bytes(bytes(raw))


def _offsets(size, count):
    return sorted({int(o) for o in np.linspace(0, size - 1, count)})


# ------------------------------------------------------------------------------ one case
def _child(conn, args, root, sound, damaged, run_if_harmless):
    torch.set_num_threads(1)    # the OpenMP pool of the parent does not survive the fork: no parallel region
    try:
        try:
            harmless = _content(damaged) == sound
        except Exception:
            harmless = False
        if harmless and not run_if_harmless:
            conn.send(("harmless", None, "", "", True))
            return
        before = snapshot(root)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main([str(a) for a in args])
        conn.send((harmless, code, out.getvalue(), err.getvalue(), snapshot(root) == before))
    except BaseException:
        conn.send(("raised", None, "", traceback.format_exc(), False))
    finally:
        conn.close()
        os._exit(0)


def check_case(args, root, sound, damaged, run_if_harmless=True):
    """Run ``suspflow ARGS`` in a forked child; assert the catalogue's rule. Returns the error line,
    or "" where the damage changed nothing and the command succeeded."""
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    t0 = time.monotonic()
    p = ctx.Process(target=_child, args=(send, args, root, sound, damaged, run_if_harmless))
    p.start()
    send.close()
    ready = recv.poll(LIMIT_S)
    if not ready:
        p.kill()
        p.join()
        pytest.fail(f"suspflow {' '.join(map(str, args))}: no answer within {LIMIT_S:g} s")
    harmless, code, out, err, unchanged = recv.recv()
    p.join()
    assert harmless != "raised", err
    assert time.monotonic() - t0 < LIMIT_S
    if harmless == "harmless" or (harmless and code == 0):
        return ""
    assert code == 2, (code, out, err)
    assert err.count("\n") == 1 and err.startswith("suspflow: error: ") and "Traceback" not in err + out, err
    assert unchanged, f"{err}: something was written or changed"
    return err


def _gnn_child(conn, path, sound):
    from inverse.gnn import GNNResult

    torch.set_num_threads(1)
    try:
        GNNResult.load(path)
        same = _content(path) == sound
        conn.send(("loaded", same, ""))
    except Exception as exc:
        conn.send(("raised", None, f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()
        os._exit(0)


# ------------------------------------------------------------------------------ the catalogue
PROFILE_COMMANDS = {
    "export": lambda src, out: ["export", src, "-o", out / "o.csv"],
    "recover": lambda src, out: ["recover", src, "-o", out / "o.h5", "-q", "--mesh", "8,4"],
    "plot": lambda src, out: ["plot", src, "-o", out / "o.png"],
    "predict": lambda src, out: ["predict", MOR_MODEL[0], src, "-o", out / "o.h5"],
}


def _catalogue(made, tmp_path, count, kinds_of_file, profile_commands):
    d, step = made
    errors = {}
    for kind_of_file in kinds_of_file:
        if kind_of_file in ("trajectory", "checkpoint"):
            sound_path = d / "run" / f"{kind_of_file}.h5"
        else:
            sound_path = d / {"profiles": "profiles.h5", "mor": "mor.pt"}[kind_of_file]
        sound = _content(sound_path)
        size = sound_path.stat().st_size
        offsets = _offsets(size, count) + ([20000] if kind_of_file == "profiles" and size > 20000 else [])
        for offset in offsets:
            for kind in ("zeros", "random"):
                case = tmp_path / f"{kind_of_file}_{offset}_{kind}"
                case.mkdir()
                if kind_of_file in ("trajectory", "checkpoint"):
                    shutil.copytree(d / "run", case / "run")
                    bad = case / "run" / sound_path.name
                    _damage(bad, offset, kind, offset)
                    args = ["simulate", d / "fcm.toml", "-o", case / "run", "-q", "--steps", step + 1]
                    runs = {"simulate": args}
                elif kind_of_file == "mor":
                    bad = case / "mor.pt"
                    shutil.copy(sound_path, bad)
                    _damage(bad, offset, kind, offset)
                    runs = {"predict": ["predict", bad, d / "data.h5", "-o", case / "o.h5"]}
                else:
                    bad = case / "profiles.h5"
                    shutil.copy(sound_path, bad)
                    _damage(bad, offset, kind, offset)
                    runs = {name: PROFILE_COMMANDS[name](bad, case) for name in profile_commands}
                for name, args in runs.items():
                    # a resume of an undamaged folder would run the simulation: not needed here
                    line = check_case(args, case, sound, bad, run_if_harmless=name != "simulate")
                    errors[(kind_of_file, name, offset, kind)] = line
    return errors


def _gnn_catalogue(made, count):
    d, _ = made
    sound_path = d / "gnn.pt"
    sound = _content(sound_path)
    outcomes = []
    for offset in _offsets(sound_path.stat().st_size, count):
        for kind in ("zeros", "random"):
            bad = d / f"gnn_{offset}_{kind}.pt"
            shutil.copy(sound_path, bad)
            _damage(bad, offset, kind, offset)
            ctx = multiprocessing.get_context("fork")
            recv, send = ctx.Pipe(duplex=False)
            p = ctx.Process(target=_gnn_child, args=(send, bad, sound))
            p.start()
            send.close()
            if not recv.poll(LIMIT_S):
                p.kill()
                p.join()
                pytest.fail(f"GNNResult.load({bad}): no answer within {LIMIT_S:g} s")
            what, same, msg = recv.recv()
            p.join()
            assert what == "raised" or same, f"{bad}: damaged networks loaded without an error"
            outcomes.append(what)
    return outcomes


def test_profiles_damaged_anywhere(made, tmp_path):
    """The issue's case among them: a zeroed block at byte 20000 of a profiles file (export hung)."""
    errors = _catalogue(made, tmp_path, 5, ["profiles"], ["export", "recover"])
    assert errors[("profiles", "export", 20000, "zeros")].startswith("suspflow: error: ")
    assert "damaged HDF5" in errors[("profiles", "export", 20000, "zeros")]
    refused = [e for e in errors.values() if e]
    assert len(refused) >= 0.8 * len(errors)          # nearly every block of a small file is in use


def test_run_folder_damaged_anywhere(made, tmp_path):
    errors = _catalogue(made, tmp_path, 5, ["trajectory", "checkpoint"], [])
    assert sum(1 for e in errors.values() if e) >= 0.7 * len(errors)
    assert any("trajectory.h5" in e and "damaged" in e for e in errors.values())
    assert any("checkpoint.h5" in e for e in errors.values())


def test_mor_model_damaged_anywhere(made, tmp_path):
    errors = _catalogue(made, tmp_path, 5, ["mor"], [])
    assert sum(1 for e in errors.values() if e) >= 0.7 * len(errors)


def test_gnn_file_damaged_anywhere(made):
    outcomes = _gnn_catalogue(made, 5)
    assert outcomes.count("raised") >= 0.7 * len(outcomes)


@pytest.mark.slow
def test_every_file_damaged_at_twenty_offsets(made, tmp_path):
    errors = _catalogue(made, tmp_path, 20, ["profiles", "trajectory", "checkpoint", "mor"], list(PROFILE_COMMANDS))
    assert sum(1 for e in errors.values() if e) >= 0.7 * len(errors)
    _gnn_catalogue(made, 20)


# ------------------------------------------------------------------------------ the format itself
def test_every_file_written_is_checksummed(made):
    """Profiles, trajectory and checkpoint: checksummed metadata (HDF5 1.10 format versions, the
    trajectory 1.8's), every non-scalar data set with Fletcher-32 (continuum.h5format), no variable-length
    string attributes (the global heap has no checksum)."""
    from continuum import h5format

    d, _ = made
    for path in (d / "profiles.h5", d / "run" / "trajectory.h5", d / "run" / "checkpoint.h5",
                 d / "run" / "profiles.h5"):
        # superblock 3 (HDF5 1.10); the trajectory, appended to in place, 2 (1.8: openable after a kill)
        assert h5format.superblock_version(path) == (2 if path.name == "trajectory.h5" else 3), path
        with h5py.File(path, "r") as f:
            objects, strings = [f], []
            f.visititems(lambda name, obj: objects.append(obj))
            datasets = [obj for obj in objects if isinstance(obj, h5py.Dataset)]
            for obj in objects:
                strings += [k for k in obj.attrs if h5py.check_string_dtype(obj.attrs.get_id(k).dtype)
                            and h5py.check_vlen_dtype(obj.attrs.get_id(k).dtype) is not None]
            assert datasets and all(ds.fletcher32 for ds in datasets if ds.shape and ds.size), path
            assert set(strings) <= {"DIMENSION_LABELS"}, (path, strings)   # the dimension scales' own (not read)


def test_a_trajectory_frame_never_shares_a_checksummed_chunk_with_earlier_frames(made):
    """Every data set of the trajectory that grows by frames holds one frame per chunk: an appended frame
    only adds chunks, so a run killed mid-append cannot leave a chunk of frames its checkpoint counts
    half rewritten (with 256 frames a chunk, 2 of 28 SIGKILLs left such a chunk failing its checksum and
    the run unresumable)."""
    d, _ = made
    with h5py.File(d / "run" / "trajectory.h5", "r") as f:
        grown = []
        f.visititems(lambda name, obj: grown.append((name, obj.chunks)) if isinstance(obj, h5py.Dataset)
                     and obj.maxshape and obj.maxshape[0] is None else None)
    assert grown and all(chunks[0] == 1 for _, chunks in grown), grown


def _old_format_profiles(path, monkeypatch):
    """Profiles as suspflow wrote them before: default (earliest) format, no checksums, strings in the heap."""
    import continuum.profiles as P

    with monkeypatch.context() as m:
        m.setattr(P, "FILE_OPTIONS", {})
        m.setattr(P, "dataset_options", lambda shape: {})
        m.setattr(P, "text", lambda v: v)
        from continuum.manufactured import manufactured_profiles

        manufactured_profiles("mono", ny=21, ng=9).save(path)
    return path


def test_old_format_files_still_load_and_a_damaged_one_ends_in_one_line(tmp_path, monkeypatch, capsys):
    """A file in the earlier, unchecksummed format loads as before; damaged where the HDF5 library
    loops on it (a zeroed block over the strings' global heap), it is read in a child process with a
    time limit (continuum.h5format.probe), so export ends in one line instead of hanging."""
    from app_cli import run_cli

    from continuum import h5format
    from continuum.profiles import Profiles

    path = _old_format_profiles(tmp_path / "old.h5", monkeypatch)
    assert h5format.superblock_version(path) == 0
    assert Profiles.load(path).shape == (21, 9)
    raw = bytearray(path.read_bytes())
    raw[3004:3004 + BLOCK] = bytes(min(BLOCK, len(raw) - 3004))
    (tmp_path / "bad").mkdir()
    bad = tmp_path / "bad" / "old.h5"
    bad.write_bytes(bytes(raw))
    sound = _content(path)
    err = check_case(["export", bad, "-o", tmp_path / "bad" / "o.csv"], tmp_path / "bad", sound, bad)
    assert "old.h5: " in err and ("did not finish within" in err or "damaged" in err), err
