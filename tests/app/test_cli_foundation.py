"""The command line and scenes: the quickstart, tables through recovery, one-line errors that write nothing."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from continuum.manufactured import manufactured_problem, manufactured_profiles
from continuum.profiles import Profiles
from app_cli import ROOT, run_cli, run_cli_in


def test_table_through_command_line_recovers_manufactured_solution(tmp_path, capsys):
    """A 201 x 91 manufactured table, imported and recovered with default settings: rel. L2 <= 1e-4."""
    prof = manufactured_profiles("mono", ny=201, ng=91)
    table = prof.to_csv(tmp_path / "mono.csv")
    code, out, err = run_cli(["import", table, "-o", tmp_path / "d.h5", "--H-y", 40, "--f-D", 0.0288], capsys)
    assert code == 0, err
    code, out, err = run_cli(["recover", tmp_path / "d.h5", "--method", "fe", "-o", tmp_path / "r.h5"], capsys)
    assert code == 0, err
    assert "rmse_sigma22_all" in out
    r = Profiles.load(tmp_path / "r.h5")
    assert r.y[0] == pytest.approx(5.0) and r.y[-1] == pytest.approx(35.0)
    Y, G = np.meshgrid(r.y, r.gamma, indexing="ij")
    exact = manufactured_problem("mono").exact(Y, G)[0]
    rel = np.linalg.norm(r.field("sigma22_recovered") - exact) / np.linalg.norm(exact)
    assert rel <= 1e-4
    assert r.attrs["recovery"]["rel_rms_sigma22_all"] == pytest.approx(rel, rel=1e-6)
    code, out, err = run_cli(["export", tmp_path / "r.h5", "-o", tmp_path / "r.csv"], capsys)
    header, first = (tmp_path / "r.csv").read_text().split("\n")[:2]
    assert code == 0 and header.startswith("species,y,gamma,phi,flux,sigma22,sigma22_recovered,flux_recovered,H_y,")
    assert dict(zip(header.split(","), first.split(",")))["H_y"] == "40.0"    # channel data as columns


def test_bidisperse_coupled_command_line(tmp_path, capsys):
    prof = manufactured_profiles("coupled", ny=81, ng=31)
    prof.save(tmp_path / "c.h5")
    code, out, err = run_cli(["recover", tmp_path / "c.h5", "-o", tmp_path / "r.h5", "--eps-ab", 0.3,
                              "--eps-ba", 0.1, "--mesh", "32x16"], capsys)
    assert code == 0, err
    r = Profiles.load(tmp_path / "r.h5")
    for sp in ("large", "small"):
        e = r.field("sigma22_recovered", sp) - r.field("sigma22", sp)
        assert np.abs(e).max() < 1e-4 * np.abs(r.field("sigma22", sp)).max()


def test_flux_from_phi_then_recover(tmp_path, capsys):
    """phi-only data: Eq. 22 gives the flux, which feeds the recovery."""
    y = np.linspace(0, 40, 161)
    g = np.linspace(0, 100, 101)
    Y, G = np.meshgrid(y, g, indexing="ij")
    A, H, U = 1e-3, 40.0, 1.3
    phi = 0.4 + (20 / U) * A * 2 * np.pi / H * np.cos(2 * np.pi * Y / H) * 50 * (np.exp(-G / 50) - 1)
    Profiles(y, g, {"all": {"phi": phi}}, {"H_y": H, "bulk_velocity": U}).save(tmp_path / "phi.h5")
    exact = A * np.sin(2 * np.pi * Y / H) * np.exp(-G / 50)
    code, out, err = run_cli(["flux", tmp_path / "phi.h5", "--from", "phi", "-o", tmp_path / "j0.h5",
                              "--smoother", "none"], capsys)
    assert code == 0, err
    assert np.abs(Profiles.load(tmp_path / "j0.h5").field("flux") - exact).max() < 1e-5 * np.abs(exact).max()
    code, out, err = run_cli(["flux", tmp_path / "phi.h5", "--from", "phi", "-o", tmp_path / "j.h5"], capsys)
    assert code == 0, err
    j = Profiles.load(tmp_path / "j.h5").field("flux")  # the default smoother: a small bias on exact data
    assert np.sqrt(np.mean((j - exact) ** 2)) < 1e-3 * np.sqrt(np.mean(exact**2))
    assert np.abs(j - exact).max() < 5e-3 * np.abs(exact).max()
    code, out, err = run_cli(["recover", tmp_path / "j.h5", "-o", tmp_path / "r.h5", "--boundary-stress", -0.4],
                             capsys)
    assert code == 0, err


def test_quickstart_scene_runs(tmp_path, capsys):
    code, out, err = run_cli(["run", ROOT / "cases" / "quickstart.toml", "-o", tmp_path / "qs"], capsys)
    assert code == 0, err
    assert (tmp_path / "qs" / "recover.png").stat().st_size > 10_000
    r = Profiles.load(tmp_path / "qs" / "recover.h5")
    assert r.attrs["recovery"]["rel_rms_sigma22_all"] < 1e-5


BAD_SCENES = [
    # sizes inside every key's range whose product would not fit in memory: refused before allocating
    ("[channel]\nH_y = 10.0\nL_x = 1e6\nL_z = 1e6\n[suspension]\nphi_B = 0.4\n[particles]\nstrain = 1.0\n",
     "would need about"),
    ("[channel]\nH_y = 10.0\nL_x = 14.0\nL_z = 14.0\n[suspension]\nkind = 'bidisperse'\nphi_B = 0.4\n"
     "lambda = 1e-4\nbeta = 0.5\n[particles]\nstrain = 1.0\n", "would need about"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[sbm]\nn_strains = 100001\nny_out = 100001\n",
     "[sbm] would need about"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[recover]\nmethod = 'xx'\n", "method"),
    ("[channel]\nH_y = -1.0\n[suspension]\nphi_B = 0.4\n[data]\n", "H_y"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[data]\ncolour = 1\n", "unknown key 'colour'"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[dat]\n", "unknown section [dat]"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 'high'\n[data]\n", "phi_B"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n", "names no stage"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\nlambda = 0.6\n[data]\n", "lambda"),
    ("[channel]\nH_y = 40.0\n[suspension]\nkind = 'bidisperse'\nphi_B = 0.4\nlambda = 1.5\nbeta = 0.5\n[data]\n",
     "lambda = 1.5"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[data]\n[recover]\nmesh = [0, 3]\n", "mesh"),
    ("[channel]\nH_y = 40.0\n[suspension]\nkind = 'bidisperse'\nphi_B = 0.4\nlambda = 0.6\nbeta = 0.5\n"
     "[data]\nkind = 'bi'\n[recover]\neps_ab = 1.0\neps_ba = 1.0\n", "eps_ab * eps_ba != 1"),
    ("[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n[data]\n[recover]\nwindow = [30.0, 10.0, 20.0, 200.0]\n",
     "window"),
    ("[channel\nH_y = 40.0\n", "not valid TOML"),
]


@pytest.mark.parametrize("text,needle", BAD_SCENES)
def test_bad_scene_is_one_line_error_and_writes_nothing(tmp_path, capsys, text, needle):
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    out_dir = tmp_path / "out"
    code, out, err = run_cli(["run", scene, "-o", out_dir], capsys)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("suspflow: error: ") and needle in err
    assert "Traceback" not in err and not out_dir.exists()
    code, out, err2 = run_cli(["check", scene], capsys)
    assert code == 2 and err2 == err


@pytest.mark.parametrize("args,needle", [
    (["recover", "missing.h5", "-o", "x.h5"], "no such file"),
    (["recover", "{data}", "-o", "x.txt"], "allowed file types"),
    (["recover", "{data}", "-o", "x.h5", "--mesh", "ten"], "--mesh"),
    (["recover", "{data}", "-o", "x.h5", "--window", "20,20,20,200"], "empty recovery window"),
    (["recover", "{data}", "-o", "x.h5", "-C", "-1"], "-C"),
    (["recover", "{data}", "-o", "x.h5", "--method", "svd"], "invalid choice"),
    (["flux", "{data}", "--from", "phi", "--bulk-velocity", "nope", "-o", "x.h5"], "--bulk-velocity"),
    (["flux", "{data}", "--from", "phi", "-o", "x.h5"], "--replace"),
    (["import", "{data}", "-o", "x.h5"], "unknown column"),
    (["frobnicate"], "invalid choice"),
    # flags are checked against the stage's scene bounds (one set of bounds)
    (["recover", "{data}", "-o", "x.h5", "--method", "gnn", "--epochs", "0"], "--epochs 0: allowed: an integer >= 1"),
    (["recover", "{data}", "-o", "x.h5", "--method", "gnn", "--epochs", "-3"], "--epochs -3"),
    (["recover", "{data}", "-o", "x.h5", "--method", "gnn", "--bases", "0"], "--bases 0: allowed: an integer >= 1"),
    (["recover", "{data}", "-o", "x.h5", "--method", "gnn", "--bases", "100"], "<= 12"),
    (["recover", "{data}", "-o", "x.h5", "--method", "gnn", "--width", "0"], "--width 0"),
    (["recover", "{data}", "-o", "x.h5", "--alpha", "-5"], "--alpha -5"),
    (["recover", "{data}", "-o", "x.h5", "--phi-m", "1.5"], "--phi-m 1.5: allowed: a number > 0 and < 1"),
    (["recover", "{data}", "-o", "x.h5", "--mesh", "100000x100000"], "<= 2048"),
    (["recover", "{data}", "-o", "x.h5", "--method", "gnn", "--quadrature", "100000x100000"], "--quadrature"),
    (["plot", "{data}", "-o", "x.png", "--strains", "0"], "--strains 0"),
    (["plot", "{data}", "-o", "x.png", "--strains", "-1"], "--strains -1"),
    (["plot", "{data}", "-o", "x.png", "--strains", "20,1e9"], "strain values in [20, 200]"),
    (["import", "{data}", "-o", "x.h5", "--H-y", "-40"], "--H-y -40"),
    (["import", "{data}", "-o", "x.h5", "--H-y", "40", "--f-D", "nan"], "--f-D nan"),
    (["import", "{binary}", "-o", "x.h5"], "not UTF-8 text"),
    (["check", "{binary}"], "not UTF-8 text"),
    (["check", "{latin}"], "not UTF-8 text (byte 23)"),
])
def test_bad_arguments_are_one_line_errors(tmp_path, capsys, args, needle):
    data = tmp_path / "d.h5"
    manufactured_profiles("mono", ny=21, ng=9).save(data)
    if args[:1] == ["import"]:
        data = tmp_path / "t.csv"
        data.write_text("y,gamma,colour\n0,0,1\n")
    (tmp_path / "b.bin").write_bytes(b"\xff\xfe\x00y,gamma\n")
    (tmp_path / "l.toml").write_bytes("[channel]\nH_y = 4 # caf\u00e9\n".encode("latin-1"))
    args = [a.replace("{data}", str(data)).replace("{binary}", str(tmp_path / "b.bin"))
            .replace("{latin}", str(tmp_path / "l.toml")) for a in args]
    before = sorted(p.name for p in tmp_path.iterdir())
    code, out, err = run_cli_in(tmp_path, args, capsys)
    assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_console_script_installed():
    exe = Path(sys.executable).with_name("suspflow")
    res = subprocess.run([str(exe), "check", str(ROOT / "cases" / "quickstart.toml")], capture_output=True, text=True)
    assert res.returncode == 0 and "valid" in res.stdout


def test_gnn_recovery_command_line_saves_reloadable_bases(tmp_path, capsys):
    """--method gnn on a small budget: close to the exact stress; the saved bases re-evaluate identically."""
    from inverse.gnn import GNNResult

    manufactured_profiles("mono", ny=61, ng=31).save(tmp_path / "d.h5")
    code, out, err = run_cli(["recover", tmp_path / "d.h5", "--method", "gnn", "-o", tmp_path / "g.h5", "--bases", 2,
                              "--quadrature", "48x24", "--epochs", 150, "-q"], capsys)
    assert code == 0, err
    assert "per-basis error estimates" in out
    r = Profiles.load(tmp_path / "g.h5")
    assert r.attrs["recovery"]["rel_rms_sigma22_all"] < 1e-3
    res = GNNResult.load(tmp_path / "g.gnn.pt")
    Y, G = np.meshgrid(r.y, r.gamma, indexing="ij")
    np.testing.assert_array_equal(res.evaluate(Y, G)[0], r.field("sigma22_recovered"))


def test_twin_scene_sbm_then_recovery(tmp_path, capsys):
    """[sbm] then [recover] in one scene: the recovery gives back the model's own sigma22."""
    code, out, err = run_cli(["run", ROOT / "cases" / "twin_sbm_mono.toml", "-o", tmp_path / "t", "-q"], capsys)
    assert code == 0, err
    r = Profiles.load(tmp_path / "t" / "recover.h5")
    assert r.attrs["source"] == "sbm"
    assert r.attrs["recovery"]["rel_rms_sigma22_all"] < 1e-4


def test_no_command_overwrites_its_input(tmp_path, capsys):
    """Outputs that are (or would write beside them) an input are refused, and the input is untouched;
    XDMF heavy data go to OUT.xdmf.h5, never OUT.h5; written files honour the umask."""
    import hashlib
    import stat

    prof = manufactured_profiles("mono", ny=21, ng=11)
    src = tmp_path / "a.h5"
    prof.save(src)
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    table = prof.to_csv(tmp_path / "a.csv")
    cases = [(False, ["export", src, "-o", tmp_path / "a.h5.csv"]),  # a new name: allowed
             (True, ["recover", src, "--method", "fe", "-o", src]),
             (True, ["flux", src, "--from", "sigma22", "-o", src]),
             (True, ["plot", src, "-o", tmp_path / "p.png", "--reference", tmp_path / "p.png"]),
             (False, ["import", table, "-o", tmp_path / "a.csv.h5"])]
    for refused, args in cases:
        code, out, err = run_cli(args, capsys)
        assert (code == 2) == refused, (args, err)
        if refused:
            assert err.count("\n") == 1 and "would overwrite the input" in err, err
    # XDMF: a.xdmf beside a.h5 must not replace a.h5 (meshio would write a.h5)
    code, out, err = run_cli(["export", src, "-o", tmp_path / "a.xdmf"], capsys)
    assert code == 0, err
    assert hashlib.sha256(src.read_bytes()).hexdigest() == digest
    assert (tmp_path / "a.xdmf.h5").is_file() and "a.xdmf.h5:/" in (tmp_path / "a.xdmf").read_text()
    import meshio

    mesh = meshio.read(tmp_path / "a.xdmf")
    np.testing.assert_allclose(mesh.point_data["all_phi"], prof.field("phi").ravel())
    # heavy data that would be the input itself: refused
    heavy_in = tmp_path / "b.xdmf.h5"
    prof.save(heavy_in)
    code, out, err = run_cli(["export", heavy_in, "-o", tmp_path / "b.xdmf"], capsys)
    assert code == 2 and "writes" in err and not (tmp_path / "b.xdmf").exists(), err
    mask = os.umask(0o022)
    try:
        os.umask(0o022)
        run_cli(["export", src, "-o", tmp_path / "c.xdmf"], capsys)
        prof.save(tmp_path / "c.h5")
    finally:
        os.umask(mask)
    for f in ("c.xdmf", "c.xdmf.h5", "c.h5"):
        assert stat.S_IMODE((tmp_path / f).stat().st_mode) == 0o644, f
    assert hashlib.sha256(src.read_bytes()).hexdigest() == digest


def test_bad_resumes_are_one_line_errors(tmp_path, capsys):
    """A resume with another dt, a truncated checkpoint, an emptied trajectory: one line, files untouched."""
    import hashlib

    scene = ROOT / "cases" / "small_mono_fcm.toml"
    run = tmp_path / "run"
    code, out, err = run_cli(["simulate", scene, "-o", run, "--steps", "2", "-q"], capsys)
    assert code == 0, err
    ckpt, traj = run / "checkpoint.h5", run / "trajectory.h5"

    def digest():
        return [hashlib.sha256(p.read_bytes()).hexdigest() for p in (ckpt, traj)]

    other = tmp_path / "dt.toml"
    other.write_text(scene.read_text().replace("dt = 4e-3", "dt = 2e-3"))
    good, before = ckpt.read_bytes(), digest()
    for damage, needle in ((None, "differs in dt"), ("ckpt", "not a readable checkpoint"),
                           ("traj", "not HDF5")):
        if damage == "ckpt":
            ckpt.write_bytes(good[:1000])
        elif damage == "traj":
            ckpt.write_bytes(good)
            traj.write_bytes(b"")
        before = digest()
        code, out, err = run_cli(["simulate", other if damage is None else scene, "-o", run, "--steps", "4", "-q"],
                                 capsys)
        assert code == 2 and err.count("\n") == 1 and needle in err, err
        assert digest() == before


def test_bad_files_and_output_paths_are_one_line_errors(tmp_path, capsys):
    """Profiles whose field is a group or strings, a window with too few data points, an output that is
    a directory or lies below a file: one line each, exit 2, nothing written."""
    import h5py

    prof = manufactured_profiles("mono", ny=21, ng=11)
    good = tmp_path / "good.h5"
    prof.save(good)
    group, strings = tmp_path / "group.h5", tmp_path / "strings.h5"
    for path, make in ((group, lambda g: g.create_group("phi")),
                       (strings, lambda g: g.create_dataset("phi", data=np.full((21, 11), b"x")))):
        prof.save(path)
        with h5py.File(path, "r+") as f:
            del f["species/all/phi"]
            make(f["species/all"])
    (tmp_path / "adir.h5").mkdir()
    (tmp_path / "afile").write_text("x")
    cases = [([group], "field all/phi is a group"), ([strings], "field all/phi is of type"),
             ([good, "--window", "5,5.1,20,20.1"], "at least 2 data points"),
             ([good, "-o", tmp_path / "adir.h5"], "is a directory"),
             ([good, "-o", tmp_path / "afile" / "x.h5"], "is a file, not a folder")]
    for args, needle in cases:
        before = sorted(p.name for p in tmp_path.iterdir())
        out = [] if "-o" in args else ["-o", tmp_path / "r.h5"]
        code, _, err = run_cli(["recover", *args, *out, "--method", "fe"], capsys)
        assert code == 2 and err.count("\n") == 1 and needle in err, err
        assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_plot_takes_a_count_or_strain_values(tmp_path, capsys):
    prof = manufactured_profiles("mono", ny=21, ng=11)
    prof.save(tmp_path / "d.h5")
    for strains in ("3", "20.5,100,199.9"):
        code, out, err = run_cli(["plot", tmp_path / "d.h5", "-o", tmp_path / "p.png", "--strains", strains], capsys)
        assert code == 0 and (tmp_path / "p.png").stat().st_size > 10_000, err
    from suspflow.plots import strain_indices

    g = prof.gamma
    assert list(strain_indices(g, [g[2] + 1e-3, g[7]])) == [2, 7] and len(strain_indices(g, 3)) == 3
