"""A named balance model supplies all its closure parameters (issue 30 item 4, issue 31 item 2).

A calibrated real-looking measurement: the balance model's own synthetic phi (alpha 4, K_n 1.2,
xi 0.5; noisy, correlated along gamma, windowed to y in (5, 35), gamma in (1, 200)), calibrated
with alpha among the fitted parameters, then sent through the phi-only route with ``--model
FIT.toml``: the recovered sigma22 equals that of the same command with every closure parameter
given by hand, and differs from the default-alpha result.
"""

import json
import tomllib

import numpy as np
import pytest

from continuum.profiles import Profiles
from continuum.sbm import SBMParams
from continuum.synthetic import noisy_measurement, sbm_measurement
from app_cli import run_cli

WINDOW = ["--window", "5,35,20,200"]


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    d = tmp_path_factory.mktemp("named")
    truth = sbm_measurement(SBMParams(H_y=40.0, f_D=0.0288, phi_B=0.4, alpha=4.0, K_n=1.2, xi=0.5),
                            shape=(64, 48), window=(5.0, 35.0, 1.0, 200.0), tol=1e-6, n_y=96)
    truth.save(d / "truth.h5")
    noisy_measurement(truth, ("phi",), 0.004, 2.0, seed=3).save(d / "phi.h5")
    code = run_cli_quiet(["calibrate", d / "phi.h5", "--fit", "alpha,K_n,xi", "-o", d / "fit.toml", "-q",
                          "--n-y", 96])
    assert code == 0
    fit = tomllib.loads((d / "fit.toml").read_text())["sbm"]
    assert abs(fit["alpha"] - 5.0) > 0.3  # the calibrated exponent is not the default's
    code = run_cli_quiet(["flux", d / "phi.h5", "--from", "phi", "-o", d / "j.h5", "-q", "--model", d / "fit.toml",
                          "--bulk-velocity", "closure"])
    assert code == 0
    return d, fit


def run_cli_quiet(args):
    from suspflow.cli import main

    return main([str(a) for a in args])


def sigma(path):
    return Profiles.load(path).field("sigma22_recovered", "all")


def test_model_alone_equals_every_parameter_by_hand(calibrated, tmp_path, capsys):
    d, fit = calibrated
    code, out, err = run_cli(["recover", d / "j.h5", "-o", tmp_path / "model.h5", "-q", *WINDOW,
                              "--boundary-stress", "closure", "--model", d / "fit.toml"], capsys)
    assert code == 0, err
    out_model = out

    # every parameter by hand, no model file: the hindrance flags and the model's Sigma_22 at y0 as a table
    from suspflow import phi_route

    prof = Profiles.load(d / "j.h5")
    hand = SBMParams(H_y=40.0, f_D=0.0288, phi_B=0.4, K_n=fit["K_n"], xi=fit["xi"], alpha=fit["alpha"],
                     phi_m=fit["phi_m"], K_s=fit["K_s"], lambda_2=fit["lambda_2"], lambda_3=fit["lambda_3"])
    g, _ = phi_route.boundary_stress(prof, "closure", 5.0, ("all",), params=hand)
    np.savetxt(tmp_path / "g.csv", np.column_stack([prof.gamma, g[0]]), delimiter=",", fmt="%.17g")
    code, out, err = run_cli(["recover", d / "j.h5", "-o", tmp_path / "hand.h5", "-q", *WINDOW,
                              "--boundary-stress", tmp_path / "g.csv", "--hindrance", "richardson-zaki",
                              "--alpha", repr(fit["alpha"]), "--phi-m", repr(fit["phi_m"])], capsys)
    assert code == 0, err
    np.testing.assert_allclose(sigma(tmp_path / "model.h5"), sigma(tmp_path / "hand.h5"), rtol=1e-9, atol=1e-12)
    assert f"alpha = {fit['alpha']:.6g} (flag)" in out
    # the summary and the file say where each value came from
    assert f"alpha = {fit['alpha']:.6g} (model)" in out_model and "hindrance = richardson-zaki (model)" in out_model
    assert f"K_n = {fit['K_n']:.6g} (model)" in out_model and f"xi = {fit['xi']:.6g} (model)" in out_model
    rec = Profiles.load(tmp_path / "model.h5").attrs["recovery"]
    assert rec["closure_parameters"]["alpha"] == {"value": pytest.approx(fit["alpha"], rel=1e-12), "from": "model"}
    assert rec["boundary_stress_parameters"]["K_n"]["from"] == "model"

    # the model and the same values again by flag: identical; the default alpha: a different stress
    code, out, err = run_cli(["recover", d / "j.h5", "-o", tmp_path / "both.h5", "-q", *WINDOW, "--boundary-stress",
                              "closure", "--model", d / "fit.toml", "--alpha", repr(fit["alpha"])], capsys)
    assert code == 0, err
    np.testing.assert_array_equal(sigma(tmp_path / "model.h5"), sigma(tmp_path / "both.h5"))
    code, out, err = run_cli(["recover", d / "j.h5", "-o", tmp_path / "a5.h5", "-q", *WINDOW, "--boundary-stress",
                              "closure", "--model", d / "fit.toml", "--alpha", "5"], capsys)
    assert code == 0, err
    assert "alpha = 5 (flag)" in out and f"K_n = {fit['K_n']:.6g} (model)" in out
    a, b = sigma(tmp_path / "model.h5"), sigma(tmp_path / "a5.h5")
    assert np.linalg.norm(a - b) / np.linalg.norm(a) > 0.05


def test_flux_records_the_model_behind_its_closure_velocity(calibrated):
    d, fit = calibrated
    src = Profiles.load(d / "j.h5").attrs["flux_source"]
    src = json.loads(src) if isinstance(src, str) else src
    assert src["closure_parameters"]["K_n"] == {"value": pytest.approx(fit["K_n"], rel=1e-12), "from": "model"}
    assert src["closure_parameters"]["phi_m"]["from"] == "model"


def test_flux_from_stress_takes_the_models_hindrance(calibrated, tmp_path, capsys):
    d, fit = calibrated
    args = ["flux", d / "truth.h5", "--from", "sigma22", "--replace", "-q"]
    code, out, err = run_cli(args + ["-o", tmp_path / "m.h5", "--model", d / "fit.toml"], capsys)
    assert code == 0, err
    assert f"alpha = {fit['alpha']:.6g} (model)" in out
    code, out, err = run_cli(args + ["-o", tmp_path / "h.h5", "--alpha", repr(fit["alpha"])], capsys)
    assert code == 0 and f"alpha = {fit['alpha']:.6g} (flag)" in out, err
    code, out, err = run_cli(args + ["-o", tmp_path / "d.h5"], capsys)
    assert code == 0 and "alpha = 5 (default)" in out, err
    m, h, dflt = (Profiles.load(tmp_path / f).field("flux", "all") for f in ("m.h5", "h.h5", "d.h5"))
    np.testing.assert_array_equal(m, h)
    assert np.linalg.norm(m - dflt) / np.linalg.norm(m) > 0.05


def test_scene_model_key_and_an_overriding_key(calibrated, tmp_path, capsys):
    d, fit = calibrated
    head = ("[channel]\nH_y = 40.0\nf_D = 0.0288\n\n[suspension]\nkind = \"monodisperse\"\nphi_B = 0.4\n\n"
            f"[recover]\ninput = \"{d / 'j.h5'}\"\nwindow = [5.0, 35.0, 20.0, 200.0]\n"
            f"boundary_stress = \"closure\"\nmodel = \"{d / 'fit.toml'}\"\n")
    (tmp_path / "s.toml").write_text(head)
    (tmp_path / "s5.toml").write_text(head + "alpha = 5.0\n")
    code, out, err = run_cli(["recover", d / "j.h5", "-o", tmp_path / "cli.h5", "-q", *WINDOW,
                              "--boundary-stress", "closure", "--model", d / "fit.toml"], capsys)
    assert code == 0, err
    for name in ("s", "s5"):
        code, out, err = run_cli(["run", tmp_path / f"{name}.toml", "-o", tmp_path / name, "-q"], capsys)
        assert code == 0, err
    rec = Profiles.load(tmp_path / "s" / "recover.h5").attrs["recovery"]
    assert rec["closure_parameters"]["alpha"]["from"] == "model"
    np.testing.assert_array_equal(sigma(tmp_path / "s" / "recover.h5"), sigma(tmp_path / "cli.h5"))
    rec5 = Profiles.load(tmp_path / "s5" / "recover.h5").attrs["recovery"]
    assert rec5["closure_parameters"]["alpha"] == {"value": 5.0, "from": "key"}
    assert rec5["boundary_stress_parameters"]["K_n"]["from"] == "model"


def test_calibrate_says_when_the_model_misfits(tmp_path, capsys):
    """Boyer data, Morris-Boulay fit: the printed result and the written model say misfit, and the
    error bars in the model file are marked as including it."""
    truth = sbm_measurement(SBMParams(closure="boyer", H_y=40.0, f_D=0.0288, phi_B=0.4), shape=(40, 24),
                            window=(5.0, 35.0, 1.0, 200.0), tol=1e-6, n_y=64)
    noisy_measurement(truth, ("phi",), 0.003, 0.0, seed=3).save(tmp_path / "boyer.h5")
    code, out, err = run_cli(["calibrate", tmp_path / "boyer.h5", "--fit", "K_n,xi", "--noise", 0.003, "-o",
                              tmp_path / "fit.toml", "-q", "--n-y", 64], capsys)
    assert code == 0, err
    assert "warning: the model misfits these data: reduced chi^2" in out
    assert "standard errors scaled by sqrt(reduced chi^2)" in out
    text = (tmp_path / "fit.toml").read_text()
    assert "# MISFIT: reduced chi^2" in text and "# warning: the model misfits these data" in text
    sbm = [ln for ln in text.splitlines() if ln.startswith(("K_n =", "xi ="))]
    assert len(sbm) == 2 and all("# fitted, +- " in ln and "(includes the misfit)" in ln for ln in sbm)
    assert tomllib.loads(text)["sbm"]["closure"] == "morris-boulay"  # still a scene that loads


def test_bidisperse_model_supplies_its_packing_and_coupling(tmp_path, capsys):
    """Twin experiment: the balance model's own bidisperse phi, flux and sigma22 (Eq. 18 packing and
    Eq. 21 coupling off their defaults); the recovery with --model of that system gives its sigma22
    back, the one with the defaults does not."""
    truth = sbm_measurement(SBMParams(kind="bidisperse", H_y=40.0, f_D=0.0288, phi_B=0.4, lam=0.6, beta=0.5,
                                      packing_c=0.4, phi_mono_c=0.62, eps_ab=0.2, eps_ba=0.1),
                            shape=(48, 32), window=(5.0, 35.0, 1.0, 200.0), tol=1e-6, n_y=64)
    truth.save(tmp_path / "bi.h5")
    (tmp_path / "bi.toml").write_text(
        "[channel]\nH_y = 40.0\nf_D = 0.0288\n\n[suspension]\nkind = \"bidisperse\"\nphi_B = 0.4\nlambda = 0.6\n"
        "beta = 0.5\n\n[sbm]\npacking_c = 0.4\nphi_mono_c = 0.62\neps_ab = 0.2\neps_ba = 0.1\n")
    rel = {}
    for name, extra in (("model", ["--model", tmp_path / "bi.toml"]), ("default", [])):
        code, out, err = run_cli(["recover", tmp_path / "bi.h5", "-o", tmp_path / f"{name}.h5", "-q", *WINDOW,
                                  *extra], capsys)
        assert code == 0, err
        rec = Profiles.load(tmp_path / f"{name}.h5").attrs["recovery"]
        rel[name] = max(rec["rel_rms_sigma22_large"], rec["rel_rms_sigma22_small"])
        if name == "model":
            assert "packing_c = 0.4 (model)" in out and "eps_ab = 0.2 (model)" in out
            assert "hindrance = shauly (model's closure default)" in out
            assert rec["closure_parameters"]["phi_mono_c"] == {"value": 0.62, "from": "model"}
    assert rel["model"] < 2e-3 and rel["default"] > 0.05
    # Eq. 11 (flux from sigma22) with the model's hindrance and coupling gives the model's flux back
    err = {}
    for name, extra in (("model", ["--model", tmp_path / "bi.toml"]), ("default", [])):
        code, out, e = run_cli(["flux", tmp_path / "bi.h5", "--from", "sigma22", "--replace", "-q", "-o",
                                tmp_path / f"j_{name}.h5", *extra], capsys)
        assert code == 0, e
        j = Profiles.load(tmp_path / f"j_{name}.h5")
        err[name] = max(np.linalg.norm((j.field("flux", s) - truth.field("flux", s))[5:-5, 5:])
                        / np.linalg.norm(truth.field("flux", s)[5:-5, 5:]) for s in ("large", "small"))
    assert err["model"] < 0.01 and err["default"] > 0.1
