"""torch is imported only by the torch backend, when it is asked for, checked by running the imports
(the import graph, circles and the dependency rule: tests/architecture/test_architecture.py)."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_torch_is_imported_only_for_the_torch_backend():
    code = ("import sys, particles, particles.motion.dynamics, particles.fcm.mobility, particles.motion.effects, particles.motion.newton\n"
            "assert 'torch' not in sys.modules, 'torch imported'\n"
            "import particles.backends.torch_effects, particles.backends.torch_fcm, particles.backends.torch_lubrication\n"
            "assert 'torch' not in sys.modules, 'torch imported by a backend module before use'\n")
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
