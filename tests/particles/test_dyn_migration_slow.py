"""Migration in the small FCM channels (slow; recorded output in
benchmarks/results/fcm_migration_*.md).

Monodisperse (h = 5a, about 7 min on one core with the IMEX contacts): the centreline
enriches; the layer within 2a of the walls densifies with the layering rather than
thinning (see the recorded tables), so the centreline enrichment and conservation are
asserted. Bidisperse (cases/medium_bi_fcm.toml, h = 5a, 94 large + 433 small, about
30-40 min): the large-particle share rises at the centreline and falls in the outer halves
of the channel (paper Fig. 7), and the outer halves thin. Monodisperse in a wider
channel and box (h = 7.5a, 16a x 16a): the wall region thins as in Fig. 2."""

import os
from pathlib import Path

import numpy as np
import pytest

from particles.trajectory.averages import trajectory_profiles
from suspflow.pipeline import run_stage
from suspflow.scenes import load_scene

CASES = Path(__file__).parents[2] / "cases"


def run_profiles(tmp_path, name, strain=60.0):
    """Run (or resume) cases/<name>.toml to ``strain``; return (profiles, phi symmetrised
    about the centreline (species -> array), channel width H, strains).
    SUSPFLOW_MIGRATION_OUT=DIR keeps (and reuses) the run's output."""
    keep = os.environ.get("SUSPFLOW_MIGRATION_OUT")
    out = Path(keep) / name if keep else tmp_path / name
    run_stage(load_scene(CASES / f"{name}.toml"), "particles", out, progress=False, strain=strain)
    prof = trajectory_profiles(out / "trajectory.h5")
    species = ("all", "large") if prof.bidisperse() else ("all",)
    phi = {s: 0.5 * (prof.field("phi", s) + prof.field("phi", s)[::-1]) for s in species}
    return prof, phi, prof.y[-1] + prof.y[0], prof.gamma


@pytest.mark.slow
def test_monodisperse_centreline_enriches(tmp_path):
    prof, phis, H, g = run_profiles(tmp_path, "small_mono_fcm")
    phi = phis["all"]
    centre = np.abs(prof.y - H / 2) < 1.0
    early, late = g < 5.0, g >= g[-1] - 10.0
    assert g[-1] >= 60.0
    assert phi[centre][:, late].mean() > phi[centre][:, early].mean() + 0.02
    assert abs(phi[:, late].mean() - phi[:, early].mean()) < 1e-3


@pytest.mark.slow
def test_bidisperse_large_particles_enrich_the_centreline(tmp_path):
    prof, phis, H, g = run_profiles(tmp_path, "medium_bi_fcm")
    phi, large = phis["all"], phis["large"]
    core = np.abs(prof.y - H / 2) < 1.0
    centre = np.abs(prof.y - H / 2) < 2.0
    outer = np.abs(prof.y - H / 2) > H / 4
    # the large-particle share fluctuates by about +-0.02 over 10-20 strains with 94 large
    # spheres (two realisations recorded: the last-10-strain centre share was +0.034 in one
    # and +0.007 in the other), so the developed state is averaged over strains 20-60
    early, late = g < 5.0, (g >= 20.0) & (g <= 60.0)

    def share(region, sel):
        return large[region][:, sel].mean() / phi[region][:, sel].mean()

    assert g[-1] >= 60.0
    assert share(core, late) > share(core, early) + 0.03
    assert share(centre, late) > share(centre, early) + 0.01
    assert share(outer, late) < share(outer, early) - 0.02
    assert phi[outer][:, late].mean() < phi[outer][:, early].mean() - 0.005
    assert phi[centre][:, late].mean() > phi[centre][:, early].mean() + 0.03
    assert abs(large[:, late].mean() - large[:, early].mean()) < 1e-3


@pytest.mark.slow
def test_monodisperse_wall_region_thins_in_the_wider_box(tmp_path):
    """h = 7.5a in a 16a x 16a box (cases/small_mono_h75_wide_fcm.toml, N = 367, about
    30-40 min): the centreline enriches and the wall region (outer halves of the
    half-channels) thins, the second wall layer most (paper Fig. 2)."""
    prof, phis, H, g = run_profiles(tmp_path, "small_mono_h75_wide_fcm")
    phi = phis["all"]
    dist = np.minimum(prof.y, H - prof.y)
    centre = np.abs(prof.y - H / 2) < 1.0
    outer = dist < H / 4
    second = (dist >= 2.0) & (dist < 4.0)
    early, late = g < 5.0, g >= g[-1] - 10.0
    assert g[-1] >= 60.0
    assert phi[centre][:, late].mean() > phi[centre][:, early].mean() + 0.05
    assert phi[outer][:, late].mean() < phi[outer][:, early].mean() - 0.008
    assert phi[second][:, late].mean() < phi[second][:, early].mean() - 0.02
    assert abs(phi[:, late].mean() - phi[:, early].mean()) < 1e-3
