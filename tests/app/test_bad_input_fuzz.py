"""Bad inputs found by a fuzzing pass: outputs that would overwrite inputs or cannot be written,
inputs that exist but cannot be read, sizes that do not fit, values that overflow, flags looser
than their scene keys, tables outside their channel, and numerical warnings before an error.

Every case: exit status 2, one stderr line naming what is wrong and what is allowed, no traceback,
nothing written or changed (listing and checksums of the whole folder before and after)."""

from __future__ import annotations

import shutil
import warnings

import h5py
import numpy as np
import pytest
from app_cli import ROOT, run_cli, run_cli_in, snapshot as _snapshot

SYSTEM = "[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n"
SMALL_SBM = "[sbm]\nstrain = 100.0\nn_strains = 21\nny_out = 41\nn_y = 16\n"


def refused(args, capsys, root, *needles):
    """``suspflow ARGS`` (in ``root``): exit 2, one stderr line with every needle, nothing written."""
    before = _snapshot(root)
    code, out, err = run_cli_in(root, args, capsys)
    assert code == 2, (code, out, err)
    assert err.count("\n") == 1 and err.startswith("suspflow: error: "), err
    assert "Traceback" not in out + err
    for n in needles:
        assert n in err, (n, err)
    assert _snapshot(root) == before, "something was written or changed"
    return err


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """B: profiles of a small balance-model run (phi, flux, sigma22, u_z, ...)."""
    d = tmp_path_factory.mktemp("base")
    (d / "s.toml").write_text(SYSTEM + SMALL_SBM)
    from suspflow.cli import main

    assert main(["forward", str(d / "s.toml"), "-o", str(d / "sbm.h5"), "-q"]) == 0
    return d / "sbm.h5"


@pytest.fixture
def work(tmp_path, base):
    shutil.copy(base, tmp_path / "B.h5")
    return tmp_path


# ------------------------------------------------------------------ 1, 2: run and its fixed output names
def test_run_refuses_to_overwrite_its_data_file(work, capsys):
    r1 = work / "r1"
    r1.mkdir()
    shutil.copy(work / "B.h5", r1 / "data.h5")
    (r1 / "scene.toml").write_text(SYSTEM + '[data]\nsource = "file"\npath = "data.h5"\n')
    assert "allowed" in refused(["run", "r1/scene.toml", "-o", "r1"], capsys, work, "-o r1", "data.h5", "[data] path", "allowed")


def test_run_refuses_to_overwrite_its_scene(work, capsys):
    r2 = work / "r2"
    r2.mkdir()
    (r2 / "calibrate.toml").write_text(SYSTEM + SMALL_SBM + '[calibrate]\nfit = ["K_n"]\nmax_runs = 5\nn_y = 16\n')
    assert "allowed" in refused(["run", "r2/calibrate.toml", "-o", "r2"], capsys, work, "calibrate.toml", "the scene", "allowed")


def test_run_refuses_a_figure_path_that_is_an_input_or_a_folder(work, capsys):
    (work / "o").mkdir()
    (work / "o" / "sbm.png").mkdir()
    (work / "s.toml").write_text(SYSTEM + SMALL_SBM)
    assert "allowed" in refused(["run", "s.toml", "-o", "o"], capsys, work, "sbm.png", "directory", "allowed")
    (work / "p").mkdir()
    shutil.copy(work / "B.h5", work / "p" / "recover.png")
    (work / "t.toml").write_text(SYSTEM + SMALL_SBM + '[recover]\nmesh = [8, 4]\nreference = "p/recover.png"\n')
    assert "allowed" in refused(["run", "t.toml", "-o", "p"], capsys, work, "recover.png", "[recover] reference")


# ------------------------------------------------------------------ 3, 4: side files of a command
GNN = ["--method", "gnn", "--bases", "1", "--epochs", "2", "--quadrature", "8x8", "--width", "4", "-q"]


def test_recover_gnn_refuses_an_input_named_like_its_bases_file(work, capsys):
    (work / "o").mkdir()
    shutil.copy(work / "B.h5", work / "o" / "r.gnn.pt")
    assert "allowed" in refused(["recover", "o/r.gnn.pt", "-o", "o/r.h5", *GNN], capsys, work, "o/r.gnn.pt", "input", "allowed")


@pytest.mark.parametrize("args,folder", [
    (["recover", "B.h5", "-o", "o/q.h5", *GNN], "o/q.gnn.pt"),
    (["forward", "s.toml", "-o", "o/pngdir.h5"], "o/pngdir.png"),
], ids=["recover-gnn-bases", "forward-png"])
def test_a_side_file_path_that_is_a_folder_is_refused_before_work(work, capsys, args, folder):
    (work / "s.toml").write_text(SYSTEM + SMALL_SBM)
    (work / folder).mkdir(parents=True)
    err = refused(args, capsys, work, folder, "is a directory", "allowed")
    assert ".tmp" not in err


# ------------------------------------------------------------------ 5: inputs that exist but cannot be read
@pytest.mark.parametrize("extra,needle", [
    ('[recover]\ninput = "notes.h5"\n', "[recover] input"),
    ("[recover]\nwindow = [5.0, 35.0, 500.0, 600.0]\n", "gamma in [0, 100]"),
    ("[recover]\nwindow = [5.0, 55.0, 20.0, 60.0]\n", "H_y = 40"),
    ('[recover]\nreference = "notes.h5"\n', "[recover] reference"),
    ('[flux]\ninput = "notes.h5"\n', "[flux] input"),
    ('[calibrate]\nfit = ["K_n"]\ninput = "notes.h5"\n', "[calibrate] input"),
    ('[learn]\ninput = ["notes.h5"]\n', "[learn] input"),
], ids=["recover-input", "recover-window-strain", "recover-window-y", "recover-reference", "flux-input",
        "calibrate-input", "learn-input"])
def test_unreadable_inputs_and_windows_outside_the_data_are_refused_by_check_and_run(work, capsys, extra, needle):
    (work / "notes.h5").write_text("some notes\n")
    (work / "s.toml").write_text(SYSTEM + SMALL_SBM + extra)
    assert "allowed" in refused(["check", "s.toml"], capsys, work, needle, "allowed")
    assert "allowed" in refused(["run", "s.toml", "-o", "out"], capsys, work, needle, "allowed")


def test_a_data_path_that_is_not_hdf5_is_refused_by_check(work, capsys):
    (work / "notes.h5").write_text("some notes\n")
    (work / "s.toml").write_text(SYSTEM + '[data]\nsource = "file"\npath = "notes.h5"\n')
    assert "allowed" in refused(["check", "s.toml"], capsys, work, "[data] path", "not an HDF5 file", "allowed")


def test_a_window_inside_the_data_still_passes(work, capsys):
    (work / "s.toml").write_text(SYSTEM + SMALL_SBM + "[recover]\nwindow = [5.0, 35.0, 20.0, 100.0]\n")
    code, out, err = run_cli(["check", work / "s.toml"], capsys)
    assert code == 0, err


# ------------------------------------------------------------------ 7, 8, 9: sizes that do not fit
def test_learn_refuses_a_network_that_does_not_fit(work, capsys):
    assert "allowed" in refused(["learn", "mor", "B.h5", "-o", "o/m.pt", "--width", "4096", "--depth", "512", "--steps", "5"],
            capsys, work, "would need about", "GiB", "allowed")
    (work / "s.toml").write_text(SYSTEM + SMALL_SBM + "[learn]\nwidth = 4096\ndepth = 512\n")
    assert "allowed" in refused(["check", "s.toml"], capsys, work, "[learn] would need about", "allowed")


def test_recover_mesh_estimate_covers_the_measured_peaks(work, capsys):
    from suspflow.stages.recover import memory_estimate

    # peak resident memory measured with /usr/bin/time -v (one species, Q2): 2.11 GB at 512^2, 4.56 GB at 768^2
    assert memory_estimate({"mesh": [512, 512], "order": 2})[0] > 1.2 * 2.11e9
    assert memory_estimate({"mesh": [768, 768], "order": 2})[0] > 1.2 * 4.56e9
    assert memory_estimate({"mesh": [1024, 1024], "order": 1})[0] > 1.2 * 2.47e9
    assert "allowed" in refused(["recover", "B.h5", "-o", "o/x.h5", "--mesh", "2048x2048"], capsys, work, "would need about", "Q2 on 2048 x 2048",
            "allowed")


def test_manufactured_data_size_is_limited(work, capsys):
    (work / "s.toml").write_text(SYSTEM + "[data]\nny = 20001\nngamma = 20001\n")
    assert "allowed" in refused(["check", "s.toml"], capsys, work, "[data] ny = 20001", "ny x ngamma <=")
    assert "allowed" in refused(["run", "s.toml", "-o", "out"], capsys, work, "[data] ny = 20001", "ny x ngamma <=")


# ------------------------------------------------------------------ 10: values that overflow
HUGE_GAP = "[channel]\nH_y = 1e300\n[suspension]\nphi_B = 0.4\n[sbm]\n"


@pytest.mark.parametrize("args", [
    ["check", "huge.toml"],
    ["forward", "huge.toml", "-o", "o.h5"],
    ["flux", "B.h5", "--from", "phi", "--replace", "-o", "o.h5", "--prior", "huge.toml"],
    ["flux", "B.h5", "--from", "phi", "--replace", "-o", "o.h5", "--model", "huge.toml", "--bulk-velocity", "closure"],
    ["recover", "B.h5", "-o", "o.h5", "--boundary-stress", "closure", "--model", "huge.toml"],
    ["calibrate", "B.h5", "-o", "fit.toml", "--fit", "K_n", "--scene", "huge.toml"],
], ids=["check", "forward", "flux-prior", "flux-closure", "recover-closure", "calibrate-scene"])
def test_an_absurd_gap_is_refused_everywhere(work, capsys, args):
    (work / "huge.toml").write_text(HUGE_GAP)
    assert "allowed" in refused(args, capsys, work, "H_y = 1e+300", "allowed a number > 0 and <= 1e+06")


@pytest.mark.parametrize("args", [
    ["flux", "B.h5", "--from", "sigma22", "-o", "o.h5", "--H-y", "1e300"],
    ["import", "t.csv", "-o", "o.h5", "--H-y", "1e300"],
], ids=["flux", "import"])
def test_an_absurd_gap_flag_is_refused(work, capsys, args):
    (work / "t.csv").write_text("y,gamma,phi\n0,0,0.4\n1,0,0.4\n0,1,0.4\n1,1,0.4\n")
    assert "allowed" in refused(args, capsys, work, "--H-y 1e+300", "<= 1e+06")


@pytest.mark.parametrize("key", ["K_s", "K_n", "lambda_2", "xi", "alpha"])
def test_absurd_closure_coefficients_are_refused_in_one_line(work, capsys, key):
    (work / "s.toml").write_text(SYSTEM + SMALL_SBM + f"{key} = 1e300\n")
    assert "allowed" in refused(["forward", "s.toml", "-o", "o.h5"], capsys, work, f"[sbm] {key} = 1e+300", "<= 1e+06")


_NOISY = """
import sys, warnings
import numpy as np
from suspflow import cli

def noisy(args):
    np.log(np.zeros(1))  # numpy: RuntimeWarning divide by zero
    warnings.warn("overflow somewhere", RuntimeWarning)
    if sys.argv[1] == "fail":
        raise cli.UsageError("the one line")
    return 0
cli.cmd_check = noisy
sys.exit(cli.main(["check", "x.toml"]))
"""


def test_numerical_warnings_before_an_error_do_not_reach_stderr(tmp_path):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", _NOISY, "fail"], capture_output=True, text=True, cwd=tmp_path,
                       timeout=120)
    assert p.returncode == 2 and p.stderr == "suspflow: error: the one line\n", p.stderr
    # a command that succeeds still prints them (after its work)
    p = subprocess.run([sys.executable, "-c", _NOISY, "ok"], capture_output=True, text=True, cwd=tmp_path,
                       timeout=120)
    assert p.returncode == 0 and "divide by zero" in p.stderr and "overflow somewhere" in p.stderr, p.stderr


def test_other_warnings_are_printed_at_once(work, capsys, monkeypatch):
    from suspflow import cli

    def noisy(args):
        warnings.warn("a convergence warning", UserWarning)
        raise cli.UsageError("the one line")
    monkeypatch.setattr(cli, "cmd_check", noisy)
    with pytest.warns(UserWarning, match="a convergence warning"):
        code, out, err = run_cli(["check", "x.toml"], capsys)
    assert code == 2


def test_flux_on_data_with_a_nan_gap_is_one_line(work, capsys):
    shutil.copy(work / "B.h5", work / "nan.h5")
    with h5py.File(work / "nan.h5", "r+") as f:
        f.attrs["H_y"] = float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert "allowed" in refused(["flux", "nan.h5", "--from", "phi", "--replace", "-o", "o.h5", "-q"], capsys, work, "H_y")


# ------------------------------------------------------------------ 15: flags bounded like their scene keys
@pytest.mark.parametrize("args,needle", [
    (["flux", "B.h5", "--from", "phi", "--replace", "-o", "o.h5", "--bulk-velocity", "-1"], "--bulk-velocity -1"),
    (["flux", "B.h5", "--from", "phi", "--replace", "-o", "o.h5", "--bulk-velocity", "0"], "--bulk-velocity 0"),
    (["flux", "B.h5", "--from", "phi", "--replace", "-o", "o.h5", "--flow-rate", "-1"], "--flow-rate -1"),
    (["flux", "B.h5", "--from", "phi", "--replace", "-o", "o.h5", "--flow-rate", "0"], "--flow-rate 0"),
    (["simulate", str(ROOT / "cases" / "small_mono_fcm.toml"), "-o", "sim", "--strain", "inf"], "--strain inf"),
    (["simulate", str(ROOT / "cases" / "small_mono_fcm.toml"), "-o", "sim", "--strain", "nan"], "--strain nan"),
    (["ensemble", str(ROOT / "cases" / "small_mono_fcm.toml"), "-o", "ens", "--strain", "inf"], "--strain inf"),
    (["learn", "mor", "B.h5", "-o", "m.pt", "--threads", "1000"], "--threads 1000"),
], ids=["bulk-neg", "bulk-zero", "flow-neg", "flow-zero", "strain-inf", "strain-nan", "ensemble-strain-inf",
        "learn-threads"])
def test_flags_use_the_scene_keys_bounds(work, capsys, args, needle):
    err = refused(args, capsys, work, needle, "allowed")
    assert "finite" in err or ">" in err or "<=" in err


# ------------------------------------------------------------------ 16: imported tables outside their channel
@pytest.mark.parametrize("rows,flags,needle", [
    ([(-5, 0), (100, 0), (-5, 1), (100, 1)], ["--H-y", "40"], "y from -5 to 100"),
    ([(0, 0), (1, 0), (0, 1), (1, 1)], ["--H-y", "0.5"], "H_y = 0.5"),
], ids=["outside-40", "outside-half"])
def test_import_refuses_y_outside_the_channel(work, capsys, rows, flags, needle):
    (work / "t.csv").write_text("y,gamma,phi\n" + "".join(f"{y},{g},0.4\n" for y, g in rows))
    assert "allowed" in refused(["import", "t.csv", "-o", "o.h5", *flags], capsys, work, needle, "allowed: y in [0, H_y]")


@pytest.mark.parametrize("value", ["-5", "0", "1e300"])
def test_import_refuses_a_bad_gap_in_the_table_attributes(work, capsys, value):
    (work / "t.csv").write_text('# suspflow-attrs: {"H_y": %s}\ny,gamma,phi\n0,0,0.4\n1,0,0.4\n0,1,0.4\n1,1,0.4\n'
                                % value)
    assert "allowed" in refused(["import", "t.csv", "-o", "o.h5"], capsys, work, "H_y", "allowed")


def test_import_within_the_channel_still_works(work, capsys):
    (work / "t.csv").write_text("y,gamma,phi\n0,0,0.4\n1,0,0.4\n0,1,0.4\n1,1,0.4\n")
    code, out, err = run_cli(["import", work / "t.csv", "-o", work / "o.h5", "--H-y", "1"], capsys)
    assert code == 0, err


# ------------------------------------------------------------------ minor
def test_plot_refuses_an_unknown_field(work, capsys):
    assert "allowed" in refused(["plot", "B.h5", "-o", "p.png", "--fields", "phi,foo"], capsys, work, "'foo'", "allowed: fields from",
            "sigma22")


# ------------------------------------------------------------------ second fuzzing pass
def test_a_figure_replaces_a_symbolic_link_and_leaves_its_target_alone(work, capsys):
    """A figure path that is a symbolic link (to an input or an unrelated file) is replaced by the
    figure: the file the link pointed to keeps its bytes (plot's own figure and forward's side one)."""
    (work / "other.txt").write_text("keep\n")
    (work / "lk.png").symlink_to(work / "other.txt")
    code, out, err = run_cli(["plot", work / "B.h5", "-o", work / "lk.png"], capsys)
    assert code == 0, err
    assert (work / "other.txt").read_text() == "keep\n"
    assert not (work / "lk.png").is_symlink() and (work / "lk.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = (work / "B.h5").read_bytes()
    (work / "s.toml").write_text(SYSTEM + SMALL_SBM)
    (work / "f.png").symlink_to(work / "B.h5")
    code, out, err = run_cli(["forward", work / "s.toml", "-o", work / "f.h5", "-q"], capsys)
    assert code == 0, err
    assert (work / "B.h5").read_bytes() == before and not (work / "f.png").is_symlink()


def test_calibrate_refuses_a_volume_fraction_flag_beside_a_scene(work, capsys):
    (work / "s.toml").write_text(SYSTEM + SMALL_SBM)
    assert "allowed" in refused(["calibrate", "B.h5", "-q", "--scene", "s.toml", "-o", "c.toml", "--fit", "alpha", "--max-runs", "2",
             "--phi-B", "2"], capsys, work, "--phi-B 2 with --scene s.toml", "allowed: one of the two")


def test_an_ensemble_refuses_to_write_into_the_run_it_reseeds(work, capsys):
    """-o equal to --reseed-from, or a folder above it, would overwrite the original run's files."""
    orig = work / "orig"
    orig.mkdir()
    (orig / "trajectory.h5").write_bytes(b"not read: refused before")
    scene = ROOT / "cases" / "small_mono_fcm.toml"
    for out in (orig, work):
        assert "allowed" in refused(["ensemble", scene, "--members", "2", "--sequential", "-o", out, "--reseed-from", orig,
                 "--reseed-at", "0.008", "--reseed-length", "0.004"], capsys, work, "would write into the original run",
                "allowed")


def test_an_ensemble_member_input_error_is_one_line_without_retries(tmp_path):
    """A member that fails for good (too few steps to write profiles) through Dask: one line on stderr,
    no worker tracebacks, no retries (the member ran once: one member.log line of its own)."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "suspflow.cli", "ensemble", str(ROOT / "cases" / "small_mono_fcm.toml"),
                           "--members", "2", "--steps", "2", "--workers", "2", "-o", str(tmp_path / "e")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "wrote no profiles" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and "Compute Failed" not in proc.stderr
