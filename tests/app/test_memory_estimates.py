"""One memory estimate per engine (continuum.memory, inverse.memory, particles.memory), one check of an
estimate against this machine's memory (continuum.memory.memory_problem); the stages only ask them."""

import ast
from pathlib import Path
from types import SimpleNamespace

import pytest

from continuum import memory as cmem, profiles
from inverse import memory as imem
from inverse.quadrature import VALIDATION_SHAPE
from particles import memory as pmem
from suspflow import resources
from suspflow.stages import learn, particles as particles_stage, recover

ROOT = Path(__file__).resolve().parents[2]
BASE = 200 * 2**20


def test_one_check_and_one_machine_memory():
    assert resources.memory_problem is cmem.memory_problem
    assert resources.machine_memory is cmem.machine_memory is profiles.machine_memory
    assert cmem.memory_problem(3 * 2**30, "what", "less", have=2**30) == (
        "would need about 3 GiB (what), more than this machine's 1 GiB; allowed: less")
    assert cmem.memory_problem(2**30, "what", "less", have=2**30) is None


def test_recovery_estimates_are_the_engines_numbers():
    need, what = recover.memory_estimate({"mesh": [64, 32], "order": 2}, 1)
    assert need == BASE + 129 * 65 * 2700 + 64 * 32 * 700 == cmem.fe_recovery_bytes((64, 32), 2)[0]
    assert what == "8.38e+03 unknowns (Q2 on 64 x 32)"
    need, what = recover.memory_estimate({"method": "gnn", "quadrature": [32, 16], "width0": 20, "n_bases": 3}, 2)
    points = 32 * 16 + VALIDATION_SHAPE[0] * VALIDATION_SHAPE[1]
    assert need == points * 80 * 32 * 2 == imem.gnn_bytes(points, 20, 3, 2)[0]
    assert what == "32 x 16 quadrature points, widest basis 80"


def test_learn_sbm_and_particle_estimates_are_the_engines_numbers():
    need, what = learn.memory_estimate({"width": 16, "depth": 2, "n_y": 64, "batch": 4, "dtype": "float32"})
    assert need == 4 * (4 * 2180 + 2 * 2 * 16 * 4 * 64 * 4) + BASE == imem.mor_bytes(16, 2, 64, 4, "float32")[0]
    assert what == "2.18e+03 weights (width 16, depth 2, float32)"
    assert cmem.sbm_bytes(91, 201, 64, 2, 1) == 8 * 91 * (16 * 201 + 2 * 129 * 2) == 2716896
    assert cmem.profiles_bytes(41, 21, 3) == 8 * (41 + 21 + 3 * 41 * 21)
    cfg = SimpleNamespace(L_x=10.0, H_y=10.0, L_z=10.0, kind="monodisperse", phi_B=0.3, lam=1.0, beta=0.0,
                          grid_spacing=0.5)
    need, n, n_grid = particles_stage.memory_estimate(cfg)
    assert (need, n, n_grid) == pmem.run_bytes(cfg)
    assert n_grid == 20 * 28 * 20 and n == pytest.approx(71.61972439)
    assert need == pytest.approx(n_grid * 512 + n * 64 * 1024, rel=1e-15)


def test_the_app_layer_holds_no_memory_constants():
    found = []
    for path in sorted((ROOT / "suspflow").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Assign):
                names = [t.id for t in node.targets if isinstance(t, ast.Name)]
                found += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names if n.startswith("BYTES")]
    assert not found, "memory constants outside the engines' memory modules: " + ", ".join(found)
