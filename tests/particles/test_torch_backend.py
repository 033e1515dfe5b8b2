"""The torch backend of particles.Mobility against the Numba/FFTW one (issue 13).

Parity in float64 on the CPU: velocities, rotations, stresslets, wall stress and the
fluid field to 1e-10 relative on walled and periodic boxes, mono- and bidisperse, with
envelopes crossing the walls and wrapping the periodic directions; the same trajectory to
1e-8 over 200 steps with contacts, with the same file layout, and a run resumed across
backends. float32 against float64 measured. Bad backends, devices and precisions are
one-line errors before work. With a CUDA device the same parity runs there.
"""

import warnings

import h5py
import numpy as np
import pytest

import particles.backends.torch_fcm as T
import particles.backends.torch_preflight as P
from particles import Box, Mobility
from particles.motion.dynamics import SimConfig, simulate
from particles.errors import BackendError, RunError
from particles.trajectory.h5md import read_checkpoint, read_trajectory

torch = pytest.importorskip("torch")
CUDA = torch.cuda.is_available()
DEVICES = ["cpu"] + (["cuda"] if CUDA else [])


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-300))


def scene(walls, bidisperse, n=14, seed=3):
    """n spheres (radii 1, or 1 and 0.6) anywhere between the walls (envelopes cross them) or
    in a periodic box, some near the periodic faces; forces, torques, a driving force."""
    rng = np.random.default_rng(seed)
    box = Box(8.0, 7.0, 9.0, walls=walls)
    radii = np.where(np.arange(n) % 2 == 0, 1.0, 0.6 if bidisperse else 1.0)
    lo = [0.0, 0.8, 0.0] if walls else [0.0, 0.0, 0.0]
    hi = [8.0, 6.2, 9.0] if walls else [8.0, 7.0, 9.0]
    pos = rng.uniform(lo, hi, (n, 3))
    pos[0, [0, 2]] = [7.9, 0.05]                  # stencil wrapping x and z
    if walls:
        pos[1, 1] = 0.6 * radii[1]               # envelope well across the wall
    return box, radii, pos, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("walls", [True, False], ids=["walls", "periodic"])
@pytest.mark.parametrize("bidisperse", [False, True], ids=["mono", "bi"])
def test_float64_parity(walls, bidisperse, device):
    box, radii, pos, forces, torques = scene(walls, bidisperse)
    out = {}
    for backend, dev in (("numba", "cpu"), ("torch", device)):
        mob = Mobility(box, radii, grid_spacing=0.4, stresslets=True, tol=1e-9, planner="FFTW_ESTIMATE",
                       backend=backend, device=dev)
        out[backend] = mob.solve(pos, forces, torques, body_force=(0.0, 0.0, 0.3), fluid=True)
    a, b = out["numba"], out["torch"]
    assert a.cg_iterations == b.cg_iterations > 5
    for key in ("velocities", "rotations", "stresslets"):
        assert rel(getattr(b, key), getattr(a, key)) < 1e-10, key
    # the strain rates left are CG residuals (~1e-10): compared on the scale of the gradients
    assert np.abs(b.strain_rates - a.strain_rates).max() < 1e-10 * np.abs(a.rotations).max()
    assert rel(b.fluid.u, a.fluid.u) < 1e-10
    if walls:
        assert rel(b.wall_stress, a.wall_stress) < 1e-10
        assert rel(b.force_on_fluid, a.force_on_fluid) < 1e-10


@pytest.mark.parametrize("device", DEVICES)
def test_lubricated_solve_parity(device):
    """The coupled lubrication solve (GMRES on velocities and rotation rates, force-torque solves of
    either backend): close pairs, a sphere at each wall, mono table (grid a/3)."""
    box = Box(8.0, 7.0, 9.0, walls=True)
    pos = np.array([[2.0, 3.0, 2.0], [4.02, 3.1, 2.2], [3.0, 1.03, 6.0], [6.0, 5.95, 6.5], [5.1, 3.5, 7.6]])
    rng = np.random.default_rng(5)
    forces, torques = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    out = {}
    for backend, dev in (("numba", "cpu"), ("torch", device)):
        mob = Mobility(box, np.ones(5), grid_spacing=1 / 3, stresslets=True, tol=1e-9, lubrication=True,
                       lubrication_tol=1e-9, planner="FFTW_ESTIMATE", backend=backend, device=dev)
        out[backend] = mob.solve(pos, forces, torques, body_force=(0.0, 0.0, 0.3))
    a, b = out["numba"], out["torch"]
    assert a.lubrication_iterations >= 3
    for key in ("velocities", "rotations", "lubrication_forces", "lubrication_torques", "lubrication_stress"):
        assert rel(getattr(b, key), getattr(a, key)) < 1e-8, key


@pytest.mark.parametrize("walls", [True, False], ids=["walls", "periodic"])
def test_monopole_parity_and_grid_quantities(walls):
    """Monopoles only (one Stokes solve), and the wall-gradient field the quadrature uses."""
    box, radii, pos, forces, _ = scene(walls, True, n=20, seed=5)
    m1 = Mobility(box, radii, stresslets=False, planner="FFTW_ESTIMATE")
    m2 = Mobility(box, radii, stresslets=False, backend="torch")
    a = m1.solve(pos, forces, body_force=(0.1, 0.0, 0.3))
    b = m2.solve(pos, forces, body_force=(0.1, 0.0, 0.3))
    assert a.solves == b.solves == 1
    assert rel(b.velocities, a.velocities) < 1e-10
    if walls:
        assert rel(m2._torch.wall_gradient_numpy(), m1.stokes.wall_gradient) < 1e-10


def test_float32_error_and_floor():
    """float32 against float64: the error of a monopole solve and the floor of the stresslet
    CG, measured as the true strain-rate residual of the float32 stresslets in the float64
    operator (the reason FLOAT32_TOL_FLOOR is what it is)."""
    box, radii, pos, forces, _ = scene(True, False, n=20, seed=7)
    body = (0.0, 0.0, 0.3)
    ref = Mobility(box, radii, stresslets=False, backend="torch").solve(pos, forces, body_force=body)
    f32 = Mobility(box, radii, stresslets=False, backend="torch", precision="float32").solve(pos, forces,
                                                                                             body_force=body)
    err = rel(f32.velocities, ref.velocities)
    assert 1e-9 < err < 1e-5                      # float32 round-off, not float64's, and not worse
    m64 = Mobility(box, radii, stresslets=True, tol=1e-12, backend="torch")
    m64._nsolves, m64._timings = 0, {}
    m64._set_positions(pos)
    _, grad, _ = m64._stokes(forces, None, np.array(body))
    e0 = m64._strain_coords(grad)
    m32 = Mobility(box, radii, stresslets=True, tol=T.FLOAT32_TOL_FLOOR, backend="torch", precision="float32")
    s = m64._strain_coords(m32.solve(pos, forces, body_force=body).stresslets)
    true = np.linalg.norm(e0 - m64._apply(s)[0]) / np.linalg.norm(e0)
    assert true < 2 * T.FLOAT32_TOL_FLOOR          # the floor is reachable ...
    with pytest.raises(BackendError, match="cannot be reached in float32"):
        Mobility(box, radii, stresslets=True, tol=1e-8, backend="torch", precision="float32")


@pytest.mark.parametrize("kwargs, match", [
    (dict(backend="jax"), "backend 'jax': allowed 'numba', 'torch'"),
    (dict(backend="torch", precision="float16"), "precision 'float16': allowed"),
    (dict(backend="torch", device="tpu"), "device 'tpu': allowed 'cpu', 'cuda' or 'cuda:N'"),
    (dict(device="cuda"), "device 'cuda' needs backend 'torch'"),
    (dict(precision="float32"), "precision 'float32' needs backend 'torch'"),
    (dict(backend="torch", precision="float32", tol=1e-7), "tol 1e-07 cannot be reached in float32"),
    (dict(backend="torch", precision="float32", stresslets=False, lubrication=True),
     "lubrication_tol 1e-08 cannot be reached in float32"),
])
def test_bad_backend_arguments(kwargs, match):
    box, radii, *_ = scene(True, False)
    with pytest.raises(BackendError, match=match) as info:
        Mobility(box, radii, **kwargs)
    assert "\n" not in str(info.value) and "allowed" in str(info.value)


@pytest.mark.skipif(CUDA, reason="a CUDA device is present")
def test_missing_cuda_device():
    box, radii, *_ = scene(True, False)
    with pytest.raises(BackendError, match="sees no CUDA device.*allowed: device 'cpu'"):
        Mobility(box, radii, backend="torch", device="cuda")


def test_out_of_memory_refused_before_allocation(monkeypatch):
    """A problem larger than the device's free memory: one line before any allocation (the
    free-memory query is replaced, as if a 1 GiB device were the CPU)."""
    box = Box(120.0, 120.0, 120.0)
    monkeypatch.setattr(T, "device_free_bytes", lambda device: 1 << 30)
    with pytest.raises(BackendError, match=r"needs about \d+\.\d\d GiB, 1\.00 GiB are free; allowed: a coarser"):
        P.preflight(box, np.ones(10), 1 / 3, device="cpu")
    with pytest.raises(BackendError, match="GiB are free"):
        Mobility(box, np.ones(10), backend="torch")
    need = T.memory_estimate(Mobility(Box(8.0, 7.0, 9.0), np.ones(4), backend="numba").grid, 4, 15, "float64")
    assert 1e6 < need < 1e9


# ----------------------------------------------------------------------------- dynamics

CONFIG = dict(L_x=8.0, H_y=8.0, L_z=8.0, f_D=0.144, phi_B=0.4, dt=4e-3, strain=100.0, output_every=0.01,
              checkpoint_every=0.05, planner="estimate", seed=2)


def _run(tmp, name, steps, **kw):
    cfg = SimConfig(**{**CONFIG, **kw})
    lines = simulate(cfg, tmp / name, steps=steps, progress=False)
    return read_trajectory(tmp / name / "trajectory.h5"), lines


@pytest.mark.parametrize("effects", [("walls", "contact"), ("walls", "contact", "stresslets")],
                         ids=["monopoles", "stresslets"])
def test_trajectory_parity_200_steps(tmp_path, effects):
    """200 steps (strain 0.125, with contacts) with both backends: positions, velocities,
    stresslets and contact stresses within 1e-8; the files have the same layout."""
    a, _ = _run(tmp_path, "numba", 200, effects=effects)
    b, lines = _run(tmp_path, "torch", 200, effects=effects, backend="torch")
    assert any("backend torch (cpu, float64)" in line for line in lines)
    assert len(a["step"]) == len(b["step"]) >= 3
    assert np.array_equal(a["step"], b["step"]) and np.array_equal(a["image"], b["image"])
    assert float(np.abs(a["position"] - b["position"]).max()) < 1e-8
    for key in ("velocity", "stresslet", "contact_stress"):
        if np.abs(a[key]).max() > 0:
            assert rel(b[key], a[key]) < 1e-8, key
    assert np.abs(a["contact_stress"]).max() > 0          # contacts were active
    ca, cb = read_checkpoint(tmp_path / "numba" / "checkpoint.h5"), read_checkpoint(tmp_path / "torch" /
                                                                                    "checkpoint.h5")
    assert sorted(ca[0]) == sorted(cb[0]) and sorted(ca[1]) == sorted(cb[1])
    assert all(ca[0][k].shape == cb[0][k].shape and ca[0][k].dtype == cb[0][k].dtype for k in ca[0])
    with h5py.File(tmp_path / "numba" / "trajectory.h5") as fa, h5py.File(tmp_path / "torch" / "trajectory.h5") as fb:
        names_a, names_b = [], []
        fa.visit(names_a.append)
        fb.visit(names_b.append)
        assert names_a == names_b


def test_resume_across_backends(tmp_path):
    """A numba run resumed by the torch backend continues the same trajectory (to round-off),
    and the summary notes that the round-off provenance changed."""
    a, _ = _run(tmp_path, "one", 120, effects=("walls", "contact"))
    _run(tmp_path, "two", 60, effects=("walls", "contact"))
    b, lines = _run(tmp_path, "two", 120, effects=("walls", "contact"), backend="torch")
    assert np.array_equal(a["step"], b["step"])
    assert float(np.abs(a["position"] - b["position"]).max()) < 1e-8
    assert any("differ from the previous segment" in line and "backend" in line for line in lines)


def test_run_refuses_bad_backend_before_writing(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(RunError, match="tol 1e-06 cannot be reached in float32"):
        simulate(SimConfig(**{**CONFIG, "backend": "torch", "precision": "float32", "tol": 1e-6}), out, steps=1,
                 progress=False)
    if not CUDA:
        with pytest.raises(RunError, match="sees no CUDA device"):
            simulate(SimConfig(**{**CONFIG, "backend": "torch", "device": "cuda"}), out, steps=1, progress=False)
    assert not out.exists()


def test_float32_run(tmp_path):
    """A float32 run of the same scene stays within float32 round-off of float64 over 50 steps."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a, _ = _run(tmp_path, "f64", 50, effects=("walls", "contact"), backend="torch")
        b, _ = _run(tmp_path, "f32", 50, effects=("walls", "contact"), backend="torch", precision="float32")
    err = float(np.abs(a["position"] - b["position"]).max())
    assert 1e-12 < err < 1e-4
