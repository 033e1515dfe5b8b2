"""`suspflow ensemble` around a hostile machine (issues 30 and 32): progress lines, port 8787 taken,
schedulers that never answer, answer junk or have no workers, a killed ensemble, reseeding that
cannot start, a folder that holds a single run, two runs on one folder, a full disk.

Each refusal is one line on stderr, exit 2, and leaves the folder as it was; members die with a
killed ensemble, and the same command resumes them to bitwise the undisturbed result."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from app_cli import ROOT, run_cli, snapshot

from continuum.profiles import Profiles
from suspflow.cli import main

# frames and checkpoints every ~30 steps: --steps 100 gives a few frames in a few seconds
SCENE = ("[channel]\nH_y = 8.0\nL_x = 8.0\nL_z = 8.0\n[suspension]\nphi_B = 0.3\n[particles]\n"
         "strain = 0.03\noutput_every = 0.002\ncheckpoint_every = 0.002\ninflation_steps = 2\n"
         "effects = [\"walls\", \"contact\"]\n")
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


@pytest.fixture
def scene(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(SCENE)
    return path


def _cli(*args):
    return [sys.executable, "-m", "suspflow.cli", *[str(a) for a in args]]


def _one_line(code, err):
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("suspflow: error: ") and "Traceback" not in err, err


def _processes_under(folder):
    """pids of processes whose command line names ``folder`` (this test's own folder only)."""
    key = str(folder).encode()
    found = []
    for pid in os.listdir("/proc"):
        if pid.isdigit() and int(pid) != os.getpid():
            try:
                if key in Path(f"/proc/{pid}/cmdline").read_bytes():
                    found.append(int(pid))
            except OSError:
                pass
    return found


def _same_run(a, b):
    pa, pb = Profiles.load(a / "profiles.h5"), Profiles.load(b / "profiles.h5")
    assert np.array_equal(pa.gamma, pb.gamma)
    for sp, fs in pa.fields.items():
        for name in fs:
            assert np.array_equal(pa.field(name, sp), pb.field(name, sp), equal_nan=True), (sp, name)
    for k in range(2):
        with h5py.File(a / f"member_{k}" / "trajectory.h5", "r") as fa, \
                h5py.File(b / f"member_{k}" / "trajectory.h5", "r") as fb:
            assert np.array_equal(fa["particles/all/position/value"][()], fb["particles/all/position/value"][()]), k


# 1. progress ---------------------------------------------------------------------------------------

def test_progress_names_workers_dashboard_members_strain_and_eta_and_q_silences_it(scene, tmp_path, capsys):
    code, out, err = run_cli(["ensemble", scene, "-o", tmp_path / "e", "--members", "2", "--sequential",
                              "--steps", "100"], capsys)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == f"ensemble of 2 members in {tmp_path / 'e'}: sequential; no dashboard"
    status = [ln for ln in lines if ln.startswith("members: ")]
    strains = []
    for k in range(2):
        with h5py.File(tmp_path / "e" / f"member_{k}" / "checkpoint.h5", "r") as f:
            strains.append(float(f.attrs["strain"]))
    assert status[-1] == (f"members: 2 done, 0 running, 2 in all; step 100 of 100, strain {np.mean(strains):.4g} "
                          "(mean of the members' checkpoints); ETA 0 s")
    assert any(ln.startswith("members: 1 done, 1 running, 2 in all;") for ln in status), out
    assert all("(mean of the members' checkpoints); ETA " in ln for ln in status)
    assert "member member_0 done" in lines and "member member_1 done" in lines
    # -q: only the result (the members are done: the rerun returns at once)
    code, out, err = run_cli(["ensemble", scene, "-o", tmp_path / "e", "--members", "2", "--sequential",
                              "--steps", "100", "-q"], capsys)
    assert code == 0 and out == f"wrote {tmp_path / 'e' / 'profiles.h5'} (mean and standard error over 2 members)\n"


# 2. port 8787, Dask's logs -------------------------------------------------------------------------

def test_port_8787_taken_leaves_stderr_one_line_and_the_dashboard_is_on_a_free_port(tmp_path):
    """A member that fails for good (too few steps to write profiles) on a LocalCluster while 8787 is
    held: exactly the one line on stderr; --dashboard names its own port."""
    holder = socket.socket()
    try:
        holder.bind(("", 8787))
        holder.listen(1)
    except OSError:
        pass                                         # already taken: the case itself
    try:
        proc = subprocess.run(_cli("ensemble", ROOT / "cases" / "small_mono_fcm.toml", "--members", "2", "--steps",
                                   "2", "--workers", "1", "-o", tmp_path / "e", "--dashboard"),
                              capture_output=True, text=True, timeout=120, env=ENV)
    finally:
        holder.close()
    _one_line(proc.returncode, proc.stderr)
    assert "wrote no profiles" in proc.stderr
    first = proc.stdout.splitlines()[0]
    assert first.startswith(f"ensemble of 2 members in {tmp_path / 'e'}: LocalCluster, 1 workers; dashboard http")
    assert ":8787/" not in first


# 3. schedulers -------------------------------------------------------------------------------------

def _server(reply):
    """A TCP server on 127.0.0.1 that accepts and sends ``reply`` (None: never answers)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            held.append(conn)
            if reply is not None:
                try:
                    conn.sendall(reply)
                except OSError:
                    pass

    threading.Thread(target=serve, daemon=True).start()
    return srv, f"tcp://127.0.0.1:{srv.getsockname()[1]}"


@pytest.mark.parametrize("reply", [None, b"HTTP/1.1 200 OK\r\n\r\n" + b"\xff" * 4096, b"\x00" * 64],
                         ids=["silent", "junk", "zeros"])
def test_a_scheduler_that_never_answers_or_answers_junk_is_one_line_within_the_timeout(scene, tmp_path, capsys,
                                                                                        reply):
    srv, address = _server(reply)
    try:
        t0 = time.time()
        code, out, err = run_cli(["ensemble", scene, "-o", tmp_path / "e", "--members", "2", "--scheduler", address,
                                  "--connect-timeout", "3"], capsys)
    finally:
        srv.close()
    assert time.time() - t0 < 30
    _one_line(code, err)
    assert f"cannot reach the Dask scheduler '{address}'" in err and "allowed:" in err and "--connect-timeout" in err
    assert not (tmp_path / "e").exists()


def test_a_scheduler_without_workers_is_one_line_within_the_timeout(scene, tmp_path, capsys):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as cluster:
        t0 = time.time()
        code, out, err = run_cli(["ensemble", scene, "-o", tmp_path / "e", "--members", "2", "--scheduler",
                                  cluster.scheduler_address, "--connect-timeout", "3"], capsys)
    assert time.time() - t0 < 30
    _one_line(code, err)
    assert f"the Dask scheduler '{cluster.scheduler_address}' has no workers (waited 3 s" in err
    assert not (tmp_path / "e").exists()


# 4. killed ensembles -------------------------------------------------------------------------------

def _start_and_kill(scene, out, sig, extra):
    proc = subprocess.Popen(_cli("ensemble", scene, "-o", out, "--members", "2", "--steps", str(STEPS), *extra),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    deadline = time.time() + 90                   # a LocalCluster starts slowly on a loaded machine
    while time.time() < deadline and proc.poll() is None:
        if any((out / f"member_{k}" / "checkpoint.h5").exists() for k in range(2)) and _members(out):
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the ensemble ended before it could be killed"
    assert _members(out), "no member process to orphan"
    family = _descendants(proc.pid)                # Dask's workers and resource tracker, the members
    os.kill(proc.pid, sig)
    proc.wait(timeout=30)
    deadline = time.time() + 5                  # an orphan would run on for many seconds
    while time.time() < deadline and (_processes_under(out) or _alive(family)):
        time.sleep(0.1)
    assert not _processes_under(out), "member processes outlived the ensemble"
    assert not _alive(family), "processes of the ensemble outlived it"


def _descendants(pid):
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids = [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
        for kid in kids:
            found += [kid] + _descendants(kid)
    return found


def _alive(pids):
    alive = []
    for pid in pids:
        try:
            if Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z":
                alive.append(pid)
        except (OSError, IndexError):
            pass
    return alive


STEPS = 400


def _members(out):
    return [p for p in _processes_under(out) if b"simulate" in Path(f"/proc/{p}/cmdline").read_bytes()]


@pytest.mark.slow
def test_sigkill_of_a_cluster_ensemble_leaves_no_member_and_the_rerun_ends_bitwise(scene, tmp_path, capsys):
    assert main([str(a) for a in ["ensemble", scene, "-o", tmp_path / "ref", "--members", "2", "--sequential",
                                  "--steps", STEPS, "-q"]]) == 0
    _start_and_kill(scene, tmp_path / "run", signal.SIGKILL, ["--workers", "2"])
    code, out, err = run_cli(["ensemble", scene, "-o", tmp_path / "run", "--members", "2", "--steps", STEPS,
                              "--sequential", "-q"], capsys)
    assert code == 0, err
    assert any("resumed" in (tmp_path / "run" / f"member_{k}" / "member.log").read_text() for k in range(2))
    _same_run(tmp_path / "ref", tmp_path / "run")


def test_sigterm_of_an_ensemble_leaves_no_member_and_no_stuck_lock(scene, tmp_path):
    _start_and_kill(scene, tmp_path / "run", signal.SIGTERM, ["--sequential"])
    from suspflow.ensemble import hold_folder

    hold_folder(tmp_path / "run").release()


# 5. reseeding that cannot start ----------------------------------------------------------------------

@pytest.mark.parametrize("at,length", [("0.01", "0.03"), ("0.01", "1e300")])
def test_reseeding_below_its_length_is_refused_before_anything_is_made(scene, tmp_path, capsys, at, length):
    code, out, err = run_cli(["ensemble", scene, "-o", tmp_path / "e", "--members", "2", "--sequential",
                              "--reseed-at", at, "--reseed-length", length], capsys)
    _one_line(code, err)
    assert f"--reseed-length {float(length):g} is longer than --reseed-at 0.01" in err and "allowed" in err
    assert not (tmp_path / "e").exists()


# 6. a folder that holds a single run ------------------------------------------------------------------

@pytest.mark.parametrize("files", [("trajectory.h5", "profiles.h5"), ("checkpoint.h5",), ("profiles.h5",)])
def test_a_folder_of_a_single_run_is_refused_in_one_line(scene, tmp_path, capsys, files):
    run = tmp_path / "run"
    run.mkdir()
    for name in files:
        if name == "profiles.h5":
            with h5py.File(run / name, "w") as f:
                f.attrs["format"] = "suspflow profiles"
        else:
            (run / name).write_bytes(b"a single run's " + name.encode())
    before = snapshot(tmp_path)
    code, out, err = run_cli(["ensemble", scene, "-o", run, "--members", "2", "--sequential"], capsys)
    _one_line(code, err)
    assert "allowed: a new folder or an ensemble's folder" in err
    assert ("holds a single `suspflow simulate` run" in err) == (files != ("profiles.h5",))
    assert snapshot(tmp_path) == before


# 7. two runs on one folder ------------------------------------------------------------------------------

def test_a_second_run_on_a_held_folder_refuses_and_a_killed_holder_leaves_no_stuck_lock(scene, tmp_path, capsys):
    out = tmp_path / "e"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from suspflow.ensemble import hold_folder; "
                               "h = hold_folder(sys.argv[1]); print('held', flush=True); time.sleep(120)", str(out)],
                              stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert holder.stdout.readline().strip() == "held"
        before = snapshot(tmp_path)
        code, _, err = run_cli(["ensemble", scene, "-o", out, "--members", "2", "--sequential"], capsys)
        _one_line(code, err)
        assert f"-o {out}: another `suspflow ensemble` is running in this folder" in err and "allowed" in err
        assert snapshot(tmp_path) == before
    finally:
        holder.kill()
        holder.wait()
    from suspflow.ensemble import hold_folder

    hold_folder(out).release()                    # the killed holder's lock went with it


@pytest.mark.slow
def test_two_ensembles_started_together_one_refuses(scene, tmp_path):
    procs = [subprocess.Popen(_cli("ensemble", scene, "-o", tmp_path / "e", "--members", "2", "--sequential",
                                   "--steps", "100", "-q"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=ENV) for _ in range(2)]
    results = [p.communicate(timeout=120) + (p.returncode,) for p in procs]
    codes = sorted(r[2] for r in results)
    assert codes == [0, 2], results
    err = next(r[1] for r in results if r[2] == 2)
    _one_line(2, err)
    assert "another `suspflow ensemble` is running in this folder" in err


# 8. a full disk --------------------------------------------------------------------------------------------

@pytest.fixture
def small_disk(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(disk)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], capture_output=True)


@pytest.mark.slow
def test_a_full_disk_mid_run_is_one_line_and_the_same_command_resumes_bitwise(scene, tmp_path, capsys, small_disk):
    cmd = ["ensemble", scene, "--members", "2", "--sequential", "--steps", "100", "-q"]
    assert main([str(a) for a in cmd + ["-o", tmp_path / "ref"]]) == 0
    code, out, err = run_cli(cmd + ["-o", small_disk / "e"], capsys)
    _one_line(code, err)
    assert "no space left on the device of" in err and "the same command resumes" in err
    assert (small_disk / "e" / "member_0" / "checkpoint.h5").exists()          # mid-run: the members had started
    assert not (small_disk / "e" / "profiles.h5").exists()
    subprocess.run(["mount", "-o", "remount,size=4m", "tmpfs", str(small_disk)], check=True)
    code, out, err = run_cli(cmd + ["-o", small_disk / "e"], capsys)
    assert code == 0, err
    _same_run(tmp_path / "ref", small_disk / "e")


def test_a_damaged_ensemble_profiles_file_is_one_line_not_a_hang(scene, tmp_path, capsys):
    """The folder check reads DIR/profiles.h5 through continuum.h5format.damage (checksums; an old-format
    file in a child process with a time limit) before it trusts its attributes."""
    from continuum.manufactured import manufactured_profiles

    out = tmp_path / "e"
    out.mkdir()
    prof = manufactured_profiles("mono", ny=21, ng=9)
    prof.attrs["ensemble"] = {"members": 2}
    prof.save(out / "profiles.h5")
    data = bytearray((out / "profiles.h5").read_bytes())
    data[2048:2048 + 4096] = bytes(min(4096, len(data) - 2048))
    (out / "profiles.h5").write_bytes(bytes(data))
    before = snapshot(tmp_path)
    t0 = time.monotonic()
    code, _, err = run_cli(["ensemble", scene, "-o", out, "--members", "2", "--sequential", "--steps", "5"], capsys)
    _one_line(code, err)
    assert f"-o {out}: its profiles.h5 is damaged" in err and time.monotonic() - t0 < 10
    assert snapshot(tmp_path) == before
