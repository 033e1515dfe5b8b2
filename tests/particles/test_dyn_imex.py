"""IMEX contact scheme: second order with contacts, full steps where AB2 subdivides,
stable at the largest step the approach rule allows, and each scheme resumable bitwise."""

import dataclasses
import math

import numpy as np
import pytest

from particles.dynamics import SimConfig, State, Stepper, default_mobility, max_dt, simulate
from particles.initial import composition, random_start

# phi_B = 0.4 with walls: 73 spheres in an 8a cube, dense contact network after a few steps
BASE = SimConfig(L_x=8.0, H_y=8.0, L_z=8.0, f_D=0.144, effects=("walls", "contact"), dt=4e-3)


@pytest.fixture(scope="module")
def setup():
    comp = composition(BASE.L_x, BASE.H_y, BASE.L_z, BASE.phi_B, BASE.kind, BASE.lam, BASE.beta)
    pos = random_start(comp, BASE.lengths, True, seed=3)
    mob = default_mobility(BASE, comp.radii)
    # develop a contact network first (explicit AB2 at a small step): the tests start dense
    st = Stepper(dataclasses.replace(BASE, dt=5e-4, contact_scheme="explicit"), comp.radii, mob)
    s = State(positions=pos.copy(), images=np.zeros(pos.shape, np.int64))
    ev = st.evaluate(s.positions)
    for _ in range(400):
        ev = st.advance(s, ev)
    assert ev.contacts > comp.n / 2
    return comp, s.positions.copy(), mob


def run(setup, dt, t_end, scheme="imex"):
    comp, pos, mob = setup
    cfg = dataclasses.replace(BASE, dt=dt, contact_scheme=scheme)
    st = Stepper(cfg, comp.radii, mob)
    s = State(positions=pos.copy(), images=np.zeros(pos.shape, np.int64))
    ev = st.evaluate(s.positions)
    for _ in range(int(round(t_end / dt))):
        ev = st.advance(s, ev)
    unwrapped = s.positions + s.images * cfg.lengths
    return unwrapped, s, st, ev


def test_imex_is_second_order_with_contacts(setup):
    """Real FCM mobility, a dense contact network: errors against a fine run fall as dt^2."""
    t_end = 0.08
    ref = run(setup, 1.25e-4, t_end)[0]
    errs = [np.max(np.abs(run(setup, dt, t_end)[0] - ref)) for dt in (4e-3, 2e-3, 1e-3)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 1.7), (errs, rates)
    assert errs[0] < 5e-5


def test_imex_agrees_with_explicit_ab2(setup):
    """The two schemes approximate the same trajectory (explicit with its subdivisions)."""
    a = run(setup, 1e-3, 0.08, "imex")[0]
    b = run(setup, 2.5e-4, 0.08, "explicit")[0]
    assert np.max(np.abs(a - b)) < 5e-6


def test_imex_takes_full_steps_where_explicit_subdivides(setup):
    _, s_imp, st_imp, ev = run(setup, 4e-3, 0.4, "imex")
    _, s_exp, _, _ = run(setup, 4e-3, 0.4, "explicit")
    assert s_imp.substeps == s_imp.step
    assert s_exp.substeps > 1.5 * s_exp.step
    assert st_imp.min_pair >= 1 - 0.005 and st_imp.min_wall >= 1 - 0.005
    assert ev.contacts > 0
    assert 1 <= st_imp.newton_iterations / s_imp.substeps < 10


def test_imex_is_stable_at_the_largest_allowed_step(setup):
    dt = 0.95 * max_dt(BASE)
    _, s, st, ev = run(setup, dt, 300 * dt, "imex")
    assert st.min_pair >= 1 - 0.005 and st.min_wall >= 1 - 0.005
    assert np.all(np.isfinite(s.positions))
    assert s.substeps <= 1.2 * s.step     # subdivision stays the exception


@pytest.mark.parametrize("scheme", ["imex", "explicit"])
def test_resume_is_bitwise_for_each_scheme(tmp_path, scheme):
    from test_dyn_restart import assert_same_trajectory

    from dyn_doubles import free_draining

    cfg = SimConfig(L_x=10.0, H_y=10.0, L_z=10.0, f_D=0.1152, dt=4e-3, strain=5.0, output_every=0.02,
                    checkpoint_every=0.1, contact_mobility=1.0, seed=2, contact_scheme=scheme)
    simulate(cfg, tmp_path / "a", steps=200, progress=False, mobility_factory=free_draining)
    simulate(cfg, tmp_path / "b", steps=90, progress=False, mobility_factory=free_draining)
    simulate(cfg, tmp_path / "b", steps=200, progress=False, mobility_factory=free_draining)
    assert_same_trajectory(tmp_path / "a", tmp_path / "b")
