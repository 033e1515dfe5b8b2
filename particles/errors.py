"""Errors of the particle engine that the command line reports as one line."""


class RunError(ValueError):
    """A run that cannot start or resume as asked (a checkpoint or trajectory that is not this run's,
    unreadable, truncated or foreign files in the output folder)."""
