"""Ensembles on dask.distributed: members on a LocalCluster equal the same members run one after
another (bitwise), a member killed with SIGKILL resumes to the same result, and the standard error
of the mean falls as 1/sqrt(members). The kill and the reseeding tests take about a minute each on
2 cores and are marked slow (`pytest -m slow tests/app/test_ensemble.py`)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from app_cli import run_cli

from continuum.profiles import Profiles
from suspflow.ensemble import average

SCENE = ("[channel]\nH_y = 8.0\nL_x = 8.0\nL_z = 8.0\n[suspension]\nphi_B = 0.3\n[particles]\n"
         "strain = {strain}\noutput_every = 0.01\ncheckpoint_every = 0.01\ninflation_steps = 2\n"
         "effects = [\"walls\", \"contact\"]\n")


def _positions(path):
    with h5py.File(path, "r") as f:
        return f["particles/all/position/value"][()]


def _same_profiles(a, b):
    pa, pb = Profiles.load(a), Profiles.load(b)
    assert np.array_equal(pa.gamma, pb.gamma) and np.array_equal(pa.y, pb.y)
    for sp, fs in pa.fields.items():
        for name in fs:
            assert np.array_equal(pa.field(name, sp), pb.field(name, sp), equal_nan=True), (sp, name)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("ensemble")
    scene = d / "tiny.toml"
    scene.write_text(SCENE.format(strain=0.03))
    for mode in ("sequential", "cluster"):
        args = ["ensemble", scene, "-o", d / mode, "--members", "4"] + (["--sequential"] if mode == "sequential" else [])
        code = __import__("suspflow.cli", fromlist=["main"]).main([str(a) for a in args])
        assert code == 0
    return d


def test_cluster_members_equal_sequential_members_bitwise(runs):
    _same_profiles(runs / "sequential" / "profiles.h5", runs / "cluster" / "profiles.h5")
    for k in range(4):
        a = _positions(runs / "sequential" / f"member_{k}" / "trajectory.h5")
        b = _positions(runs / "cluster" / f"member_{k}" / "trajectory.h5")
        assert np.array_equal(a, b), k
    # members differ from each other (independent seeds), and the file says what it is
    assert not np.array_equal(_positions(runs / "cluster" / "member_0" / "trajectory.h5"),
                              _positions(runs / "cluster" / "member_1" / "trajectory.h5"))
    ens = Profiles.load(runs / "cluster" / "profiles.h5").attrs["ensemble"]
    assert ens["members"] == 4 and ens["seeds"] == [0, 1, 2, 3] and ens["ran_on"].startswith("LocalCluster")


def test_mean_and_standard_error_are_the_members_statistics(runs):
    paths = [runs / "cluster" / f"member_{k}" / "profiles.h5" for k in range(4)]
    avg = Profiles.load(runs / "cluster" / "profiles.h5")
    members = [Profiles.load(p) for p in paths]
    # the first frame (gamma = 0) is written at the start: no interpolation there
    stack = np.stack([m.field("phi")[:, 0] for m in members])
    assert np.allclose(avg.field("phi")[:, 0], stack.mean(0), rtol=0, atol=1e-15)
    assert np.allclose(avg.field("phi_stderr")[:, 0], stack.std(0, ddof=1) / 2, rtol=0, atol=1e-15)
    # standard error falls as 1/sqrt(members): variance of the mean of 2 against 4 members, ratio 2
    two = average([str(p) for p in paths[:2]], {"output_every": 0.01})
    var2 = np.mean(two.field("phi_stderr") ** 2)
    var4 = np.mean(avg.field("phi_stderr") ** 2)
    assert 2 / 1.6 < var2 / var4 < 2 * 1.6, var2 / var4


def test_a_scene_chain_runs_the_ensemble_and_recovers_from_its_average(runs, capsys):
    """[particles] members = 2 -> the averaged profiles -> [recover]: the stage's profiles are the
    average of the same members run by `suspflow ensemble` (seeds 0 and 1), and the recovery is
    judged against their measured sigma22."""
    d = runs / "chain"
    d.mkdir()
    scene = d / "chain.toml"
    scene.write_text(SCENE.format(strain=0.03) + "members = 2\n[recover]\nwindow = [1.0, 7.0, 0.01, 0.03]\n"
                     "mesh = [8, 2]\norder = 1\n")
    code, out, err = run_cli(["run", scene, "-o", d / "out", "-q"], capsys)
    assert code == 0, err
    avg = Profiles.load(d / "out" / "particles" / "profiles.h5")
    two = average([str(runs / "sequential" / f"member_{k}" / "profiles.h5") for k in range(2)],
                  {"output_every": 0.01})
    assert np.array_equal(avg.field("phi"), two.field("phi"))
    assert np.array_equal(avg.field("sigma22"), two.field("sigma22"))
    assert avg.attrs["ensemble"]["kind"] == "independent seeds"
    rec = Profiles.load(d / "out" / "recover.h5")
    report = rec.attrs["recovery"]
    assert report["judged_against"] == "data" and np.isfinite(report["rmse_sigma22_all"])
    assert "rmse_sigma22_all" in out


def _member_pid(member_dir):
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"simulate" in cmd and str(member_dir).encode() in cmd:
            return int(pid)
    return None


@pytest.mark.slow
def test_a_member_killed_with_sigkill_resumes_to_the_same_result(tmp_path):
    """With stresslets on: the killed member is retried by Dask, resumes from its checkpoint and ends
    bitwise where the uninterrupted (sequential) member ends."""
    scene = tmp_path / "tiny.toml"
    scene.write_text(SCENE.format(strain=0.08).replace('"walls", "contact"', '"walls", "contact", "stresslets"'))
    code = __import__("suspflow.cli", fromlist=["main"]).main(
        [str(a) for a in ["ensemble", scene, "-o", tmp_path / "ref", "--members", "2", "--sequential"]])
    assert code == 0
    proc = subprocess.Popen([sys.executable, "-m", "suspflow.cli", "ensemble", str(scene), "-o", str(tmp_path / "run"),
                             "--members", "2", "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    target = tmp_path / "run" / "member_1"
    killed = False
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None and not killed:
        pid = _member_pid(target)
        if pid and (target / "checkpoint.h5").exists():
            os.kill(pid, signal.SIGKILL)
            killed = True
        time.sleep(0.05)
    out, _ = proc.communicate(timeout=600)
    assert killed, "the member ended before it could be killed"
    assert proc.returncode == 0, out.decode()
    _same_profiles(tmp_path / "ref" / "profiles.h5", tmp_path / "run" / "profiles.h5")
    for k in range(2):
        assert np.array_equal(_positions(tmp_path / "ref" / f"member_{k}" / "trajectory.h5"),
                              _positions(tmp_path / "run" / f"member_{k}" / "trajectory.h5")), k
    assert "resumed" in (target / "member.log").read_text()


@pytest.mark.slow
def test_reseeded_members_start_from_the_jiggled_snapshot(tmp_path):
    """Paper Sec. 2.1: members restart from the original's frame at G0 - length after a jiggle of
    rms ~0.0077 a, run to G0, and their separation S(gamma) from the original is recorded; on a
    cluster (from the same original) they equal the sequential members bitwise."""
    from suspflow.cli import main

    scene = tmp_path / "tiny.toml"
    scene.write_text(SCENE.format(strain=0.06))
    base = ["ensemble", scene, "--members", "2", "--reseed-at", "0.06", "--reseed-length", "0.03"]
    assert main([str(a) for a in base + ["-o", tmp_path / "seq", "--sequential"]]) == 0
    assert main([str(a) for a in base + ["-o", tmp_path / "dsk", "--reseed-from", tmp_path / "seq" / "original"]]) == 0
    _same_profiles(tmp_path / "seq" / "profiles.h5", tmp_path / "dsk" / "profiles.h5")
    avg = Profiles.load(tmp_path / "seq" / "profiles.h5")
    ens = avg.attrs["ensemble"]
    assert ens["kind"] == "reseeded" and abs(ens["reseeded_at"] - 0.03) < 0.005
    assert np.allclose(avg.gamma, [0.03, 0.04, 0.05, 0.06])
    assert all(0.5 * 0.0077 < s < 1.2 * 0.0077 for s in ens["S0"]), ens["S0"]
    sep = np.array(ens["separation"]["S"])
    assert sep.shape == (2, 4) and np.all(sep > 0)
    # the members' first frames are the reseeding strain's: their own trajectories start there
    for k in range(2):
        t = h5py.File(tmp_path / "seq" / f"member_{k}" / "trajectory.h5", "r")
        assert abs(t["observables/strain/value"][0] - 0.03) < 0.005
        t.close()
    assert (tmp_path / "seq" / "separation.csv").read_text().startswith("strain,member_0,member_1")


@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(tmp_path, capsys):
    """Dask gives up after its 30 s connect timeout; the command says which address and what is allowed."""
    scene = tmp_path / "tiny.toml"
    scene.write_text(SCENE.format(strain=0.02))
    code, out, err = run_cli(["ensemble", scene, "-o", tmp_path / "ens", "--members", "2",
                              "--scheduler", "tcp://127.0.0.1:1"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "cannot reach the Dask scheduler 'tcp://127.0.0.1:1'" in err and "allowed:" in err
    assert not (tmp_path / "ens").exists()


def test_a_resumed_ensemble_keeps_the_earlier_runs_member_logs(runs, tmp_path):
    """Going on with an ensemble (or only averaging it again) appends to each member's log: the first
    run's lines (its speed, the only record of what it cost) are still there, under a line per run."""
    import shutil

    d = tmp_path / "ens"
    shutil.copytree(runs / "sequential", d)
    before = (d / "member_1" / "member.log").read_text()
    assert "particle-steps/s" in before and before.startswith("--- ")
    code = __import__("suspflow.cli", fromlist=["main"]).main(
        [str(a) for a in ["ensemble", runs / "tiny.toml", "-o", d, "--members", "2", "--sequential", "-q",
                          "--strain", "0.05"]])
    assert code == 0
    log = (d / "member_1" / "member.log").read_text()
    assert log.startswith(before)
    assert log.count("\n--- ") == 1 and "--strain 0.05" in log.splitlines()[len(before.splitlines())]
    assert "resumed at" in log[len(before):] and log.count("particle-steps/s") == 2


def test_the_local_clusters_workers_run_without_dasks_profiler_and_fast_ticks():
    """The LocalCluster's workers only wait on their members: Dask's statistical profiler (every 10 ms) and its
    20 ms ticks would take 15-17 % of a core from the members for two workers (benchmarks/bench_ensemble_overhead.py);
    the ensemble's workers run with LOCAL_CLUSTER_CONFIG, and the caller's own Dask settings are left as they were."""
    import dask

    from suspflow.ensemble import LOCAL_CLUSTER_CONFIG, connect

    client, cluster, where, n, _ = connect(workers=1, members=1)
    try:
        got = client.run(lambda: {k: __import__("dask").config.get(k) for k in LOCAL_CLUSTER_CONFIG})
    finally:
        client.close()
        cluster.close()
    assert where == "LocalCluster" and n == 1
    assert list(got.values()) == [LOCAL_CLUSTER_CONFIG]
    assert dask.config.get("distributed.worker.profile.enabled") is True
