"""Checkpoint/resume (bitwise) and SIGKILL safety of the FCM dynamics output."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from dyn_doubles import FD_CONFIG, free_draining
from dyn_runs import assert_same_trajectory, frames_on_disk, kill_when
from particles.motion.dynamics import SimConfig, simulate
from particles.trajectory.h5md import read_checkpoint, read_trajectory

HERE = Path(__file__).parent


def test_resume_is_bitwise_free_draining(tmp_path):
    cfg = SimConfig(**FD_CONFIG)
    simulate(cfg, tmp_path / "a", steps=300, progress=False, mobility_factory=free_draining)
    simulate(cfg, tmp_path / "b", steps=130, progress=False, mobility_factory=free_draining)
    lines = simulate(cfg, tmp_path / "b", steps=300, progress=False, mobility_factory=free_draining)
    assert lines[1].startswith("resumed at step 130")
    assert_same_trajectory(tmp_path / "a", tmp_path / "b")


def test_resume_is_bitwise_fcm_with_stresslets(tmp_path):
    """Real FCM mobility with stresslets (warm-started CG, its start fused into the force solve) and
    FFTW wisdom. Step 13 is inside a run of fused starts (a resume without the checkpoint's
    warm_reference_* would solve it unfused, and differ in the last bits)."""
    cfg = SimConfig(L_x=8.0, H_y=8.0, L_z=8.0, f_D=0.144, dt=4e-3, strain=5.0, output_every=0.004,
                    checkpoint_every=0.02, effects=("walls", "contact", "stresslets"))
    simulate(cfg, tmp_path / "a", steps=40, progress=False)
    simulate(cfg, tmp_path / "b", steps=13, progress=False)
    arrays, _, _ = read_checkpoint(tmp_path / "b" / "checkpoint.h5")
    n = arrays["positions"].shape[0]
    assert arrays["warm_reference_strain"].shape == (1, n, 5) and arrays["warm_reference_age"][0] == 12
    assert arrays["warm_reference_positions"].shape == (1, n, 3)
    simulate(cfg, tmp_path / "b", steps=40, progress=False)
    assert_same_trajectory(tmp_path / "a", tmp_path / "b")
    assert np.any(read_trajectory(tmp_path / "a" / "trajectory.h5")["stresslet"] != 0)
    with h5py.File(tmp_path / "a" / "checkpoint.h5", "r+") as f:
        del f["warm_reference_strain"]
        f["warm_reference_strain"] = np.zeros((1, n, 3))
    before = (tmp_path / "a" / "trajectory.h5").read_bytes()
    from particles.motion.dynamics import RunError

    with pytest.raises(RunError, match=rf"of shapes \(1, {n}, 5\), \(1, {n}, 3\), \(1,\), \(1, {n}, 3\); allowed: \(k, {n}, 5\)"):
        simulate(cfg, tmp_path / "a", steps=50, progress=False)
    assert (tmp_path / "a" / "trajectory.h5").read_bytes() == before


def test_resume_refuses_a_different_run(tmp_path):
    simulate(SimConfig(**FD_CONFIG), tmp_path, steps=5, progress=False, mobility_factory=free_draining)
    other = SimConfig(**{**FD_CONFIG, "dt": 2e-3})
    with pytest.raises(ValueError, match="differs in dt"):
        simulate(other, tmp_path, steps=10, progress=False, mobility_factory=free_draining)


def test_h5md_layout(tmp_path):
    simulate(SimConfig(**FD_CONFIG), tmp_path, steps=20, progress=False, mobility_factory=free_draining)
    with h5py.File(tmp_path / "trajectory.h5", "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert "name" in f["h5md/author"].attrs and "name" in f["h5md/creator"].attrs
        box = f["particles/all/box"]
        assert box.attrs["dimension"] == 3
        assert [b.decode() for b in box.attrs["boundary"]] == ["periodic", "none", "periodic"]
        edges = box["edges"]  # a time series, as MDAnalysis's H5MD reader expects
        assert edges["value"].shape == (f["particles/all/position/value"].shape[0], 3)
        np.testing.assert_array_equal(edges["value"][()], 10.0)
        assert edges["step"].id == f["particles/all/position/step"].id
        assert not any("unit" in f[p].attrs for p in ("particles/all/position/time", "particles/all/position/value"))
        for name in ("position", "image", "velocity", "stresslet", "contact_stress"):
            g = f["particles/all"][name]
            assert set(g) == {"step", "time", "value"}
            assert g["value"].shape[0] == g["step"].shape[0]
        assert f["particles/all/velocity/step"].id == f["particles/all/position/step"].id
        assert f["observables/strain/value"].shape == f["particles/all/position/step"].shape
        assert json.loads(f["parameters"].attrs["config"])["dt"] == 4e-3


KILL_SCRIPT = """
import json, sys
sys.path.insert(0, {here!r})
from dyn_doubles import free_draining
from particles.motion.dynamics import SimConfig, simulate
simulate(SimConfig(**json.loads(sys.argv[1])), sys.argv[2], steps=int(sys.argv[3]),
         progress=False, mobility_factory=free_draining)
"""


@pytest.mark.parametrize("kill_after_frames", [6, 17])
def test_sigkill_leaves_readable_files_and_resume_matches(tmp_path, kill_after_frames):
    steps = 2500
    cfg = dict(FD_CONFIG)
    script = tmp_path / "run.py"
    script.write_text(KILL_SCRIPT.format(here=str(HERE)))
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, str(script), json.dumps(cfg), str(out), str(steps)])
    assert kill_when(proc, lambda: frames_on_disk(out / "trajectory.h5") >= kill_after_frames), \
        "run ended before it could be killed"
    traj = read_trajectory(out / "trajectory.h5")
    arrays, scalars, _ = read_checkpoint(out / "checkpoint.h5")
    lost = traj["strain"][-1] - scalars["strain"]
    assert lost <= cfg["checkpoint_every"] + cfg["output_every"]
    assert scalars["frames"] <= len(traj["step"])
    simulate(SimConfig(**cfg), out, steps=steps, progress=False, mobility_factory=free_draining)
    simulate(SimConfig(**cfg), tmp_path / "straight", steps=steps, progress=False,
             mobility_factory=free_draining)
    assert_same_trajectory(out, tmp_path / "straight")


def test_mdanalysis_reads_the_trajectory(tmp_path):
    """MDAnalysis's H5MD reader: the same positions, velocities, box and times that suspflow wrote."""
    pytest.importorskip("MDAnalysis")
    from MDAnalysis.coordinates.H5MD import H5MDReader

    simulate(SimConfig(**FD_CONFIG), tmp_path, steps=150, progress=False, mobility_factory=free_draining)
    ours = read_trajectory(tmp_path / "trajectory.h5")
    r = H5MDReader(str(tmp_path / "trajectory.h5"), convert_units=False)
    assert r.n_frames == ours["position"].shape[0] >= 2
    for k, ts in enumerate(r):
        np.testing.assert_allclose(ts.positions, ours["position"][k], rtol=1e-6)  # MDAnalysis keeps float32
        np.testing.assert_allclose(ts.velocities, ours["velocity"][k], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(ts.dimensions, [*ours["edges"], 90, 90, 90])
        assert ts.time == pytest.approx(ours["time"][k])
    r.close()


def test_resume_is_bitwise_with_lubrication(tmp_path):
    """With the lubrication effect the checkpoint also keeps the inner warm starts of the coupled
    solve (lubrication_guess) and its start (U, W) (lubrication_start), so a resumed run is the
    uninterrupted one bit for bit; a checkpoint whose lubrication_guess or lubrication_start has the
    wrong shape, or a start that is not finite, is a one-line error naming what is allowed, and the
    run's files stay as they were."""
    cfg = SimConfig(L_x=8.0, H_y=8.0, L_z=8.0, f_D=0.144, phi_B=0.3, dt=2e-3, strain=1.0, output_every=2e-4,
                    checkpoint_every=5e-4, inflation_steps=2, planner="estimate",
                    effects=("walls", "contact", "stresslets", "lubrication"))
    simulate(cfg, tmp_path / "a", steps=14, progress=False)
    simulate(cfg, tmp_path / "b", steps=7, progress=False)
    arrays, _, _ = read_checkpoint(tmp_path / "b" / "checkpoint.h5")
    n = arrays["positions"].shape[0]
    assert arrays["lubrication_guess"].shape[1:] == (n, 3, 3) and arrays["lubrication_guess"].shape[0] >= 3
    assert arrays["lubrication_start"].shape == (6 * n,) and np.all(np.isfinite(arrays["lubrication_start"]))
    simulate(cfg, tmp_path / "b", steps=14, progress=False)
    assert_same_trajectory(tmp_path / "a", tmp_path / "b")
    from particles.motion.dynamics import RunError

    before = {p.name: p.read_bytes() for p in (tmp_path / "a").iterdir()}
    for bad, message in ((np.zeros(6 * n + 6), rf"lubrication_start of shape \({6 * n + 6},\); allowed: \({6 * n},\) finite"),
                         (np.full(6 * n, np.nan), rf"lubrication_start of shape \({6 * n},\), not finite; allowed")):
        with h5py.File(tmp_path / "a" / "checkpoint.h5", "r+") as f:
            good = f["lubrication_start"][()]
            del f["lubrication_start"]
            f["lubrication_start"] = bad
        with pytest.raises(RunError, match=message) as err:
            simulate(cfg, tmp_path / "a", steps=20, progress=False)
        assert "\n" not in str(err.value)
        assert (tmp_path / "a" / "trajectory.h5").read_bytes() == before["trajectory.h5"]
        with h5py.File(tmp_path / "a" / "checkpoint.h5", "r+") as f:
            del f["lubrication_start"]
            f["lubrication_start"] = good
    with h5py.File(tmp_path / "a" / "checkpoint.h5", "r+") as f:
        del f["lubrication_guess"]
        f["lubrication_guess"] = np.zeros((3, n + 1, 3, 3))
    with pytest.raises(RunError, match=rf"lubrication_guess of shape \(3, {n + 1}, 3, 3\); allowed: \(k, {n}, 3, 3\)"):
        simulate(cfg, tmp_path / "a", steps=20, progress=False)
