"""Hostile conditions around writing (issue 32): links planted at temporary names, two runs on one
folder, full file systems and file-size limits.

Every file the project writes goes through ``continuum.files.atomic_path``; the scan below holds
the source to that rule. A command that runs out of room ends in one line (exit 2) naming the file,
with its inputs byte-identical and nothing partial left; a run that fills the disk mid-way resumes
from its last checkpoint, once space is freed, and ends bitwise where an undisturbed run ends."""

from __future__ import annotations

import ast
import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from app_cli import ROOT, run_cli, snapshot

from continuum.files import MARGIN, NoRoom, atomic_path, locked

PACKAGES = ("particles", "continuum", "inverse", "suspflow")
SYSTEM = "[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n"
SMALL_SBM = "[sbm]\nstrain = 100.0\nn_strains = 21\nny_out = 41\nn_y = 16\n"
FCM = ("[channel]\nH_y = 8.0\nL_x = 8.0\nL_z = 8.0\nf_D = 0.144\n[suspension]\nphi_B = 0.3\n"
       "[particles]\neffects = ['walls', 'contact']\ndt = 4e-3\nstrain = 5.0\noutput_every = 0.004\n"
       "checkpoint_every = 0.02\ninflation_steps = 20\n")
TINY_MOR = ["--steps", "5", "--width", "4", "--depth", "1"]


# ------------------------------------------------------------------ the helper
def _plant(tmp_path):
    """A victim file and folder, and links to them (and a dangling one) at the first three names."""
    victim = tmp_path / "victim.txt"
    victim.write_text("do not touch\n")
    vdir = tmp_path / "victim_dir"
    vdir.mkdir()
    names = [tmp_path / f".cand{i}" for i in range(4)]
    names[0].symlink_to(victim)
    names[1].symlink_to(vdir)
    names[2].symlink_to(tmp_path / "ghost")
    return victim, vdir, names


def test_atomic_path_skips_every_planted_name_and_leaves_the_links_targets_alone(tmp_path):
    victim, vdir, names = _plant(tmp_path)
    target = tmp_path / "out.h5"
    with atomic_path(target, names=iter(names)) as tmp:
        assert tmp.parent == names[3] and tmp.name == "out.h5"
        tmp.write_text("new\n")
    assert target.read_text() == "new\n"
    assert victim.read_text() == "do not touch\n" and list(vdir.iterdir()) == []
    assert not (tmp_path / "ghost").exists()
    assert all(os.path.islink(n) for n in names[:3]) and not os.path.lexists(names[3])


def test_atomic_path_with_every_name_taken_refuses_and_writes_nothing(tmp_path):
    victim, vdir, names = _plant(tmp_path)
    names[3].symlink_to(victim)
    target = tmp_path / "out.pt"
    with pytest.raises(FileExistsError, match="no free temporary name"):
        with atomic_path(target, names=iter(names * 20)) as tmp:
            tmp.write_text("new\n")
    assert not target.exists() and victim.read_text() == "do not touch\n" and list(vdir.iterdir()) == []


def test_atomic_path_failure_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old\n")
    with pytest.raises(ValueError, match="half way"):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise ValueError("half way")
    assert target.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


@pytest.mark.parametrize("exc,line", [
    (OSError(errno.ENOSPC, "No space left on device"), "no space left on device while writing {}"),
    (RuntimeError("Unable to synchronously write data (file write failed: errno = 28, error message = ...)"),
     "no space left on device while writing {}"),
    (OSError(errno.EFBIG, "File too large"), "file size limit exceeded while writing {}"),
], ids=["enospc", "hdf5-text", "efbig"])
def test_lack_of_room_is_one_line_naming_the_target(tmp_path, exc, line):
    target = tmp_path / "out.h5"
    with pytest.raises(NoRoom) as err:
        with atomic_path(target):
            raise exc
    assert str(err.value).startswith(line.format(target) + "; allowed: ")
    assert "\n" not in str(err.value) and list(tmp_path.iterdir()) == []


def test_a_lack_of_room_from_within_keeps_the_file_it_names(tmp_path):
    inner = tmp_path / "inner.h5"
    with pytest.raises(NoRoom, match=f"^no space left on device while writing {inner};"):
        with atomic_path(tmp_path / "outer.h5"):
            raise NoRoom(errno.ENOSPC, "No space left on device", str(inner))


# ------------------------------------------------------------------ the rule, in the source
WRITERS = {"save", "savefig", "savez", "savez_compressed", "write_text", "write_bytes", "copyfile", "copy", "copy2",
           "replace", "rename", "mkstemp", "NamedTemporaryFile", "TemporaryDirectory", "mkdtemp", "tofile", "savetxt"}
#: (file, function) that write outside the helper, and why: the trajectory is appended in place (its checkpoint
#: counts the last good frame and a resume truncates to it); the helper itself.
EXCEPTIONS = {("particles/trajectory/h5md.py", "__init__"), ("continuum/files.py", "atomic_path"),
              ("continuum/files.py", "open_log")}


def _mode(call, pos):
    """The mode argument's text (default None; "w?" where it is not a constant)."""
    node = next((k.value for k in call.keywords if k.arg == "mode"), call.args[pos] if len(call.args) > pos else None)
    if node is None:
        return None
    return node.value if isinstance(node, ast.Constant) else "w?"


def _is_write(call):
    f = call.func
    name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
    owner = f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else None
    if name == "open" and owner in (None, "io"):
        mode = _mode(call, 1)
        return mode is not None and any(c in mode for c in "wax+")
    if name == "File" and owner == "h5py":
        mode = _mode(call, 1)
        return mode not in ("r", None)
    if name == "write" and owner == "meshio":
        return True
    if name == "save" and owner not in ("torch", "np", "numpy"):
        return False               # a project object's own save (which uses the helper)
    if name in ("replace", "rename") and owner != "os" or name in ("copy", "copy2", "copyfile") and owner != "shutil":
        return False
    return name in WRITERS


def _target(call):
    """The written path's expression: the receiver of write_text, the second argument of torch.save,
    copies and renames, else the first."""
    f = call.func
    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
    if name in ("write_text", "write_bytes", "tofile") and isinstance(f, ast.Attribute):
        return f.value
    owner = f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else None
    pos = 1 if name in ("copy", "copy2", "copyfile", "replace", "rename") or (name, owner) == ("save", "torch") else 0
    return call.args[pos] if len(call.args) > pos else None


def _violations(path):
    tree = ast.parse(path.read_text())
    rel = path.relative_to(ROOT).as_posix()
    out = []

    def visit(node, func, bound):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            func, bound = node.name, set(bound)
        if isinstance(node, ast.With):
            for item in node.items:
                c = item.context_expr
                if (isinstance(c, ast.Call) and getattr(c.func, "id", getattr(c.func, "attr", None)) == "atomic_path"
                        and item.optional_vars is not None):
                    bound = bound | {n.id for n in ast.walk(item.optional_vars) if isinstance(n, ast.Name)}
        if isinstance(node, ast.Call) and _is_write(node) and (rel, func) not in EXCEPTIONS:
            target = _target(node)
            names = {n.id for n in ast.walk(target) if isinstance(n, ast.Name)} if target is not None else set()
            if not names & bound:
                out.append(f"{rel}:{node.lineno} ({func}) {ast.unparse(node)[:80]}")
        for child in ast.iter_child_nodes(node):
            visit(child, func, bound)

    visit(tree, None, set())
    return out


def test_every_file_is_written_through_atomic_path():
    """grep -rn atomic_path finds every writer: any open for writing, h5py.File not read-only,
    torch.save, savefig, meshio.write, np.savez, write_text, copies and renames outside a
    ``with atomic_path(...) as tmp`` block (on its temporary) is a violation."""
    bad = [v for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py")) for v in _violations(p)]
    assert bad == []


def test_a_live_log_never_writes_through_a_link_at_its_name(tmp_path):
    from continuum.files import open_log

    victim = tmp_path / "unrelated.dat"
    victim.write_bytes(b"precious")
    (tmp_path / "member.log").symlink_to(victim)
    with open_log(tmp_path / "member.log") as fh:
        fh.write("line\n")
    assert victim.read_bytes() == b"precious"
    assert not (tmp_path / "member.log").is_symlink() and (tmp_path / "member.log").read_text() == "line\n"


def test_the_scan_finds_a_write_by_a_fixed_name(tmp_path):
    src = ROOT / "particles" / "_scan_probe.py"
    src.write_text("import h5py, torch\n\ndef f(path):\n    tmp = path + '.tmp'\n    torch.save({}, tmp)\n"
                   "    with h5py.File(tmp, 'w') as g:\n        pass\n")
    try:
        assert len(_violations(src)) == 2
    finally:
        src.unlink()


# ------------------------------------------------------------------ stale links at the old fixed names
@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """B.h5 (a small balance-model run), a table, a tiny learned model m.pt and the scenes."""
    from suspflow.cli import main

    d = tmp_path_factory.mktemp("inputs")
    (d / "s.toml").write_text(SYSTEM + SMALL_SBM)
    (d / "t.csv").write_text("y,gamma,phi,flux\n0,0,0.4,0\n1,0,0.4,0\n0,1,0.4,0\n1,1,0.4,0\n")
    (d / "fcm.toml").write_text(FCM)
    assert main(["forward", str(d / "s.toml"), "-o", str(d / "B.h5"), "-q"]) == 0
    assert main(["learn", "mor", str(d / "B.h5"), "-o", str(d / "m.pt"), *TINY_MOR, "-q"]) == 0
    return d


def test_learn_does_not_write_through_a_stale_tmp_link(inputs, tmp_path, capsys):
    victim = tmp_path / "unrelated.dat"
    victim.write_bytes(b"precious\x00" * 100)
    (tmp_path / "X.pt.tmp").symlink_to(victim)
    code, out, err = run_cli(["learn", "mor", inputs / "B.h5", "-o", tmp_path / "X.pt", *TINY_MOR, "-q"], capsys)
    assert code == 0, err
    assert victim.read_bytes() == b"precious\x00" * 100 and (tmp_path / "X.pt").stat().st_size > 1000


def test_learn_does_not_replace_its_input_named_like_the_old_temporary(inputs, tmp_path, capsys):
    data = tmp_path / "X.pt.tmp"
    shutil.copy(inputs / "B.h5", data)
    before = data.read_bytes()
    code, out, err = run_cli(["learn", "mor", data, "-o", tmp_path / "X.pt", *TINY_MOR, "-q"], capsys)
    assert code == 0, err
    assert data.read_bytes() == before and (tmp_path / "X.pt").exists()


def test_simulate_does_not_write_through_a_stale_checkpoint_tmp_link(inputs, tmp_path, capsys):
    victim = tmp_path / "unrelated.h5"
    shutil.copy(inputs / "B.h5", victim)
    before = victim.read_bytes()
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.h5.tmp").symlink_to(victim)
    (run / "trajectory.h5").symlink_to(tmp_path / "elsewhere.h5")
    code, out, err = run_cli(["simulate", inputs / "fcm.toml", "-o", run, "--steps", "3", "-q"], capsys)
    assert code == 0, err
    assert victim.read_bytes() == before and not (tmp_path / "elsewhere.h5").exists()
    assert not (run / "trajectory.h5").is_symlink() and (run / "checkpoint.h5").is_file()


# ------------------------------------------------------------------ two runs on one folder
def test_a_second_simulate_on_a_held_folder_is_refused_in_one_line(inputs, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    with locked(run):                          # what a running simulate holds
        before = snapshot(tmp_path)
        code, out, err = run_cli(["simulate", inputs / "fcm.toml", "-o", run, "--steps", "3", "-q"], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert err == (f"suspflow: error: {run}: another simulate is running in this folder; allowed: wait for it "
                   "to end, or another output folder\n")
    assert snapshot(tmp_path) == before


def test_a_second_run_on_a_held_folder_is_refused_in_one_line(tmp_path, capsys):
    """`suspflow run` holds its output folder like simulate and ensemble: a second run started while
    the first holds it is one line and changes nothing; the released folder runs."""
    out = tmp_path / "out"
    out.mkdir()
    with locked(out):                          # what a running `suspflow run` holds
        before = snapshot(tmp_path)
        code, _, err = run_cli(["run", ROOT / "cases" / "quickstart.toml", "-o", out, "-q"], capsys)
        assert code == 2 and err.count("\n") == 1, err
        assert err == (f"suspflow: error: {out}: another suspflow command (run, simulate or ensemble) is running "
                       "in this folder; allowed: wait for it to end, or another output folder\n")
        assert snapshot(tmp_path) == before
    code, _, err = run_cli(["run", ROOT / "cases" / "quickstart.toml", "-o", out, "-q"], capsys)
    assert code == 0, err
    assert (out / "recover.h5").is_file()


def test_two_simulates_started_together_one_refuses_and_a_killed_run_leaves_no_stuck_lock(inputs, tmp_path):
    run = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "suspflow.cli", "simulate", str(inputs / "fcm.toml"), "-o", str(run), "-q"]
    first = subprocess.Popen(cmd + ["--steps", "100000"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not (run / "checkpoint.h5").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert (run / "checkpoint.h5").exists()
        second = subprocess.run(cmd + ["--steps", "5"], env=env, capture_output=True, text=True, timeout=120)
        assert second.returncode == 2 and second.stderr.count("\n") == 1, second.stderr
        assert "another simulate is running in this folder" in second.stderr
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    third = subprocess.run(cmd + ["--steps", "5"], env=env, capture_output=True, text=True, timeout=120)
    assert third.returncode == 0, third.stderr


# ------------------------------------------------------------------ full file systems and file-size limits
#: Every writing command, on inputs of the module fixture, writing under OUT.
COMMANDS = {
    "simulate": ["simulate", "{i}/fcm.toml", "-o", "{o}/run", "--steps", "3", "-q"],
    "forward": ["forward", "{i}/s.toml", "-o", "{o}/f.h5", "-q"],
    "flux": ["flux", "{i}/B.h5", "--from", "sigma22", "--replace", "-o", "{o}/fl.h5"],
    "predict": ["predict", "{i}/m.pt", "{i}/B.h5", "-o", "{o}/p.h5"],
    "import": ["import", "{i}/t.csv", "-o", "{o}/i.h5", "--H-y", "1"],
    "export-xdmf": ["export", "{i}/B.h5", "-o", "{o}/e.xdmf"],
    "export-csv": ["export", "{i}/B.h5", "-o", "{o}/e.csv"],
    "learn": ["learn", "mor", "{i}/B.h5", "-o", "{o}/m.pt", *TINY_MOR, "-q"],
    "recover": ["recover", "{i}/B.h5", "-o", "{o}/r.h5", "-q"],
    "calibrate": ["calibrate", "{i}/B.h5", "-o", "{o}/fit.toml", "--fit", "K_n", "-q"],
    "plot": ["plot", "{i}/B.h5", "-o", "{o}/b.png"],
}


def _args(name, i, o):
    return [a.format(i=i, o=o) for a in COMMANDS[name]]


#: Where the figure each command writes beside its main output is drawn (patched to fail).
FIGURES = {"recover": ("suspflow.stages.recover", "recovery_figure"), "flux": ("suspflow.stages.flux", "flux_figure"),
           "learn": ("suspflow.plots", "plot_operator")}


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_a_figure_that_cannot_be_written_leaves_no_main_output(name, inputs, tmp_path, capsys, monkeypatch):
    """The main output and its figure are written together (one atomic_path): when the figure's write
    fails for lack of room, the data file is not left behind either."""
    import importlib

    module, func = FIGURES[name]

    def no_room(*args, **kw):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "figure.png"))

    monkeypatch.setattr(importlib.import_module(module), func, no_room)
    before = snapshot(tmp_path)
    code, _, err = run_cli(_args(name, inputs, tmp_path), capsys)
    assert code == 2 and err.count("\n") == 1 and "no space left" in err.lower(), err
    assert snapshot(tmp_path) == before


@pytest.fixture
def full_disk(tmp_path):
    """A small tmpfs, filled up (skipped where mounting is not permitted)."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("mounting a tmpfs is not permitted here")
    try:
        fd = os.open(mnt / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while os.write(fd, b"\0" * 4096):
                pass
        except OSError:
            pass
        finally:
            os.close(fd)
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=True)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_full_disk_is_one_line_and_leaves_nothing(inputs, full_disk, capsys, name):
    out = full_disk / "o"
    out.mkdir()
    before = snapshot(inputs)
    code, stdout, err = run_cli(_args(name, inputs, out), capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith(f"suspflow: error: no space left on device while writing {out}/"), err
    assert "Traceback" not in stdout + err
    assert snapshot(inputs) == before
    assert snapshot(out) == {}, "a partial file or temporary was left"


RLIMIT_SCRIPT = """
import contextlib, io, json, sys
from suspflow.cli import main
results = {}
for name, args in json.loads(sys.argv[1]).items():
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(args)
    results[name] = [code, err.getvalue()]
print(json.dumps(results))
"""


def test_a_file_size_limit_is_one_line_for_every_command(inputs, tmp_path):
    """Under ``ulimit -f`` (RLIMIT_FSIZE, SIGXFSZ left at its default: the command ignores it itself)."""
    import resource

    out = tmp_path / "o"
    out.mkdir()
    limit = 4096

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    before = snapshot(inputs)
    runs = {name: _args(name, inputs, out) for name in COMMANDS}
    proc = subprocess.run([sys.executable, "-c", RLIMIT_SCRIPT, json.dumps(runs)], preexec_fn=limited,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads(proc.stdout.splitlines()[-1])
    for name, (code, err) in results.items():
        assert code == 2 and err.count("\n") == 1, (name, err)
        assert err.startswith(f"suspflow: error: file size limit exceeded while writing {out}/"), (name, err)
    assert snapshot(inputs) == before
    assert snapshot(out) == {}, "a partial file or temporary was left"


# ------------------------------------------------------------------ a long run that fills the disk
def test_a_run_that_fills_the_disk_resumes_bitwise_once_space_is_freed(inputs, tmp_path, capsys):
    from particles.trajectory.h5md import read_checkpoint, read_trajectory

    scene = tmp_path / "often.toml"
    scene.write_text(FCM.replace("output_every = 0.004", "output_every = 0.001")
                     .replace("checkpoint_every = 0.02", "checkpoint_every = 0.004"))
    args = ["simulate", scene, "--steps", "60", "-q"]
    assert run_cli([*args, "-o", tmp_path / "a"], capsys)[0] == 0
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("mounting a tmpfs is not permitted here")
    try:
        frames = read_trajectory(tmp_path / "a" / "trajectory.h5")["step"].size
        frame = (tmp_path / "a" / "trajectory.h5").stat().st_size / frames
        filler = mnt / "filler"
        free = os.statvfs(mnt).f_bavail * os.statvfs(mnt).f_frsize
        # what room_for asks before a frame, plus room for about half the run's frames
        assert frames > 30
        keep = 2 * (4 * frame + 65536) + MARGIN + frames // 2 * frame
        filler.write_bytes(b"\0" * int(free - keep))
        run = mnt / "b"
        code, out, err = run_cli([*args, "-o", run], capsys)
        assert code == 2 and err.count("\n") == 1, err
        assert re.fullmatch(f"suspflow: error: no space left on device while writing {run}/(trajectory|checkpoint).h5; "
                            "allowed: free space there, or another output folder\n", err), err
        _, scalars, _ = read_checkpoint(run / "checkpoint.h5")
        assert 0 < scalars["step"] < 60              # the last good checkpoint, part-way
        filler.unlink()
        code, out, err = run_cli([*args, "-o", run], capsys)
        assert code == 0, err
        a, b = read_trajectory(tmp_path / "a" / "trajectory.h5"), read_trajectory(run / "trajectory.h5")
        for key in ("step", "time", "strain", "position", "image", "velocity", "contact_stress"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        ca, cb = read_checkpoint(tmp_path / "a" / "checkpoint.h5"), read_checkpoint(run / "checkpoint.h5")
        for key in ca[0]:
            np.testing.assert_array_equal(ca[0][key], cb[0][key], err_msg=key)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=True)


def test_lack_of_room_is_read_from_a_members_one_line():
    """The ensemble reads a member's full disk from the member's own line (room_message's wording, any
    case) as the library messages: one reader, continuum.files.lack_of_room_in."""
    from continuum.files import lack_of_room_in, room_message

    assert lack_of_room_in("suspflow: error: " + room_message(errno.ENOSPC, "e/member_0/x.h5")) == errno.ENOSPC
    assert lack_of_room_in("suspflow: error: " + room_message(errno.EFBIG, "e/member_0/x.h5")) == errno.EFBIG
    assert lack_of_room_in("OSError: [Errno 28] No space left on device") == errno.ENOSPC
    assert lack_of_room_in("HDF5 error: ... errno = 28, error message = 'No space left on device'") == errno.ENOSPC
    assert lack_of_room_in("member ended: a different failure") is None


def test_a_failed_write_into_new_folders_leaves_no_empty_folder_behind(tmp_path):
    """The room check comes before any folder is made, and the folders a failed write made go again."""
    target = tmp_path / "a" / "b" / "out.h5"
    with pytest.raises(NoRoom):
        with atomic_path(target, size=1 << 62):        # more than any disk: refused before mkdir
            pass
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="half way"):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise ValueError("half way")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "keep.txt").write_text("mine\n")
    with pytest.raises(ValueError):
        with atomic_path(target) as tmp:
            raise ValueError("again")
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["keep.txt"]
    with atomic_path(target) as tmp:
        tmp.write_text("done\n")
    assert target.read_text() == "done\n"
