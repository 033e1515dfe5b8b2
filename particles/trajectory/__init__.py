"""Trajectory I/O: H5MD trajectories and checkpoints, phase-averaged profiles, the stress bookkeeping of a run."""
