"""The backends of the FCM solve and of the contact side, and the checks of a backend choice.

Plain Python (torch is not imported): the names and the one-line check that the Mobility, the
dynamics and the scene validation share; the torch backend itself is particles.backends.torch_fcm and
particles.backends.torch_effects, imported only when ``backend = "torch"`` is asked for.
"""

from __future__ import annotations

from ..errors import BackendError

__all__ = ["BACKENDS", "DEVICES", "PRECISIONS", "FLOAT32_TOL_FLOOR", "check_backend"]

BACKENDS = ("numba", "torch")
DEVICES = ("cpu", "cuda", "cuda:N")
PRECISIONS = ("float64", "float32")
#: Smallest relative tolerance of the stresslet CG (and the lubrication GMRES) accepted in
#: float32: the true strain-rate residual of a float32 solve stalls near 4e-7 (N = 30,
#: measured against the float64 operator; tests/particles/test_torch_backend.py), and the
#: float32 round-off of the FFTs grows with the grid, so 1e-5 keeps a factor 25 in hand.
FLOAT32_TOL_FLOOR = 1e-5


def check_backend(backend, device, precision, tols=()):
    """One-line BackendError for a backend / device / precision combination that cannot run.

    ``tols``: (name, value) pairs of relative tolerances the solve must reach.
    """
    if backend not in BACKENDS:
        raise BackendError(f"backend {backend!r}: allowed {', '.join(map(repr, BACKENDS))}")
    if precision not in PRECISIONS:
        raise BackendError(f"precision {precision!r}: allowed {', '.join(map(repr, PRECISIONS))}")
    if not isinstance(device, str) or not (device == "cpu" or device == "cuda" or (
            device.startswith("cuda:") and device[5:].isdigit())):
        raise BackendError(f"device {device!r}: allowed 'cpu', 'cuda' or 'cuda:N'")
    if backend == "numba" and device != "cpu":
        raise BackendError(f"device {device!r} needs backend 'torch' (the Numba kernels run on the CPU); "
                           "allowed: backend 'torch', or device 'cpu'")
    if backend == "numba" and precision != "float64":
        raise BackendError(f"precision {precision!r} needs backend 'torch' (the Numba kernels are float64); "
                           "allowed: backend 'torch', or precision 'float64'")
    if precision == "float32":
        for name, value in tols:
            if value is not None and value < FLOAT32_TOL_FLOOR:
                raise BackendError(f"{name} {value:g} cannot be reached in float32 (its solves stall near 4e-7 "
                                   f"relative); allowed: {name} >= {FLOAT32_TOL_FLOOR:g} with precision 'float32', "
                                   "or precision 'float64'")
