"""Errors of the particle engine that the command line reports as one line."""


class RunError(ValueError):
    """A run that cannot start or resume as asked (a checkpoint or trajectory that is not this run's,
    unreadable, truncated or foreign files in the output folder)."""


class ConvergenceWarning(UserWarning):
    """An iterative solve (the stresslet conjugate gradients) stopped before its tolerance; the
    message names the iterations and the residual it reached."""


class BackendError(ValueError):
    """A backend, device or precision that cannot run the problem as asked (no CUDA device, too
    little device memory, a tolerance float32 cannot reach); the message names what is allowed."""
