"""IMEX contact scheme: second order with contacts, full steps where AB2 subdivides,
stable at the largest step the approach rule allows, and each scheme resumable bitwise."""

import dataclasses
import math

import numpy as np
import pytest

from particles.motion.dynamics import SimConfig, State, Stepper, default_mobility, max_dt, simulate
from particles.motion.initial import composition, random_start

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


@pytest.mark.parametrize("kind, steps", [("monodisperse", 20), ("bidisperse", 20)])
def test_inexact_newton_gives_the_tight_solution_for_less_cg(kind, steps):
    """The Newton step's CG stops at NEWTON_ETA of the Newton residual (block-Jacobi preconditioned):
    on the contact networks a few steps from a random start (both walls, one or two species), the
    displacement is that of CG solved to its absolute floor (eta = 0) well inside the
    Newton tolerance, at the same Newton count, for at most 0.6 of the CG iterations (0.23 at N = 6875)."""
    from particles.motion.dynamics import imex_newton

    cfg = dataclasses.replace(BASE, kind=kind, lam=0.6 if kind == "bidisperse" else 1.0,
                              beta=0.5 if kind == "bidisperse" else 0.0)
    comp = composition(cfg.L_x, cfg.H_y, cfg.L_z, cfg.phi_B, cfg.kind, cfg.lam, cfg.beta)
    st = Stepper(cfg, comp.radii, default_mobility(cfg, comp.radii))
    s = State(positions=random_start(comp, cfg.lengths, True, seed=11), images=np.zeros((comp.n, 3), np.int64))
    ev = st.evaluate(s.positions)
    for _ in range(steps):          # the channel flow presses the random start into contact
        ev = st.advance(s, ev)
    pos = s.positions
    h = cfg.dt
    rhs = h * st.explicit_part(ev)     # an implicit Euler step from here
    st._refresh(pos, rhs)
    nl = st.nlist
    tol = st.NEWTON_TOL * comp.radii.min()
    out = {}
    for eta in (0.0, st.NEWTON_ETA):
        out[eta] = imex_newton(st.force_effects, pos, rhs, 1.0, h, comp.radii, nl.pairs, nl.npairs, tol,
                               st.NEWTON_MAX, st.CG_MAX, eta)
    (d0, its0, cg0, ok0), (d1, its1, cg1, ok1) = out[0.0], out[st.NEWTON_ETA]
    assert ok0 and ok1 and ev.contacts > comp.n / 4, ev.contacts
    assert np.max(np.abs(d1 - d0)) < 0.1 * tol
    assert its1 <= its0 + 1
    assert cg1 < 0.6 * cg0, (cg0, cg1)
    # the Newton residual itself: alpha d - h M0 F_c(pos + d) = rhs
    forces, _, _ = st.effect_forces(pos + d1)
    resid = d1 - h * forces / (6 * math.pi * comp.radii[:, None]) - rhs
    assert np.max(np.abs(resid)) < tol
