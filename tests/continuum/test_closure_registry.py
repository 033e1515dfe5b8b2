"""A hindrance defined here, in one class, is picked up by the forward model (analytic Jacobian
included), the recovery, Eq. 11's flux, the calibration and the scene schema."""

import numpy as np
import pytest
import scipy.sparse as sp

from continuum import closures
from continuum.recovery import RecoveryError, RecoveryProblem, recover_fe
from continuum.sbm import ChannelSBM, SBMError, SBMNumerics, SBMParams, solve_forward
from continuum.settings import spec
from continuum.smoothing import NoiseModel
from inverse.calibration import calibrate, fit_scale, fittable

C_PARAMETER = closures.Parameter("c", 1.0, "exponential decay rate of the hindrance", lo=0.0, hi=10.0,
                                 fit_range=(0.0, 10.0))


class Exponential(closures.Hindrance):
    """f = (1 - phi)^alpha exp(-c phi)."""

    name = "exponential"
    parameters = (closures.ALPHA_PARAMETER, C_PARAMETER)

    def value(self, phi, *, alpha, c, **_):
        return (1.0 - phi) ** alpha * np.exp(-c * phi)

    def derivative(self, phi, *, alpha, c):
        e = np.exp(-c * phi)
        return -alpha * (1.0 - phi) ** (alpha - 1.0) * e - c * (1.0 - phi) ** alpha * e


class ExponentialNoDerivative(Exponential):
    name = "exponential-fd"
    derivative = None


@pytest.fixture(autouse=True, scope="module")
def registered():
    closures.register_hindrance(Exponential)
    closures.register_hindrance(ExponentialNoDerivative)
    yield
    closures.unregister_hindrance("exponential")
    closures.unregister_hindrance("exponential-fd")


NUM = SBMNumerics(n_y=16, order=2, tol=1e-6)


def _params(c=2.0, name="exponential", **kw):
    return SBMParams(hindrance=name, **kw).with_values(c=c)


def test_the_registry_lists_it_with_its_parameter_and_bounds():
    assert "exponential" in closures.HINDRANCES and "exponential" in closures.hindrance_names(closures.MONO)
    assert "exponential" in spec(SBMParams)["hindrance"]["choices"]      # the settings field's choices are live
    assert closures.parameter("c").allowed() == "a number >= 0 and <= 10"
    assert closures.hindrance("exponential", 0.3, alpha=5.0, c=2.0) == pytest.approx(0.7**5 * np.exp(-0.6))
    p = _params()
    assert p.extra == (("c", 2.0),) and p.value_of("c") == 2.0
    with pytest.raises(SBMError, match=r"^sbm: c = 20.0; allowed: a number >= 0 and <= 10$"):
        _params(20.0).validate()


def _dense_jacobian(solver, x):
    """dF/dPhi assembled from the solver's element matrices and its rank-one terms (U_max, 1/U_z)."""
    K, low = solver._local_jacobian(x)
    ns, nd = solver.ns, solver.ndof
    e = solver._edofs
    a_ = np.arange(ns)
    R = np.broadcast_to(a_[:, None, None, None, None] * nd + e[None, None, :, :, None], K.shape)
    C = np.broadcast_to(a_[None, :, None, None, None] * nd + e[None, None, :, None, :], K.shape)
    J = sp.csr_matrix((K.ravel(), (R.ravel(), C.ravel())), shape=(ns * nd, ns * nd)).toarray()
    for u, v in low:
        J += np.outer(u, v)
    return J


def test_forward_model_takes_its_analytic_jacobian_and_newton_converges_fast():
    solver = ChannelSBM(_params(), NUM)
    assert solver.analytic_jacobian
    assert not ChannelSBM(_params(name="exponential-fd"), NUM).analytic_jacobian
    states, _, _ = solver.integrate([0.0, 20.0])
    x = states[-1]
    J = _dense_jacobian(solver, x)
    h = 1e-6
    fd = np.column_stack([(solver.rhs(x + h * ei)[0] - solver.rhs(x - h * ei)[0]) / (2 * h)
                          for ei in np.eye(x.size)])
    assert np.max(np.abs(J - fd)) <= 1e-6 * np.max(np.abs(fd))
    st = solver.stats
    stages = (solver.tableau.A.shape[0] - 1) * st.steps
    assert st.newton <= 2.5 * stages, (st.newton, stages)        # a few iterations per stage
    # same model with central differences for the closure terms: the same solution
    fd_solver = ChannelSBM(_params(name="exponential-fd"), NUM)
    states_fd, _, _ = fd_solver.integrate([0.0, 20.0])
    assert np.max(np.abs(states_fd[-1] - x)) < 1e-6


def test_with_c_zero_it_is_richardson_zaki_to_the_last_bit():
    a = ChannelSBM(_params(0.0), NUM).integrate([0.0, 10.0])[0]
    b = ChannelSBM(SBMParams(hindrance="richardson-zaki"), NUM).integrate([0.0, 10.0])[0]
    assert np.array_equal(a, b)


@pytest.fixture(scope="module")
def model_profiles(registered):
    return solve_forward(_params(), NUM, y=np.linspace(0, 40, 81), gamma=np.linspace(0, 60, 16))


def test_recovery_takes_it_and_recovers_the_models_stress(model_profiles):
    prof = model_profiles
    prob = RecoveryProblem.from_profiles(prof, window=(5.0, 35.0, 8.0, 60.0), hindrance="exponential",
                                         parameters={"c": 2.0})
    yq, gq = np.array([10.0, 20.0]), np.array([30.0, 30.0])
    phi = prob.k(yq, gq) / closures.mobility_prefactor(1.0)
    from continuum.recovery import GridInterpolant
    phi_i = GridInterpolant(prof.y, prof.gamma, prof.field("phi", "all"))(yq, gq)
    assert np.allclose(phi[0], (1 - phi_i) ** 5 * np.exp(-2 * phi_i), rtol=1e-12)
    sol = recover_fe(prob, shape=(32, 16))
    Y, G = np.meshgrid(np.linspace(6, 34, 15), np.linspace(10, 60, 6), indexing="ij")
    ref = GridInterpolant(prof.y, prof.gamma, prof.field("sigma22", "all"))(Y, G)
    err = np.max(np.abs(sol.evaluate(Y, G)[0] - ref)) / np.max(np.abs(ref))
    wrong = RecoveryProblem.from_profiles(prof, window=prob.window, hindrance="richardson-zaki")
    err_wrong = np.max(np.abs(recover_fe(wrong, shape=(32, 16)).evaluate(Y, G)[0] - ref)) / np.max(np.abs(ref))
    assert err < 5e-3 and err_wrong > 10 * err
    with pytest.raises(RecoveryError, match=r"^hindrance exponential: c = -1.0; allowed: a number >= 0 and <= 10$"):
        RecoveryProblem.from_profiles(prof, hindrance="exponential", parameters={"c": -1.0})


def test_eq11_flux_takes_it(model_profiles):
    from continuum.derivatives import flux_from_stress
    from suspflow.schema import with_defaults
    from suspflow.stages.flux import SCHEMA, _from_stress

    assert "exponential" in SCHEMA["hindrance"].choices
    prof = model_profiles
    values = {"hindrance": "exponential", "alpha": 5.0, "c": 2.0}
    out, lines = _from_stress(prof, with_defaults(SCHEMA, {}), ["all"], (values, dict.fromkeys(values, "key")))
    phi = prof.field("phi", "all")
    k = closures.mobility_prefactor(1.0) * (1 - phi) ** 5 * np.exp(-2 * phi)
    assert np.allclose(out.field("flux", "all"), flux_from_stress(prof.y, prof.field("sigma22", "all"), k))


def test_calibration_fits_its_parameter_within_its_bounds(model_profiles):
    base = _params(1.0)
    assert "c" in fittable(base) and "alpha" in fittable(base)
    assert fit_scale("c") == ("linear", (0.0, 10.0))
    res = calibrate(model_profiles, ["c"], base, NUM, window=(2.0, 38.0, 0.0, 60.0),
                    noise=NoiseModel(1e-4, 0.0, "given"), max_nfev=20)
    assert res.values[0] == pytest.approx(2.0, abs=1e-4)
    assert res.params.value_of("c") == pytest.approx(2.0, abs=1e-4)


def _scene(tmp_path, body):
    path = tmp_path / "s.toml"
    path.write_text(f"[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[sbm]\n{body}\n")
    return path


def test_scene_schema_takes_it_and_its_bounds(tmp_path, capsys):
    from suspflow.cli import main
    from suspflow.scenes import load_scene
    from suspflow.stages import sbm as stage

    assert stage.SCHEMA["c"].allowed() == "a number >= 0 and <= 10"
    params, *_ = stage.build(load_scene(_scene(tmp_path, 'hindrance = "exponential"\nc = 2.5')))
    assert params.hindrance == "exponential" and params.extra == (("c", 2.5),)
    bad = _scene(tmp_path, 'hindrance = "exponential"\nc = 20.0')
    assert main(["forward", str(bad), "-o", str(tmp_path / "o.h5")]) == 2
    err = capsys.readouterr().err
    assert err == f"suspflow: error: {bad}: [sbm] c = 20.0: allowed a number >= 0 and <= 10\n"
    assert not (tmp_path / "o.h5").exists()


def test_a_calibrated_scene_keeps_its_parameter(model_profiles, tmp_path):
    from suspflow.scenes import load_scene
    from suspflow.stages import sbm as stage
    from suspflow.stages.calibrate import fitted_scene_text

    res = calibrate(model_profiles, ["c"], _params(1.0), NUM, noise=NoiseModel(1e-4, 0.0, "given"), max_nfev=20)
    path = tmp_path / "fit.toml"
    path.write_text(fitted_scene_text(res, "data.h5", "test", 60.0))
    params, *_ = stage.build(load_scene(path))
    assert params.hindrance == "exponential" and params.value_of("c") == pytest.approx(2.0, abs=1e-4)


def test_a_named_model_supplies_its_parameter_to_eq11_and_the_recovery(model_profiles, tmp_path):
    from suspflow.stages import flux, recover

    model = _scene(tmp_path, 'hindrance = "exponential"\nc = 2.5')
    values, sources = flux.closure_parameters(model_profiles, {"model": str(model)})
    assert (values["hindrance"], values["c"], sources["c"]) == ("exponential", 2.5, "model")
    values, sources, params, _ = recover.closure_parameters(model_profiles, {"model": str(model)}, ("all",))
    assert values["hindrance"] == "exponential" and params.value_of("c") == 2.5


def test_a_bidisperse_hindrance_on_monodisperse_data_names_the_ones_allowed():
    """The wording changed with the registry (it said 'needs bidisperse data (species large and small)')."""
    from continuum.recovery import RecoveryError, _hindrance_of

    with pytest.raises(RecoveryError, match=r"^the shauly hindrance needs bidisperse data; allowed for these: "
                                            r"richardson-zaki, miller-morris"):
        _hindrance_of("shauly", ["all"], {})
