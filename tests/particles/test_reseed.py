"""Reseeding (paper Sec. 2.1): the jiggle makes no new overlaps and has the asked size."""

import numpy as np

from particles.motion.initial import composition, random_start
from particles.motion.reseed import PAPER_RMS, jiggle


def _dense():
    comp = composition(10.0, 10.0, 10.0, 0.4, "monodisperse", 1.0, 0.0)
    pos = random_start(comp, np.array([10.0, 10.0, 10.0]), True, seed=2, inflation_steps=50)
    return comp.radii, pos


def _pairs(pos, L):
    d = pos[:, None, :] - pos[None, :, :]
    for k in (0, 2):
        d[..., k] -= L * np.rint(d[..., k] / L)
    r = np.sqrt((d ** 2).sum(-1))
    np.fill_diagonal(r, np.inf)
    return r


def test_jiggle_makes_no_new_overlaps_even_when_large():
    radii, pos = _dense()
    new = jiggle(pos, radii, [10.0, 10.0, 10.0], True, 0.2, np.random.default_rng(0))
    before, after = _pairs(pos, 10.0), _pairs(new, 10.0)
    allowed = np.minimum(radii[:, None] + radii[None, :], before)
    assert np.all(after >= allowed - 1e-12)
    wall_before = np.minimum(pos[:, 1], 10.0 - pos[:, 1])
    wall_after = np.minimum(new[:, 1], 10.0 - new[:, 1])
    assert np.all(wall_after >= np.minimum(radii, wall_before) - 1e-12)
    assert np.all((new[:, [0, 2]] >= 0) & (new[:, [0, 2]] < 10.0))
    assert not np.array_equal(new, pos)


def test_jiggle_has_the_papers_size_and_is_seeded():
    radii, pos = _dense()
    a = jiggle(pos, radii, [10.0, 10.0, 10.0], True, PAPER_RMS, np.random.default_rng(5))
    b = jiggle(pos, radii, [10.0, 10.0, 10.0], True, PAPER_RMS, np.random.default_rng(5))
    assert np.array_equal(a, b)
    d = a - pos
    d[:, [0, 2]] -= 10.0 * np.rint(d[:, [0, 2]] / 10.0)
    s0 = np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2))
    # rms x-y displacement 0.0077 a (sampling: N = 190 particles), a few draws shrunk near contacts
    assert 0.8 * PAPER_RMS < s0 < 1.15 * PAPER_RMS, s0


def test_a_reseeded_run_with_other_effects_records_its_own_configuration(tmp_path):
    """Developed with monopoles, continued with stresslets: the continued trajectory says stresslets
    (what made its new frames) and keeps the original's configuration in its reseeding record."""
    import dataclasses

    from particles.motion.dynamics import SimConfig, simulate
    from particles.trajectory.h5md import read_trajectory
    from particles.motion.reseed import write_reseeded_run
    from particles.trajectory.stress_balance import run_config

    mono = SimConfig(L_x=8.0, H_y=8.0, L_z=8.0, f_D=0.144, kind="monodisperse", phi_B=0.2, effects=("walls", "contact"),
                     dt=4e-3, strain=0.04, output_every=0.01, checkpoint_every=0.02, inflation_steps=5,
                     planner="estimate")
    simulate(mono, tmp_path / "dev", progress=False)
    cfg = dataclasses.replace(mono, effects=("walls", "contact", "stresslets"))
    write_reseeded_run(tmp_path / "dev", tmp_path / "more", cfg, 0.04, PAPER_RMS, 7)
    simulate(cfg, tmp_path / "more", strain=0.06, progress=False)
    t = read_trajectory(tmp_path / "more" / "trajectory.h5")
    assert run_config(t).effects == ("walls", "contact", "stresslets")
    assert t["parameters"]["reseeded"]["original_config"]["effects"] == ["walls", "contact"]
    assert t["strain"][-1] >= 0.06 - 1e-9


def test_reseeding_a_triply_periodic_run_folds_and_counts_the_y_images_too(tmp_path):
    """Without walls y is periodic: a particle jiggled across y = H_y is a small displacement and one
    more y image, not a jump of H_y (the reseeding folded only x and z)."""
    from particles.motion.dynamics import CHECKPOINT, SimConfig, simulate
    from particles.motion.reseed import write_reseeded_run
    from particles.trajectory import h5md

    cfg = SimConfig(L_x=8.0, H_y=8.0, L_z=8.0, walls=False, f_D=0.0, kind="monodisperse", phi_B=0.2,
                    effects=("contact",), dt=4e-3, strain=0.02, output_every=0.01, checkpoint_every=0.01,
                    inflation_steps=5, planner="estimate")
    simulate(cfg, tmp_path / "dev", steps=3, progress=False)
    t = h5md.read_trajectory(tmp_path / "dev" / "trajectory.h5")
    pos, img = np.asarray(t["position"][-1]), np.asarray(t["image"][-1])
    info = write_reseeded_run(tmp_path / "dev", tmp_path / "more", cfg, float(t["strain"][-1]), 0.6, 3)
    ck = h5md.read_checkpoint(tmp_path / "more" / CHECKPOINT)[0]
    new, new_img = np.asarray(ck["positions"]), np.asarray(ck["images"])
    moved = (new + new_img * 8.0) - (pos + img * 8.0)           # unwrapped displacement, every axis
    crossed = np.abs(new[:, 1] - pos[:, 1]) > 4.0              # wrapped across y = 0 or H_y
    assert crossed.any(), "the test needs a particle jiggled across y = 0 or H_y"
    assert np.max(np.abs(moved)) < 4.0                          # no jump of a box length
    assert info["S0"] < 1.0, info["S0"]                          # rms x-y of the small moves (rms 0.6)
