"""Migration in the small monodisperse FCM channel (slow: about 30-60 min on one core;
recorded output in benchmarks/results/fcm_migration_small_mono_fcm.md).

At h = 5a the centreline enriches, but the near-wall layer densifies with the
layering rather than thinning (see the recorded table), so only the centreline
enrichment and conservation are asserted."""

import os
from pathlib import Path

import numpy as np
import pytest

from particles.averages import trajectory_profiles
from suspflow.pipeline import run_stage
from suspflow.scenes import load_scene

CASES = Path(__file__).parents[2] / "cases"


def regions(prof, species="all"):
    phi = prof.field("phi", species)
    phi = 0.5 * (phi + phi[::-1])
    H = prof.y[-1] + prof.y[0]
    centre = np.abs(prof.y - H / 2) < 1.0
    wall = (prof.y < 2.0) | (prof.y > H - 2.0)
    return phi, centre, wall


def out_dir(tmp_path, name):
    keep = os.environ.get("SUSPFLOW_MIGRATION_OUT")
    return Path(keep) / name if keep else tmp_path / name


@pytest.mark.slow
def test_monodisperse_centreline_enriches(tmp_path):
    scene = load_scene(CASES / "small_mono_fcm.toml")
    out = out_dir(tmp_path, "small_mono_fcm")
    run_stage(scene, "particles", out, progress=False, strain=60.0)
    prof = trajectory_profiles(out / "trajectory.h5")
    phi, centre, wall = regions(prof)
    g = prof.gamma
    early, late = g < 5.0, g >= g[-1] - 10.0
    assert g[-1] >= 60.0
    assert phi[centre][:, late].mean() > phi[centre][:, early].mean() + 0.02
    assert abs(phi[:, late].mean() - phi[:, early].mean()) < 1e-3
