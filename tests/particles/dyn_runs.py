"""Helpers (tests only) for runs of the FCM dynamics in other processes: comparing two
run folders bitwise, counting frames on disk, running ``suspflow simulate`` and killing
a process with SIGKILL at a chosen moment."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from particles.trajectory.h5md import read_checkpoint, read_trajectory

ARRAYS = ("position", "image", "velocity", "stresslet", "contact_stress", "step", "time",
          "strain", "bulk_velocity")


def assert_same_trajectory(a, b):
    """Trajectories (every frame, every array) and final checkpoints of run folders a and b are bitwise equal."""
    ta, tb = read_trajectory(Path(a) / "trajectory.h5"), read_trajectory(Path(b) / "trajectory.h5")
    assert len(ta["step"]) == len(tb["step"]) > 2
    for key in ARRAYS:
        assert np.array_equal(ta[key], tb[key]), key
    ca, cb = read_checkpoint(Path(a) / "checkpoint.h5"), read_checkpoint(Path(b) / "checkpoint.h5")
    assert sorted(ca[0]) == sorted(cb[0])
    for key in ca[0]:
        assert np.array_equal(ca[0][key], cb[0][key]), key
    assert ca[1] == cb[1]


def frames_on_disk(path):
    try:
        return len(read_trajectory(path)["step"])
    except Exception:
        return 0


def suspflow_command(*args):
    """Command line of ``suspflow ARGS`` in a fresh interpreter of this environment."""
    exe = Path(sys.executable).with_name("suspflow")
    if exe.exists():
        return [str(exe), *map(str, args)]
    return [sys.executable, "-c", "import sys; from suspflow.cli import main; sys.exit(main())", *map(str, args)]


def simulate_command(scene, out, steps):
    return suspflow_command("simulate", scene, "-o", out, "--steps", steps, "-q")


def run_process(cmd, env=None, timeout=600):
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


def kill_when(proc, ready, delay=0.0, timeout=240):
    """SIGKILL ``proc`` ``delay`` seconds after ``ready()`` first holds; returns True if
    it was killed, False if it had ended by then."""
    deadline = time.time() + timeout
    try:
        while not ready():
            if proc.poll() is not None:
                return False
            assert time.time() < deadline, "process did not get ready"
            time.sleep(0.02)
        end = time.time() + delay
        while time.time() < end:
            if proc.poll() is not None:
                return False
            time.sleep(min(0.01, max(end - time.time(), 0.0)))
        if proc.poll() is not None:
            return False
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        return True
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
