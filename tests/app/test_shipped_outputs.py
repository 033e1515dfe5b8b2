"""benchmarks/shipped_outputs.py (issue 31 item 4): ``compare`` on small handmade records (no scene
runs): identical files pass, a changed value or a missing file fails with the file and dataset
named, provenance (dates, argv, wall times, paths) is ignored, a stated tolerance is reported with
its reason; and the reduction of a scene keeps every key but the long ones."""

import importlib.util
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("shipped_outputs", ROOT / "benchmarks" / "shipped_outputs.py")
so = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(so)


def _provenance(created, argv):
    return json.dumps({"suspflow": "0.1.0", "created": created, "argv": argv, "python": "3.11.7",
                       "versions": {"numpy": "2.4.6"}, "threads": {"cpu_count": 2}})


def _record(root, *, phi=None, created="2026-12-24T18:48:01+00:00", wall=0.066, k_n=0.75):
    """A record folder as `record` writes it: one scene with an HDF5 output, its logs and manifest."""
    root.mkdir()
    (root / "sbm_case").mkdir()
    (root / "_logs").mkdir()
    phi = np.linspace(0.3, 0.6, 12).reshape(3, 4) if phi is None else phi
    with h5py.File(root / "sbm_case" / "sbm.h5", "w") as f:
        f.attrs["provenance"] = _provenance(created, ["run", f"{root}/_scenes/sbm_case.toml"])
        f.attrs["stats"] = json.dumps({"steps": 22, "newton": 154, "wall": wall})
        f.attrs["K_n"] = k_n
        f.attrs["time"] = json.dumps([0.0, 37.7, 75.3])
        g = f.create_group("species/all")
        d = g.create_dataset("phi", data=phi)
        d.attrs["units"] = "1"
        f.create_dataset("grid/gamma", data=np.array([0.0, 1.0, np.nan, 3.0]))
    (root / "sbm_case" / "sbm.png").write_bytes(b"\x89PNG" + created.encode())
    (root / "_logs" / "sbm_case.run.stdout").write_text(
        f"[sbm]\n  P3, 64 elements: 22 steps, {wall} s\n  wrote {root}/sbm_case/sbm.h5\ndone in {wall * 40:.1f} s\n")
    (root / "manifest.json").write_text(json.dumps({"out": str(root), "started": created, "scenes": {
        "sbm_case": {"mode": "run", "changes": [], "check_rc": 0, "run_rc": 0, "run_s": wall * 40}}}))
    return root


def _compare(capsys, a, b, *extra):
    code = so.main(["compare", str(a), str(b), *extra])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_identical_records_pass_with_provenance_ignored(tmp_path, capsys):
    a = _record(tmp_path / "base")
    b = _record(tmp_path / "new", created="2027-01-02T03:04:05+00:00", wall=0.123)
    code, out, _ = _compare(capsys, a, b)
    assert code == 0
    assert "sbm_case/sbm.h5: identical" in out
    assert "_logs/sbm_case.run.stdout: identical" in out        # wall times and the record's path masked
    assert "sbm_case/sbm.png: identical" in out                  # figures: existence only
    assert out.strip().splitlines()[-1] == ("SAME: 4 files, 4 identical, 0 within tolerance, 0 differ, "
                                            "0 missing, 0 extra")


def test_one_ulp_in_a_dataset_is_a_difference(tmp_path, capsys):
    phi = np.linspace(0.3, 0.6, 12).reshape(3, 4)
    changed = phi.copy()
    changed[1, 2] = np.nextafter(changed[1, 2], 1.0)
    a, b = _record(tmp_path / "base", phi=phi), _record(tmp_path / "new", phi=changed)
    code, out, _ = _compare(capsys, a, b)
    assert code == 1
    assert "sbm_case/sbm.h5: differs" in out
    line = next(s for s in out.splitlines() if "/species/all/phi:" in s)
    ulp = float(np.spacing(phi[1, 2]))
    assert f"max abs {ulp:.3g}" in line and "(1 of 12 values)" in line
    assert out.strip().splitlines()[-1].startswith("DIFFERENT: 4 files, 3 identical")


def test_a_stated_tolerance_is_reported_with_its_reason(tmp_path, capsys):
    phi = np.linspace(0.3, 0.6, 12).reshape(3, 4)
    a, b = _record(tmp_path / "base", phi=phi), _record(tmp_path / "new", phi=phi * (1 + 1e-14))
    code, out, _ = _compare(capsys, a, b, "--rtol", "1e-12", "--reason", "sum reordered")
    assert code == 0
    assert "sbm_case/sbm.h5: within" in out
    assert "(tolerance rtol 1e-12, atol 0: sum reordered)" in out.splitlines()[-1]
    code, out, _ = _compare(capsys, a, b, "--rtol", "1e-16", "--reason", "too tight")
    assert code == 1
    code, out, err = _compare(capsys, a, b, "--rtol", "1e-12")
    assert code == 2 and out == ""
    assert err == "shipped_outputs: error: --rtol/--atol need --reason; allowed: a sentence saying why the " \
                  "arithmetic changed\n"


def test_a_physical_attribute_change_is_reported(tmp_path, capsys):
    a, b = _record(tmp_path / "base"), _record(tmp_path / "new", k_n=0.8)
    code, out, _ = _compare(capsys, a, b)
    assert code == 1
    assert "    /@K_n: differs: max abs 0.05, max rel 0.0667 (1 of 1 values)" in out


def test_missing_and_extra_files_and_datasets(tmp_path, capsys):
    a, b = _record(tmp_path / "base"), _record(tmp_path / "new")
    (b / "sbm_case" / "sbm.png").unlink()
    (b / "sbm_case" / "new.txt").write_text("x\n")
    with h5py.File(b / "sbm_case" / "sbm.h5", "a") as f:
        del f["grid/gamma"]
    code, out, _ = _compare(capsys, a, b)
    assert code == 1
    assert "sbm_case/sbm.png: missing in NEW" in out
    assert "sbm_case/new.txt: extra in NEW" in out
    assert "    /grid/gamma: missing: in NEW" in out
    assert out.strip().splitlines()[-1] == ("DIFFERENT: 5 files, 2 identical, 0 within tolerance, 1 differ, "
                                            "1 missing, 1 extra")


def test_masking_of_logs():
    text = ("calibrated on 32768 data in 1.7 s (7 model runs)\n  particle-steps/s: 58.3 (backend numba)\n"
            "time FE 0.11 s, GNN 6.28 s, ratio 0.0175\n# model (2026-12-24T18:48:30+00:00): /x/out/a.toml\n"
            "wall time about 5.7 h on one thread; 7 steps\n")
    assert so.mask_text(text, ["/x/out"]).splitlines() == [
        "calibrated on 32768 data in <TIME> (7 model runs)", "  particle-steps/s: <N> (backend numba)",
        "time FE <TIME>, GNN <TIME>, ratio <N>", "# model (<DATE>): <ROOT>/a.toml",
        "wall time about <TIME> on one thread; 7 steps"]


def test_reduction_keeps_keys_and_cuts_strain():
    scene = {"channel": {"H_y": 10.0, "L_x": 10.0, "L_z": 10.0, "f_D": 0.1152},
             "suspension": {"kind": "monodisperse", "phi_B": 0.4},
             "particles": {"effects": ["walls", "contact"], "dt": 4e-3, "strain": 25.0, "output_every": 0.5,
                           "checkpoint_every": 2.0, "members": 4},
             "recover": {"method": "fe", "window": [1.0, 5.0, 5.0, 25.0]}}
    doc, changes, mode = so.reduce_scene(scene)
    assert mode == "run"
    # strain per step dt f_D H_y / 6 = 7.68e-4: 4 outputs of 10 steps
    assert doc["particles"] == {"effects": ["walls", "contact"], "dt": 4e-3, "strain": 0.03072,
                                "output_every": 0.00768, "checkpoint_every": 0.01536, "members": 4}
    assert doc["recover"]["window"] == [1.0, 5.0, 0.006144, 0.03072]
    assert len(changes) == 4 and scene["particles"]["strain"] == 25.0
    paper = dict(scene, channel={"H_y": 40.0, "L_x": 30.0, "L_z": 60.0, "f_D": 0.0288},
                 particles={"effects": ["walls", "contact", "stresslets"], "dt": 4e-3, "strain": 600.0})
    doc, _, mode = so.reduce_scene(paper)
    assert mode == "check+steps" and doc["particles"]["strain"] == pytest.approx(3 * 4e-3 * 0.0288 * 40 / 6 / 2.83,
                                                                                 rel=2e-3)
    doc, changes, _ = so.reduce_scene({"learn": {"steps": 2000, "width": 32}})
    assert doc["learn"] == {"steps": 100, "width": 32}
    doc, _, _ = so.reduce_scene({"learn": {"steps": 2000, "validate_every": 80}})
    assert doc["learn"] == {"steps": 100, "validate_every": 50}


def test_bad_input_is_one_line(tmp_path, capsys):
    code, out, err = _compare(capsys, tmp_path / "nope", tmp_path)
    assert code == 2 and out == ""
    assert err.startswith(f"shipped_outputs: error: BASE {tmp_path / 'nope'}: not a folder;") and err.count("\n") == 1
    code = so.main(["record", "--out", str(tmp_path / "r"), "--scenes", "no_such_*"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("shipped_outputs: error: --scenes 'no_such_*' matches no scene of")
    assert not (tmp_path / "r").exists()
    with pytest.raises(SystemExit) as exc:
        so.main(["compare", str(tmp_path), str(tmp_path), "--rtol", "-1"])
    assert exc.value.code == 2
    assert capsys.readouterr().err == "shipped_outputs: error: argument --rtol: '-1'; allowed: a finite number >= 0\n"


def test_fftw_wisdom_is_compared_as_a_set_of_entries(tmp_path, capsys):
    """A run that measured its plans and one that imported them export the same wisdom in another order."""
    import pickle

    a, b = _record(tmp_path / "base"), _record(tmp_path / "new")
    lines = ["(fftw-3.3.5 fftw_wisdom #x1 #x2 #x3 #x4", "  (fftw_codelet_r2cb_4 2 #x10bdd #x10bdd #x0 #xc1)",
             "  (fftw_dft_nop_register 0 #x10bdd #x10bdd #x0 #xd6)", ")"]
    wisdom = lambda ls: pickle.dumps(("\n".join(ls).encode(), b"", b""))  # noqa: E731
    (a / "sbm_case" / "fftw_wisdom.pkl").write_bytes(wisdom(lines))
    (b / "sbm_case" / "fftw_wisdom.pkl").write_bytes(wisdom([lines[0], lines[2], lines[1], lines[3]]))
    code, out, _ = _compare(capsys, a, b)
    assert code == 0 and "sbm_case/fftw_wisdom.pkl: identical (same entries in another order)" in out
    (b / "sbm_case" / "fftw_wisdom.pkl").write_bytes(wisdom([lines[0], lines[1], "  (fftw_other 0 #x1)", lines[3]]))
    code, out, _ = _compare(capsys, a, b)
    assert code == 1 and "    (file): differs: 2 wisdom entries differ (other FFTW plans)" in out


def test_compare_one_scene_of_a_record(tmp_path, capsys):
    a, b = _record(tmp_path / "base"), _record(tmp_path / "new")
    (b / "other_case").mkdir()
    (b / "other_case" / "x.txt").write_text("1\n")
    code, out, _ = _compare(capsys, a, b, "--scenes", "sbm_*")
    assert code == 0 and "other_case" not in out
    assert out.strip().splitlines()[-1].startswith("SAME: 4 files, 4 identical")
    code, out, err = _compare(capsys, a, b, "--scenes", "none_*")
    assert code == 2 and err.startswith("shipped_outputs: error: --scenes 'none_*' matches no file of")


def test_the_two_records_roots_mask_alike_whichever_is_longer():
    """base (/x/base) against new (/x/new): a log line naming its own record's folder is the same line."""
    roots = ("/work/golden/base", "/work/golden/new", "/work/golden/base2")
    assert so.mask_text("wrote /work/golden/base/q/data.h5", roots) == so.mask_text("wrote /work/golden/new/q/data.h5", roots)
    assert so.mask_text("wrote /work/golden/base2/q/data.h5", roots) == "wrote <ROOT>/q/data.h5"
