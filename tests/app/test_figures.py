"""What the figures draw, read from the matplotlib Figure each plotting function saves (never pixels):
the strains asked for (labelled with their value, one format), the fields and their physics labels,
the recovery's error panel, paired fields in ``plot``, and the figures of ``recover`` and ``flux``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from continuum.manufactured import manufactured_profiles
from continuum.profiles import Profiles
from suspflow import plots
from suspflow.pipeline import run_stage
from suspflow.scenes import load_scene
from suspflow.schema import SceneError
from app_cli import ROOT, run_cli, snapshot

PHI, S22, FLUX = r"$\phi$", r"$\sigma_{22}/\sigma_w$", r"$j_\perp$ ($a/t$)"


@pytest.fixture
def drawn(monkeypatch):
    """{file name: Figure} of every figure saved while the test runs."""
    figs = {}
    save = plots._save

    def keep(plt, fig, path):
        figs[Path(path).name] = fig
        return save(plt, fig, path)
    monkeypatch.setattr(plots, "_save", keep)
    return figs


def strain_labels(ax):
    return [t for t in ax.get_legend_handles_labels()[1] if "gamma" in t]


def strain_lines(ax):
    return [ln for ln in ax.get_lines() if ln.get_label() and "gamma" in ln.get_label()]


def visible(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


def panel(fig, ylabel):
    found = [ax for ax in visible(fig) if ax.get_ylabel() == ylabel]
    assert found, (ylabel, [ax.get_ylabel() for ax in visible(fig)])
    return found[0]


def columns(prof, values):
    return [int(np.argmin(np.abs(prof.gamma - v))) for v in values]


# ----------------------------------------------------------------------------- balance model
def test_balance_model_figure_draws_the_asked_strains(tmp_path, drawn):
    """plot_strains are strains (not grid positions): 0, 19.4 and 60 on a grid of step 2 draw the columns
    at 0, 20 and 60, labelled with their own values; the old figure drew 0, 10 and 30."""
    (tmp_path / "s.toml").write_text("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[sbm]\nstrain = 60.0\n"
                                     "n_strains = 31\nny_out = 41\nn_y = 16\nplot_strains = [0.0, 19.4, 60.0]\n")
    run_stage(load_scene(tmp_path / "s.toml"), "sbm", tmp_path / "sbm.h5", progress=False)
    prof = Profiles.load(tmp_path / "sbm.h5")
    fig = drawn["sbm.png"]
    phi_ax, s_ax, j_ax = visible(fig)
    for ln, k in zip(strain_lines(phi_ax), columns(prof, (0, 20, 60)), strict=True):
        np.testing.assert_allclose(ln.get_ydata(), prof.field("phi")[:, k])
    np.testing.assert_allclose(strain_lines(s_ax)[-1].get_ydata(), prof.field("sigma22")[:, -1] / prof.attrs["sigma_w"])
    np.testing.assert_allclose(strain_lines(j_ax)[1].get_ydata(), prof.field("flux")[:, columns(prof, [20])[0]])
    assert strain_labels(phi_ax) == [r"$\gamma$ = 0", r"$\gamma$ = 20", r"$\gamma$ = 60"]
    assert [ax.get_ylabel() for ax in (phi_ax, s_ax, j_ax)] == [PHI, S22, FLUX]


@pytest.mark.parametrize("name", ["paper_mono", "twin_sbm_mono", "mor_sbm_bi", "paper_bi_beta050"])
def test_shipped_scenes_plot_strains_are_output_strains(name):
    """The strains drawn for a shipped scene are the output strains nearest to those it asks for (the
    paper's 135 on a grid of step 2 is drawn as 134), never grid positions taken for strains."""
    from suspflow.stages.sbm import build

    scene = load_scene(ROOT / "cases" / f"{name}.toml")
    _, _, _, gamma = build(scene)
    wanted = np.asarray(scene["sbm"]["plot_strains"])
    drawn = gamma[plots.strain_indices(gamma, wanted)]
    assert drawn.size == wanted.size and np.all(np.abs(drawn - wanted) <= 0.5 * np.diff(gamma).max() + 1e-9)
    assert drawn[-1] == gamma[-1]


def test_plot_strains_beyond_the_run_are_a_scene_error(tmp_path):
    (tmp_path / "s.toml").write_text("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[sbm]\nstrain = 60.0\n"
                                     "plot_strains = [0.0, 400.0]\n")
    with pytest.raises(SceneError) as exc:
        load_scene(tmp_path / "s.toml")
    assert "\n" not in str(exc.value) and "plot_strains" in str(exc.value) and "[0, 60]" in str(exc.value)


# ----------------------------------------------------------------------------- labels
def test_physics_axis_labels_and_one_strain_format(tmp_path, capsys, drawn):
    """y labels in the paper's notation with scale or units; strains 1, 31, 200 on a grid where the
    neighbours are close all printed with :g (the old legend gave "1.0", "31", "200.0")."""
    gamma = np.array([0.0, 1.0, 1.05, 31.0, 100.0, 199.9, 200.0])
    prof = manufactured_profiles("mono", ny=21, ng=7)
    Profiles(prof.y, gamma, prof.fields, prof.attrs).save(tmp_path / "d.h5")
    code, out, err = run_cli(["plot", tmp_path / "d.h5", "-o", tmp_path / "p.png", "--fields", "phi,sigma22,flux",
                              "--strains", "1,31,200"], capsys)
    assert code == 0, err
    fig = drawn["p.png"]
    assert [ax.get_ylabel() for ax in visible(fig)] == [PHI, S22, FLUX]
    assert {ax.get_xlabel() for ax in visible(fig)} == {r"$y/a$"}
    assert strain_labels(fig.axes[0]) == [r"$\gamma$ = 1", r"$\gamma$ = 31", r"$\gamma$ = 200"]
    assert plots.field_label("sigma22_recovered", 2.0) == (0.5, r"$\sigma_{22}/\sigma_w$, recovered")
    assert plots.field_label("sigma22")[1] == r"$\sigma_{22}$ ($\mu/t$)"  # no sigma_w recorded: units
    assert plots.field_label("u_z")[1] == r"$u_z$ ($a/t$)"


# ----------------------------------------------------------------------------- recovery
@pytest.fixture(scope="module")
def manufactured(tmp_path_factory):
    d = tmp_path_factory.mktemp("fig")
    prof = manufactured_profiles("mono", ny=41, ng=21)
    prof.save(d / "truth.h5")
    Profiles(prof.y, prof.gamma, {"all": {"phi": prof.field("phi"), "flux": prof.field("flux")}},
             prof.attrs).save(d / "noS.h5")
    return d, prof


def test_recover_writes_its_figure_with_an_error_panel(manufactured, tmp_path, capsys, drawn):
    """`suspflow recover` writes OUT.png (it wrote none): recovered against the reference with the panel
    recovered - reference in sigma_w under each field."""
    d, _ = manufactured
    code, out, err = run_cli(["recover", d / "noS.h5", "-o", tmp_path / "r.h5", "--mesh", "16x8", "-q",
                              "--boundary-stress", "-0.4", "--reference", d / "truth.h5"], capsys)
    assert code == 0, err
    assert f"wrote {tmp_path / 'r.h5'} and {tmp_path / 'r.png'}" in out
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG"
    res = Profiles.load(tmp_path / "r.h5")
    fig = drawn["r.png"]
    sw = res.attrs["sigma_w"]
    err_ax = panel(fig, S22 + ": difference")
    k = columns(res, [res.gamma[-1]])[0]
    np.testing.assert_allclose(strain_lines(err_ax)[-1].get_ydata(),
                               (res.field("sigma22_recovered")[:, k] - res.field("sigma22_reference")[:, k]) / sw)
    panel(fig, FLUX + ": difference")
    top = panel(fig, S22)
    np.testing.assert_allclose(strain_lines(top)[-1].get_ydata(), res.field("sigma22_recovered")[:, k] / sw)
    assert [t.get_text() for t in top.get_legend().get_texts()][-2:] == ["solid: recovered", "dashed: reference"]


def test_recovery_without_a_stress_to_compare_still_draws_it(manufactured, tmp_path, capsys, drawn):
    """phi-only data without a reference: the recovered sigma22 is drawn (the old figure hid its panel)."""
    d, _ = manufactured
    code, out, err = run_cli(["recover", d / "noS.h5", "-o", tmp_path / "r.h5", "--mesh", "16x8", "-q",
                              "--boundary-stress", "-0.4"], capsys)
    assert code == 0, err
    res = Profiles.load(tmp_path / "r.h5")
    ax = panel(drawn["r.png"], r"$\sigma_{22}/\sigma_w$, recovered")
    np.testing.assert_allclose(strain_lines(ax)[0].get_ydata(), res.field("sigma22_recovered")[:, 0] / res.attrs["sigma_w"])
    panel(drawn["r.png"], FLUX + ": difference")  # the flux is still compared with the data's


def test_figure_of_recover_never_overwrites_an_input(manufactured, tmp_path, capsys):
    d, prof = manufactured
    table = tmp_path / "r.png"  # a (gamma, g) table that happens to sit where the figure would go
    np.savetxt(table, np.column_stack([prof.gamma, prof.field("sigma22")[8]]), delimiter=",")
    before = snapshot(tmp_path)
    code, out, err = run_cli(["recover", d / "noS.h5", "-o", tmp_path / "r.h5", "--boundary-stress", table], capsys)
    assert code == 2 and err.count("\n") == 1 and "r.png" in err, err
    assert snapshot(tmp_path) == before


# ----------------------------------------------------------------------------- plot --reference
@pytest.fixture(scope="module")
def recovered(manufactured, tmp_path_factory):
    from suspflow.cli import main

    d, _ = manufactured
    out = tmp_path_factory.mktemp("rec") / "r.h5"
    assert main(["recover", str(d / "truth.h5"), "-o", str(out), "--mesh", "16x8", "-q"]) == 0
    return out


def test_plot_pairs_a_field_with_a_differently_named_reference_field(manufactured, recovered, tmp_path, capsys,
                                                                    drawn):
    """--fields sigma22_recovered=sigma22 --reference truth.h5 (refused before): the pair and its difference."""
    d, truth = manufactured
    code, out, err = run_cli(["plot", recovered, "-o", tmp_path / "c.png", "--fields", "sigma22_recovered=sigma22",
                              "--reference", d / "truth.h5", "--strains", "3"], capsys)
    assert code == 0, err
    res = Profiles.load(recovered)
    sw = res.attrs["sigma_w"]
    fig = drawn["c.png"]
    top, diff = panel(fig, S22), panel(fig, S22 + ": difference")
    k = plots.strain_indices(res.gamma, 3)
    kt = [int(np.argmin(np.abs(truth.gamma - res.gamma[j]))) for j in k]
    iy = [int(np.argmin(np.abs(truth.y - y))) for y in res.y]
    dashed = [ln for ln in top.get_lines() if ln.get_linestyle() == "--" and not ln.get_label().startswith("dashed")]
    np.testing.assert_allclose(dashed[0].get_ydata(), truth.field("sigma22")[iy, kt[0]] / sw, atol=1e-9)
    np.testing.assert_allclose(strain_lines(diff)[1].get_ydata(),
                               (res.field("sigma22_recovered")[:, k[1]] - truth.field("sigma22")[iy, kt[1]]) / sw,
                               atol=1e-9)
    # within one file: the recovered stress against the data's own
    code, out, err = run_cli(["plot", recovered, "-o", tmp_path / "s.png", "--fields",
                              "phi,sigma22_recovered=sigma22"], capsys)
    assert code == 0, err
    fig = drawn["s.png"]
    diff = panel(fig, S22 + ": difference")
    np.testing.assert_allclose(strain_lines(diff)[0].get_ydata(),
                               (res.field("sigma22_recovered")[:, 0] - res.field("sigma22")[:, 0]) / sw)
    panel(fig, PHI)


@pytest.mark.parametrize("fields, needles", [
    ("phi,flux", ["'flux' is not in the reference", "allowed: fields from phi"]),
    ("phi=flux", ["phi=flux", "same quantity"]),
    ("phi=", ["'phi='", "FIELD=REFERENCE_FIELD"]),
])
def test_plot_refuses_a_field_the_reference_lacks(manufactured, tmp_path, capsys, fields, needles):
    """A field the reference lacks is a one-line error naming it and the reference's fields (it was dropped)."""
    d, truth = manufactured
    Profiles(truth.y, truth.gamma, {"all": {"phi": truth.field("phi")}}, truth.attrs).save(tmp_path / "phi.h5")
    before = snapshot(tmp_path)
    code, out, err = run_cli(["plot", d / "truth.h5", "-o", tmp_path / "x.png", "--fields", fields,
                              "--reference", tmp_path / "phi.h5"], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("suspflow: error: "), err
    for n in needles:
        assert n in err, err
    assert snapshot(tmp_path) == before


# ----------------------------------------------------------------------------- flux
def test_flux_writes_its_figure(tmp_path, capsys, drawn):
    """`suspflow flux` writes OUT.png beside its output (it wrote none): phi with its smoothed phi, and the flux."""
    y = np.linspace(0, 40, 41)
    g = np.linspace(0, 100, 21)
    Y, G = np.meshgrid(y, g, indexing="ij")
    phi = 0.4 + 0.01 * np.cos(2 * np.pi * Y / 40) * (np.exp(-G / 50) - 1)
    Profiles(y, g, {"all": {"phi": phi}}, {"H_y": 40.0, "bulk_velocity": 1.3}).save(tmp_path / "phi.h5")
    code, out, err = run_cli(["flux", tmp_path / "phi.h5", "--from", "phi", "-o", tmp_path / "j.h5", "-q",
                              "--smoother", "none"], capsys)
    assert code == 0, err
    assert f"wrote {tmp_path / 'j.h5'} and {tmp_path / 'j.png'}" in out and (tmp_path / "j.png").is_file()
    j = Profiles.load(tmp_path / "j.h5")
    fig = drawn["j.png"]
    np.testing.assert_allclose(strain_lines(panel(fig, FLUX))[-1].get_ydata(), j.field("flux")[:, -1])
    dashed = [ln for ln in panel(fig, PHI).get_lines() if ln.get_linestyle() == "--" and ln.get_xdata().size]
    np.testing.assert_allclose(dashed[0].get_ydata(), j.field("phi_smoothed")[:, 0])
    # a table where the figure would go is an input: refused, nothing written
    np.savetxt(tmp_path / "k.png", np.column_stack([g, np.full_like(g, 1.3)]))
    before = snapshot(tmp_path)
    code, out, err = run_cli(["flux", tmp_path / "phi.h5", "--from", "phi", "-o", tmp_path / "k.h5", "-q",
                              "--bulk-velocity", tmp_path / "k.png"], capsys)
    assert code == 2 and err.count("\n") == 1 and "k.png" in err, err
    assert snapshot(tmp_path) == before


def test_plot_refuses_a_species_the_reference_lacks(manufactured, tmp_path, capsys):
    d, _ = manufactured
    manufactured_profiles("bi", ny=21, ng=11).save(tmp_path / "bi.h5")
    before = snapshot(tmp_path)
    code, out, err = run_cli(["plot", tmp_path / "bi.h5", "-o", tmp_path / "x.png", "--fields", "phi",
                              "--reference", d / "truth.h5"], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert "has no species large; allowed: --species from all" in err
    assert snapshot(tmp_path) == before
