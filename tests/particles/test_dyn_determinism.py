"""Same scene, same seed, same trajectory (issue 15).

Separate ``suspflow simulate`` processes of one scene give bitwise identical
trajectories (planners "wisdom", the default, and "estimate"); a run killed with
SIGKILL at random moments, ten times, each time resumed in a new process, equals a
separate uninterrupted run bitwise, without and with stresslets. Each run is a fresh
interpreter, so nothing (FFTW plans in particular) is shared through the process.
"""

import json
import os
import subprocess
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from dyn_runs import assert_same_trajectory, frames_on_disk, kill_when, run_process, simulate_command
from particles.trajectory.h5md import read_checkpoint, read_trajectory
from particles.fcm.planning import WISDOM_ENV

SCENE = """
[channel]
H_y = 8.0
L_x = 8.0
L_z = 8.0
f_D = 0.144

[suspension]
kind = "monodisperse"
phi_B = 0.4

[particles]
effects = {effects}
dt = 4e-3
strain = 5.0
output_every = 0.004
checkpoint_every = 0.008
{extra}
"""
MONO = '["walls", "contact"]'
STRESSLETS = '["walls", "contact", "stresslets"]'


def write_scene(tmp_path, effects, extra=""):
    path = tmp_path / "scene.toml"
    path.write_text(SCENE.format(effects=effects, extra=extra))
    return path


def fresh_env(tmp_path):
    """This process's environment with a machine wisdom directory that does not exist yet."""
    return dict(os.environ, **{WISDOM_ENV: str(tmp_path / "machine_wisdom")})


@pytest.mark.parametrize("planner", ["wisdom", "estimate"])
def test_three_processes_give_bitwise_identical_trajectories(tmp_path, planner):
    scene = write_scene(tmp_path, STRESSLETS, f'planner = "{planner}"')
    env = fresh_env(tmp_path)
    runs = [tmp_path / f"r{k}" for k in range(3)]
    # started together: with "wisdom" the first to take the lock measures, the others import
    procs = [subprocess.Popen(simulate_command(scene, out, 60), env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) for out in runs]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    for other in runs[1:]:
        assert_same_trajectory(runs[0], other)
    assert np.any(read_trajectory(runs[0] / "trajectory.h5")["stresslet"] != 0)

    # provenance: what determined the round-off, in the trajectory and in the profiles
    provs = [read_trajectory(r / "trajectory.h5")["parameters"]["provenance"] for r in runs]
    for prov in provs:
        assert len(prov) == 1 and prov[0]["step"] == 0
        p = prov[0]
        assert p["planner"] == planner
        assert p["fftw_flag"] == {"wisdom": "FFTW_MEASURE", "estimate": "FFTW_ESTIMATE"}[planner]
        for name in ("numpy", "scipy", "pyfftw", "numba", "torch"):
            assert name in p["versions"]
        assert p["versions"]["numpy"] == np.__version__
        assert p["fftw"] and p["backend"].startswith("cpu")
        assert p["threads"]["fftw"] >= 1 and p["threads"]["numba"] >= 1
    if planner == "wisdom":
        assert len({p[0]["wisdom_sha256"] for p in provs}) == 1
        assert all(Path(p[0]["wisdom_source"]).parent == Path(env[WISDOM_ENV]) for p in provs)
        grid = "x".join(map(str, provs[0][0]["grid"]))
        assert Path(provs[0][0]["wisdom_source"]).name == f"{grid}-walls-fftw1.pkl"   # Mobility.plan_key
        # the first to take the lock measured, the other two imported its plans
        assert sorted(p[0]["wisdom_source_had_plans"] for p in provs) == [False, True, True]
        assert all((r / "fftw_wisdom.pkl").exists() for r in runs)
    else:
        assert not any((r / "fftw_wisdom.pkl").exists() for r in runs)
    with h5py.File(runs[0] / "profiles.h5", "r") as f:
        own = json.loads(f.attrs["provenance"])
        history = json.loads(f.attrs["history"])
    assert own["versions"]["numpy"] == np.__version__ and "threads" in own
    assert history[-1]["roundoff"][0]["planner"] == planner


def _stepping(out, launched_ns, more=0):
    """The process launched at ``launched_ns`` has opened the trajectory and written ``more`` + 1
    frames of its own (past start-up: imports, planning, Numba kernels loaded, first solve)."""
    try:
        counted = read_checkpoint(out / "checkpoint.h5")[1]["frames"]
    except Exception:
        counted = 0
    traj = out / "trajectory.h5"

    def ready():
        try:
            opened = os.stat(traj).st_mtime_ns > launched_ns
        except FileNotFoundError:
            return False
        return opened and frames_on_disk(traj) > counted + more
    return ready


def _check_killed_files(out, cfg_every):
    """A killed run leaves a readable trajectory and a checkpoint at most one interval behind."""
    if not (out / "checkpoint.h5").exists():
        return
    traj = read_trajectory(out / "trajectory.h5")
    _, scalars, _ = read_checkpoint(out / "checkpoint.h5")
    assert scalars["frames"] <= len(traj["step"])
    if len(traj["step"]):
        assert traj["strain"][-1] - scalars["strain"] <= cfg_every + 0.004 + 1e-12


@pytest.mark.parametrize("effects,steps", [pytest.param(MONO, 400, marks=pytest.mark.slow), (STRESSLETS, 600)],
                         ids=["monopoles", "stresslets"])
def test_sigkill_at_random_moments_resumed_in_new_processes(tmp_path, effects, steps):
    """Ten kills, each resumed in a new process, equal one uninterrupted run bitwise. The monopole
    case is slow (twelve processes, 25 CPU-seconds): the stresslet case checks the same kills and
    resumes with more state to restore (the stresslet CG's warm starts), and
    tests/particles/test_dyn_restart.py kills and resumes free-draining runs in the default suite."""
    scene = write_scene(tmp_path, effects)      # default planner ("wisdom")
    env = fresh_env(tmp_path)
    ref = tmp_path / "uninterrupted"
    launched = time.time_ns()
    proc = subprocess.Popen(simulate_command(scene, ref, steps), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    ready = _stepping(ref, launched)
    while not ready():
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        time.sleep(0.02)
    t_startup = (time.time_ns() - launched) * 1e-9
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-2000:]
    t_dyn = (time.time_ns() - launched) * 1e-9 - t_startup

    frames = len(read_trajectory(ref / "trajectory.h5")["step"])
    out = tmp_path / "killed"
    rng = np.random.default_rng(15)
    kills = []
    for trial in range(10):
        launched = time.time_ns()
        proc = subprocess.Popen(simulate_command(scene, out, steps), env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        if trial in (0, 5):
            # during start-up (imports, planning, inflation, file set-up): after a share of the
            # uninterrupted run's start-up time, or at its first own frame if that comes first
            stepping, until = _stepping(out, launched), time.time() + rng.uniform(0.0, t_startup)
            when, delay = (lambda: time.time() >= until or stepping()), 0.0
        else:
            # while stepping (frames and checkpoints being written): one or two frames after the
            # checkpoint's (a checkpoint every second frame), then within about one frame's time, so
            # that each kill takes the run a few frames on, however the machine's load stretches the
            # uninterrupted run's timing (a delay drawn as a share of the whole run let the eight
            # kills reach the end of the run when the uninterrupted one had been slowed)
            more = int(rng.integers(0, 2))
            when, delay = _stepping(out, launched, more), rng.uniform(0.0, t_dyn / frames)
        assert kill_when(proc, when, delay), f"trial {trial}: the run ended before the kill"
        kills.append(round((time.time_ns() - launched) * 1e-9, 3))      # seconds after the launch
        _check_killed_files(out, 0.008)
    run_process(simulate_command(scene, out, steps), env=env)
    assert_same_trajectory(out, ref)
    prov = read_trajectory(out / "trajectory.h5")["parameters"]["provenance"]
    steps_started = [p["step"] for p in prov]
    assert steps_started == sorted(steps_started) and len(prov) >= 2, (kills, steps_started)
    assert read_checkpoint(out / "checkpoint.h5")[1]["step"] == steps


# --------------------------------------------------------------------------- in-process pieces

def test_estimate_plans_ignore_earlier_measured_wisdom():
    """FFTW answers an ESTIMATE request with an earlier MEASURE plan of the same transform;
    the solver plans ESTIMATE on an empty wisdom (and leaves the process wisdom as it was)."""
    import pyfftw

    from particles import Box, StokesSolver
    from particles.fcm.planning import wisdom_digest

    box = Box(8.0, 8.0, 8.0)        # 24 x 25 x 24: MEASURE usually picks other algorithms (2.7e-15 apart)
    force = np.random.default_rng(1).normal(size=(3,) + StokesSolver(box, 1 / 3, planner="FFTW_ESTIMATE").grid.shape)

    def velocity(planner):
        st = StokesSolver(box, 1 / 3, planner=planner)
        st.force[...] = force
        return st.solve((0.0, 0.0, 1.0)).copy()

    before = velocity("FFTW_ESTIMATE")
    measured = velocity("FFTW_MEASURE")
    wisdom = wisdom_digest(pyfftw.export_wisdom())
    after = velocity("FFTW_ESTIMATE")
    assert wisdom_digest(pyfftw.export_wisdom()) == wisdom    # entries kept (order may change)
    assert np.array_equal(before, after)
    np.testing.assert_allclose(measured, before, rtol=0, atol=1e-12 * np.abs(before).max())


def test_mobility_solve_is_bitwise_independent_of_the_thread_count():
    import numba as nb

    from particles import Box, Mobility

    rng = np.random.default_rng(4)
    box = Box(8.0, 8.0, 8.0)
    n = 30
    pos = rng.uniform(0.0, 1.0, (n, 3)) * box.lengths
    forces = rng.normal(size=(n, 3))
    out = []
    for threads in sorted({1, nb.config.NUMBA_NUM_THREADS}):
        mob = Mobility(box, np.ones(n), stresslets=True, tol=1e-6, threads=threads, planner="FFTW_ESTIMATE")
        res = mob.solve(pos, forces, body_force=(0.0, 0.0, 0.1))
        out.append((res.velocities, res.rotations, res.stresslets, res.cg_iterations))
    nb.set_num_threads(nb.config.NUMBA_NUM_THREADS)
    for a, b in zip(out[0], out[-1]):
        assert np.array_equal(a, b)


SOLVE_SCRIPT = """
import hashlib
import numpy as np
from particles import Box, Mobility
box = Box(30.0, 12.0, 30.0)
rng = np.random.default_rng(5)
n = 4200                      # CG vectors of 21000 entries: OpenBLAS threads its dot products
pos = rng.uniform(0, 1, (n, 3)) * box.lengths
mob = Mobility(box, np.ones(n), grid_spacing=1.0, stresslets=True, tol=1e-3, max_iter=5,
               planner="FFTW_ESTIMATE")
res = mob.solve(pos, rng.normal(size=(n, 3)), body_force=(0, 0, 0.1))
print(hashlib.sha256(res.velocities.tobytes() + res.stresslets.tobytes()).hexdigest(), res.cg_iterations)
"""


def test_stresslet_solve_is_bitwise_independent_of_blas_and_numba_threads(tmp_path):
    """The stresslet CG sums its dot products itself: np.vdot went to BLAS, whose threaded
    sums differed between OPENBLAS_NUM_THREADS = 1 and 2 (measured on this solve)."""
    import sys

    script = tmp_path / "solve.py"
    script.write_text(SOLVE_SCRIPT)
    out = set()
    for blas, numba in ((1, 1), (2, 2), (1, 2)):
        env = dict(os.environ, OPENBLAS_NUM_THREADS=str(blas), OMP_NUM_THREADS=str(blas),
                   NUMBA_NUM_THREADS=str(numba))
        out.add(run_process([sys.executable, str(script)], env=env).strip())
    assert len(out) == 1, out


def test_resume_across_planners(tmp_path):
    """"wisdom" and "measure" resume from the run's own plans (interchangeable); "estimate"
    plans differently and is refused; a checkpoint from before the planner key resumes."""
    from dyn_doubles import FD_CONFIG, free_draining
    from particles.motion.dynamics import SimConfig, simulate

    cfg = SimConfig(**FD_CONFIG, planner="measure")
    simulate(cfg, tmp_path, steps=5, progress=False, mobility_factory=free_draining)
    simulate(SimConfig(**FD_CONFIG), tmp_path, steps=8, progress=False, mobility_factory=free_draining)
    with pytest.raises(ValueError, match="differs in planner"):
        simulate(SimConfig(**FD_CONFIG, planner="estimate"), tmp_path, steps=10, progress=False,
                 mobility_factory=free_draining)
    # a checkpoint written before the key existed: its run measured its own plans
    ckpt = tmp_path / "checkpoint.h5"
    with h5py.File(ckpt, "r+") as f:
        params = json.loads(f.attrs["parameters"])
        del params["planner"]
        f.attrs["parameters"] = json.dumps(params)
    lines = simulate(SimConfig(**FD_CONFIG), tmp_path, steps=10, progress=False, mobility_factory=free_draining)
    assert lines[1].startswith("resumed at step 8")
