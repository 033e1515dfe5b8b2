"""Forward suspension balance model: closures, conservation, steady state, convergence, stability, twin experiment."""

import math
from dataclasses import replace

import numpy as np
import pytest

from continuum import closures
from continuum.sbm import (TABLEAUX, ChannelSBM, SBMError, SBMNumerics, SBMParams, SBMSolveError,
                           solve_forward)
from continuum.steady import _Quadrature, steady_state

BI = dict(kind="bidisperse", lam=0.6, beta=0.5)


def final_phi(solver, states, y):
    yc = np.where(y > solver.params.h, 2 * solver.params.h - y, y)
    P = solver.probes(yc)[0]
    return [np.stack([P @ ph for ph in solver.split(x)]) for x in states]


# ----------------------------------------------------------------------------- closures
def test_boyer_closure_matches_its_definition():
    phi = np.array([0.05, 0.2, 0.4, 0.55])
    J = closures.viscous_number_boyer(phi)
    assert np.allclose(closures.eta_s_boyer(phi), closures.friction_boyer(J) / J, rtol=1e-13)
    assert np.allclose(closures.eta_n_boyer(phi), 1.0 / J, rtol=1e-13)
    assert closures.eta_s_boyer(0.0) == 1.0
    # dilute limit: Einstein viscosity
    assert abs(closures.eta_s_boyer(1e-4) - (1 + 2.5e-4)) < 1e-6


def test_nonlocal_rate_and_phase_split():
    assert closures.shear_rate_nonlocal(2.0, 20.0, a=1.0, xi=1.0) == pytest.approx(2.0 / 400.0)
    assert closures.shear_rate_nonlocal(2.0, 20.0, xi=0.0) == 0.0
    sig = np.array([-1.0, -2.0])
    pL, pS = np.array([0.1, 0.3]), np.array([0.3, 0.1])
    parts = closures.phase_stress_split(sig, pL, pL + pS) + closures.phase_stress_split(sig, pS, pL + pS)
    assert np.allclose(parts, sig)
    assert closures.phase_stress_split(-1.0, 0.0, 0.0) == 0.0
    assert closures.normal_stress_sbm(2.0, -0.5, 0.1, 0.8) == pytest.approx(-0.8 * 2.0 * 0.6)


@pytest.mark.parametrize("name", list(TABLEAUX))
def test_tableau_order_conditions(name):
    t = TABLEAUX[name]
    b, c, A = t.A[-1], t.c, t.A
    assert np.isclose(b.sum(), 1) and np.isclose(b @ c, 0.5)
    assert np.isclose(t.bhat.sum(), 1) and np.isclose(t.bhat @ c, 0.5)
    third = (t.bhat if t.order == 2 else b)
    assert np.isclose(third @ c**2, 1 / 3) and np.isclose(third @ A @ c, 1 / 6)
    if t.order >= 4:  # the four fourth-order conditions, and a third-order embedded estimate
        assert np.allclose([b @ c**3, b @ (c * (A @ c)), b @ A @ c**2, b @ A @ A @ c], [1 / 4, 1 / 8, 1 / 12, 1 / 24])
        assert t.embedded == 3 and np.isclose(t.bhat @ c**2, 1 / 3) and np.isclose(t.bhat @ A @ c, 1 / 6)
    # L-stability: R(z) -> 0 as z -> -inf (stiffly accurate with an invertible implicit part)
    z = -1e8
    R = 1 + z * b @ np.linalg.solve(np.eye(len(b)) - z * A, np.ones(len(b)))
    assert abs(R) < 1e-6


# ----------------------------------------------------------------------------- discretisation
@pytest.mark.parametrize("kw", [dict(), dict(BI, eps_ab=0.3, eps_ba=0.6), dict(closure="boyer", phi_B=0.35)])
def test_jacobian_matches_finite_differences(kw):
    s = ChannelSBM(SBMParams(**kw), SBMNumerics(n_y=16))
    rng = np.random.default_rng(1)
    x = s.initial_state() * (1 + 0.05 * np.sin(np.arange(s.initial_state().size)))
    J, u, v = s.jacobian(x)
    d = 1e-7 * rng.standard_normal(x.size)
    F0, U0 = s.rhs(x)
    F1, U1 = s.rhs(x + d)
    lin = J @ d + u * (v @ d)
    # the 1/U_z factor is frozen in the Jacobian: compare at equal U_z
    assert np.max(np.abs(F1 * U1 / U0 - F0 - lin)) < 1e-4 * np.max(np.abs(F1 - F0))


@pytest.mark.parametrize("kw", [dict(), dict(hindrance="miller-morris"), dict(closure="boyer", phi_B=0.35),
                                dict(BI, eps_ab=0.3, eps_ba=0.6)])
def test_rhs_is_the_weak_form(kw):
    """F = (h/U_z) int j dv/dy, j_a = m_a f_a (E dSigma/dy)_a, with U_z, U_max from u_z(y) = int_0^y gdot."""
    p = SBMParams(**kw)
    s = ChannelSBM(p, SBMNumerics(n_y=16))
    x = s.initial_state() * (1 + 0.05 * np.sin(0.3 * np.arange(s.initial_state().size)))
    F, U = s.rhs(x)
    Phi = s.split(x)
    gx, gw = np.polynomial.legendre.leggauss(8)
    a, b = np.linspace(0, p.h, 65)[:-1], np.linspace(0, p.h, 65)[1:]
    yy = (a[:, None] + (b - a)[:, None] * (gx + 1) / 2).ravel()
    ww = ((b - a)[:, None] * gw / 2).ravel()
    phi_tot = s.probes(yy)[0] @ Phi.sum(axis=0)
    u = s.velocity(x, yy)
    U_z = ww @ (phi_tot * u) / (ww @ phi_tot)
    U_max = s.velocity(x, np.array([p.h]))[0]
    S = p.normal_stress(Phi, s.ydof, p.nonlocal_rate(U_max))
    Pq = np.stack([s.B @ ph for ph in Phi])
    G = np.stack([s.D @ si for si in S])
    j = p.mobility[:, None] * p.hindrances(Pq) * (p.coupling @ G)
    F_ref = np.concatenate([(p.h / U_z) * (s.D.T @ (s.W * ja)) for ja in j])
    assert U == pytest.approx(U_z, rel=1e-7)
    assert np.max(np.abs(F - F_ref)) < 1e-6 * np.max(np.abs(F_ref))


def test_initial_bulk_velocity_is_the_mean_of_the_parabola():
    p = SBMParams()
    s = ChannelSBM(p, SBMNumerics(n_y=8, order=1))
    _, U = s.rhs(s.initial_state())
    eta_s = closures.eta_s_morris_boulay(0.4)
    assert U == pytest.approx(p.f_D * p.h**2 / (3 * eta_s), rel=1e-12)


# ----------------------------------------------------------------------------- 1. conservation
@pytest.mark.parametrize("kw", [dict(), dict(BI, beta=0.75), dict(BI, eps_ab=0.5, eps_ba=0.9),
                                dict(closure="boyer", phi_B=0.45)])
@pytest.mark.parametrize("domain", ["half", "full"])
def test_species_volume_conserved_over_400_strains(kw, domain):
    s = ChannelSBM(SBMParams(**kw), SBMNumerics(domain=domain))
    v0 = s.volumes(s.initial_state())
    out, t, U = s.integrate(np.linspace(0, 400, 21))
    drift = np.max(np.abs(np.array([s.volumes(x) for x in out]) / v0 - 1))
    assert drift < 1e-10
    assert np.all(np.diff(t) > 0) and np.all(U > 0)


def test_full_gap_equals_half_gap_with_symmetry():
    g = np.array([0.0, 20.0, 200.0])
    y = np.linspace(0, 40, 81)
    ph = solve_forward(gamma=g, y=y, domain="half", n_y=32, tol=1e-6)
    pf = solve_forward(gamma=g, y=y, domain="full", n_y=32, tol=1e-6)
    assert np.max(np.abs(ph.field("phi") - pf.field("phi"))) < 1e-6
    assert np.max(np.abs(ph.field("flux") - pf.field("flux"))) < 1e-8
    phi = pf.field("phi")
    assert np.max(np.abs(phi - phi[::-1])) < 1e-10


# ----------------------------------------------------------------------------- 2. steady state
def test_steady_solver_is_self_consistent():
    p = SBMParams(H_y=20.0)
    a = steady_state(p)
    b = steady_state(p, quadrature=_Quadrature(p.h, 96, 60, 0.6, 12))
    assert np.max(np.abs(a.phi - b.phi)) < 1e-10
    assert a.gdot_nl == pytest.approx(p.xi * a.U_max / p.h**2, rel=1e-10)
    yy = np.linspace(0, p.h, 2001)
    s = steady_state(p, y=yy)
    eta_s, eta_n = p.viscosities(s.phi)
    stress = eta_n * (p.f_D * (p.h - yy) / eta_s + s.gdot_nl)
    assert np.ptp(stress) < 1e-10 * stress.mean()


@pytest.mark.parametrize("kw, strain", [(dict(H_y=20.0), 800.0),
                                        (dict(H_y=20.0, closure="boyer", phi_B=0.4), 800.0),
                                        (dict(BI, H_y=20.0), 1600.0)])
def test_long_time_limit_equals_steady_state(kw, strain):
    p = SBMParams(**kw)
    st = steady_state(p, y=np.linspace(0, p.H_y, 201))
    s = ChannelSBM(p, SBMNumerics(n_y=64, tol=1e-6))
    out, _, U = s.integrate(np.array([strain]))
    phi = final_phi(s, out, st.y)[-1]
    assert np.max(np.abs(phi - st.phi)) < 1e-4
    assert U[-1] == pytest.approx(st.U_z, rel=1e-4)


# ----------------------------------------------------------------------------- 3. convergence
STRAINS = np.array([0.5, 2.0, 10.0, 50.0, 100.0])
Y = np.linspace(0.0, 20.0, 201)


def _phi_run(n, order, tol, gamma=STRAINS):
    s = ChannelSBM(SBMParams(), SBMNumerics(n_y=n, order=order, tol=tol))
    out, _, _ = s.integrate(gamma)
    P = s.probes(Y)[0]
    return np.array([P @ x for x in out])


@pytest.fixture(scope="module")
def reference():
    return _phi_run(256, 2, 1e-8)


@pytest.fixture(scope="module")
def reference_p3():
    return _phi_run(256, 3, 1e-8)


@pytest.mark.parametrize("order, expected", [(1, 1.8), (2, 2.6), (3, 2.8)])
def test_convergence_in_y(reference, reference_p3, order, expected):
    ns = [16, 32, 64] if order == 3 else [32, 64, 128]
    ref = reference_p3 if order == 3 else reference
    err = [np.max(np.abs(_phi_run(n, order, 1e-8) - ref)[2:]) for n in ns]
    rate = -np.polyfit(np.log(ns), np.log(err), 1)[0]
    assert rate > expected, (err, rate)


def test_convergence_in_tolerance_and_default_accuracy(reference):
    tols = [1e-3, 1e-4, 1e-5]
    err = [np.max(np.abs(_phi_run(256, 2, t) - reference)) for t in tols]
    rate = np.polyfit(np.log(tols), np.log(err), 1)[0]
    assert rate > 0.6, (err, rate)
    d = SBMNumerics()
    default = np.max(np.abs(_phi_run(d.n_y, d.order, d.tol) - reference), axis=1)
    assert np.all(default < 1e-3), default


# ----------------------------------------------------------------------------- step replay, sensitivities
FD_STRAINS = np.array([1.0, 10.0, 50.0, 200.0])
FD_Y = np.linspace(0.0, 20.0, 41)
FD_NUM = SBMNumerics(n_y=32, newton_tol=1e-13)


def _fd_run(params, steps=None):
    s = ChannelSBM(params, FD_NUM)
    out, _, _ = s.integrate(FD_STRAINS, steps=steps)
    P = s.probes(FD_Y)[0]
    return np.array([P @ x for x in out]), s


@pytest.mark.parametrize("kw", [dict(), dict(BI, eps_ab=0.3, eps_ba=0.5), dict(closure="boyer", phi_B=0.45)])
def test_replay_of_the_step_history_reproduces_the_run(kw):
    g = np.array([0.0, 0.5, 10.0, 100.0, 400.0])
    s = ChannelSBM(SBMParams(**kw), SBMNumerics(n_y=32))
    out, t, U = s.integrate(g)
    steps = s.step_history
    assert steps.shape == (s.stats.steps,) and np.all(steps > 0) and steps.sum() == pytest.approx(400.0, rel=1e-12)
    r = ChannelSBM(SBMParams(**kw), SBMNumerics(n_y=32))
    out2, t2, U2 = r.integrate(g, steps=steps)
    assert np.array_equal(r.step_history, steps) and r.stats.rejected == 0
    assert np.max(np.abs(out2 - out)) < 1e-12
    assert np.allclose(t2, t, rtol=1e-12, atol=0) and np.allclose(U2, U, rtol=1e-12, atol=0)


@pytest.fixture(scope="module")
def fd_base():
    return _fd_run(SBMParams())


@pytest.mark.parametrize("key", ["K_n", "alpha", "xi", "phi_m"])
def test_replayed_finite_differences_are_derivatives(fd_base, key):
    """Central differences of phi(y, gamma) with the unperturbed run's steps: relative steps 1e-4 and 1e-6 agree."""
    _, s0 = fd_base
    p0 = SBMParams()
    v = getattr(p0, key)
    d = {}
    for rel in (1e-4, 1e-6):
        h = rel * v
        plus, sp_ = _fd_run(replace(p0, **{key: v + h}), s0.step_history)
        minus, _ = _fd_run(replace(p0, **{key: v - h}), s0.step_history)
        assert np.array_equal(sp_.step_history, s0.step_history)
        d[rel] = (plus - minus) / (2 * h)
    scale = np.max(np.abs(d[1e-4]))
    assert scale > 1e-3
    assert np.max(np.abs(d[1e-4] - d[1e-6])) < 1e-4 * scale, np.max(np.abs(d[1e-4] - d[1e-6])) / scale


def test_free_adaptive_differences_break_at_a_rejection_and_replayed_ones_do_not():
    """At a tolerance where one step's error estimate sits exactly at 1, K_n +- h falls on either side
    of the rejection: adaptive runs then differ by a jump, replayed runs stay smooth."""
    p0 = SBMParams()

    def run(tol, p=p0, steps=None):
        s = ChannelSBM(p, SBMNumerics(n_y=32, tol=tol, newton_tol=1e-13))
        out, _, _ = s.integrate(FD_STRAINS, steps=steps)
        return np.array([s.probes(FD_Y)[0] @ x for x in out]), s

    def events(tol):
        return run(tol)[1].stats.rejected

    a, b = 1e-3, 3e-3
    ea = events(a)
    assert events(b) != ea
    for _ in range(48):  # bisect to the tolerance at which a step starts to be rejected
        m = math.sqrt(a * b)
        a, b = (m, b) if events(m) == ea else (a, m)
    _, s0 = run(a)
    d = {}
    for replay in (True, False):
        for rel in (1e-4, 1e-6):
            h = rel * p0.K_n
            plus = run(a, replace(p0, K_n=p0.K_n + h), s0.step_history if replay else None)[0]
            minus = run(a, replace(p0, K_n=p0.K_n - h), s0.step_history if replay else None)[0]
            d[(replay, rel)] = (plus - minus) / (2 * h)
    scale = np.max(np.abs(d[(True, 1e-4)]))
    assert np.max(np.abs(d[(True, 1e-4)] - d[(True, 1e-6)])) < 1e-4 * scale
    assert np.max(np.abs(d[(False, 1e-4)] - d[(False, 1e-6)])) > 1e-2 * scale


def test_replay_errors_are_one_line():
    s = ChannelSBM(SBMParams(), SBMNumerics(n_y=16))
    with pytest.raises(SBMError, match="sum"):
        s.integrate(np.array([10.0]), steps=[1.0, 2.0])
    with pytest.raises(SBMError, match="positive"):
        s.integrate(np.array([10.0]), steps=[11.0, -1.0])
    with pytest.raises(SBMSolveError) as exc:
        s.integrate(np.array([400.0]), steps=[400.0])
    assert "replayed step 0" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(SBMError, match="newton_tol"):
        SBMNumerics(newton_tol=0.0).validate()


# ----------------------------------------------------------------------------- 4. hard cases
def _assert_sane(s, out):
    for x in out:
        Phi = s.split(x)
        assert np.all(np.isfinite(Phi))
        assert Phi.min() >= 0
        assert np.all(Phi.sum(axis=0) < s.params.max_packing(Phi))


@pytest.mark.parametrize("kw", [dict(phi_B=0.55), dict(phi_B=0.6), dict(xi=1e-2), dict(xi=1e-3), dict(xi=1e-4),
                                dict(kind="bidisperse", lam=0.3, beta=0.05),
                                dict(kind="bidisperse", lam=0.3, beta=0.95),
                                dict(BI, eps_ab=0.99, eps_ba=0.99), dict(BI, eps_ab=0.9999, eps_ba=0.9999),
                                dict(closure="boyer", phi_B=0.5)])
def test_hard_cases_stay_in_range(kw):
    s = ChannelSBM(SBMParams(**kw), SBMNumerics())
    out, _, _ = s.integrate(np.linspace(0, 400, 9))
    _assert_sane(s, out)


def test_very_fine_mesh_agrees_with_default():
    g = np.array([5.0, 100.0])
    fine = _phi_run(1024, 2, 1e-4, g)
    coarse = _phi_run(64, 2, 1e-4, g)
    assert np.all(np.isfinite(fine)) and np.max(np.abs(fine - coarse)) < 1e-3


def test_centreline_approaches_phi_m_as_xi_shrinks():
    gaps = []
    for xi in (1e-1, 1e-2, 1e-3, 1e-4):
        st = steady_state(SBMParams(H_y=40.0, xi=xi), y=np.array([20.0]))
        gaps.append(0.68 - st.phi[0, 0])
    gaps = np.array(gaps)
    assert np.all(np.diff(gaps) < 0) and gaps[-1] > 0
    slope = np.polyfit(np.log([1e-1, 1e-2, 1e-3, 1e-4]), np.log(gaps), 1)[0]
    assert 0.4 < slope < 0.6  # phi_m - phi_centre ~ xi^(1/2)


def test_small_xi_with_p1_and_local_model_jams():
    s = ChannelSBM(SBMParams(xi=1e-6), SBMNumerics(order=1))
    out, _, _ = s.integrate(np.array([0.0, 100.0, 400.0]))
    _assert_sane(s, out)
    with pytest.raises(SBMSolveError, match="jams"):
        ChannelSBM(SBMParams(xi=0.0), SBMNumerics(n_y=16)).integrate(np.array([50.0]))


@pytest.mark.parametrize("kw, key", [(dict(BI, eps_ab=1.0, eps_ba=1.0), "eps_ba"),
                                     (dict(phi_B=0.68), "phi_B"), (dict(phi_B=0.7), "phi_B"),
                                     (dict(closure="boyer", phi_B=0.6), "phi_B"),
                                     (dict(BI, phi_B=0.61), "phi_B"),
                                     (dict(hindrance="shauly"), "hindrance"),
                                     (dict(eps_ab=0.2), "eps_ab")])
def test_impossible_requests_rejected_before_any_work(kw, key):
    with pytest.raises(SBMError) as exc:
        ChannelSBM(SBMParams(**kw))
    assert exc.value.key == key
    assert "\n" not in str(exc.value)


# ----------------------------------------------------------------------------- 5. twin experiment
@pytest.mark.parametrize("kw", [dict(), dict(BI, beta=0.75), dict(BI, eps_ab=0.3, eps_ba=0.5)])
def test_twin_experiment_recovers_sigma22(kw):
    from continuum.recovery import RecoveryProblem, recover_fe

    y = np.linspace(0, 40, 201)
    gam = np.linspace(0, 200, 81)
    prof = solve_forward(SBMParams(**kw), SBMNumerics(tol=1e-5), y=y, gamma=gam)
    prob = RecoveryProblem.from_profiles(prof, window=(5.0, 35.0, 20.0, 200.0), hindrance=prof.attrs["hindrance"],
                                         alpha=prof.attrs["alpha"],
                                         coupling=(kw.get("eps_ab", 0.0), kw.get("eps_ba", 0.0)))
    sol = recover_fe(prob, shape=(64, 32), order=2)
    ym, gm = (y >= 5) & (y <= 35), gam >= 20
    Yg, Gg = np.meshgrid(y[ym], gam[gm], indexing="ij")
    S = sol.evaluate(Yg, Gg)
    for i, sp in enumerate(prob.species):
        ref = prof.field("sigma22", sp)[np.ix_(ym, gm)]
        assert np.max(np.abs(S[i] - ref)) < 1e-3 * np.max(np.abs(ref))


# ----------------------------------------------------------------------------- outputs
def test_profiles_fields_and_attrs(tmp_path):
    from continuum.profiles import Profiles

    prof = solve_forward(SBMParams(**BI), gamma=np.array([0.0, 10.0, 50.0]), y=np.linspace(0, 40, 41))
    path = prof.save(tmp_path / "bi.h5")
    back = Profiles.load(path)
    assert set(back.species) == {"large", "small", "all"}
    for name in ("phi", "flux", "u_z", "sigma11", "sigma22", "sigma33", "sigma23", "pressure"):
        assert np.allclose(back.field(name, "all"), back.field(name, "large") + back.field(name, "small")) \
            or name == "u_z"
    assert back.attrs["source"] == "sbm" and back.attrs["radius_small"] == 0.6
    assert back.attrs["sigma_w"] == pytest.approx(0.0288 * 20)
    # total shear stress (fluid + particles) is f_D (h - y)
    y = back.y
    tot = back.field("sigma23", "all") + back.field("shear_rate", "all")
    assert np.allclose(tot, 0.0288 * (20 - y)[:, None], atol=1e-12)
    # no-slip walls, velocity symmetric
    u = back.field("u_z", "all")
    assert np.allclose(u[0], 0) and np.allclose(u, u[::-1], atol=1e-10)
