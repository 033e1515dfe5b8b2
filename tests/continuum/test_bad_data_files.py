"""Damaged profiles files: attributes and fields out of their allowed ranges, and datasets that declare
more data than the grid (or the machine) holds, give one-line errors naming what is wrong and what is
allowed, before anything is read or written."""

import h5py
import numpy as np
import pytest

import continuum.profiles as profiles_mod
from continuum.manufactured import manufactured_profiles
from continuum.profiles import Profiles, ProfilesError


@pytest.fixture(scope="module")
def mono(tmp_path_factory):
    path = tmp_path_factory.mktemp("bad") / "mono.h5"
    manufactured_profiles("mono", ny=41, ng=21).save(path)
    return path


@pytest.fixture(scope="module")
def bi(tmp_path_factory):
    path = tmp_path_factory.mktemp("badbi") / "bi.h5"
    manufactured_profiles("bi", ny=41, ng=21).save(path)
    return path


def damaged(src, dst, edit):
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def set_attr(key, value):
    return lambda f: f.attrs.__setitem__(key, value)


def set_field(name, value, species="all"):
    def edit(f):
        f[f"species/{species}/{name}"][...] = value
    return edit


def one_line_error(path, *words):
    with pytest.raises(ProfilesError) as exc:
        Profiles.load(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg and "allowed" in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


@pytest.mark.parametrize("key,value,words", [
    ("H_y", "abc", ("attribute H_y = 'abc'", "finite number > 0")),
    ("H_y", np.nan, ("attribute H_y = nan", "finite number > 0")),
    ("H_y", -40.0, ("attribute H_y", "> 0")),
    ("H_y", True, ("attribute H_y", "> 0")),
    ("sigma_w", np.nan, ("attribute sigma_w = nan", "finite number >= 0")),
    ("sigma_w", "[1, 2]", ("attribute sigma_w", "finite number >= 0")),
    ("f_D", np.inf, ("attribute f_D", "finite number")),
    ("phi_B", 1.5, ("attribute phi_B", "< 1")),
    ("radius_large", 0.0, ("attribute radius_large", "> 0")),
    ("bulk_velocity", "abc", ("attribute bulk_velocity", "one per strain")),
    ("bulk_velocity", "[1.0, 2.0]", ("attribute bulk_velocity", "list of 21 finite numbers")),
    ("bulk_velocity", "[" + ", ".join(["NaN"] * 21) + "]", ("attribute bulk_velocity", "finite")),
])
def test_bad_attribute_is_one_line(mono, tmp_path, key, value, words):
    assert "allowed" in one_line_error(damaged(mono, tmp_path / "d.h5", set_attr(key, value)), *words)


@pytest.mark.parametrize("key,value", [("radius_small", "x"), ("radius_small", -0.5), ("radius_small", 2.0),
                                       ("beta", 1.5), ("lambda", 0.0)])
def test_bad_bidisperse_attribute_is_one_line(bi, tmp_path, key, value):
    assert "allowed" in one_line_error(damaged(bi, tmp_path / "d.h5", set_attr(key, value)), f"attribute {key}", "allowed")


@pytest.mark.parametrize("value,species", [(-0.5, "all"), (1.0, "all"), (-0.2, "large")])
def test_volume_fraction_out_of_range(mono, bi, tmp_path, value, species):
    src = mono if species == "all" else bi
    assert "allowed" in one_line_error(damaged(src, tmp_path / "d.h5", set_field("phi", value, species)),
                   f"field {species}/phi", "[0, 1)")


def test_noisy_measurement_may_dip_below_zero_within_its_noise(mono, tmp_path):
    def edit(f):
        f.attrs["noise_rms"] = 0.01
        d = f["species/all/phi"]
        a = d[()]
        a[0, 0] = -0.03      # 3 x noise_rms: a noisy measurement near a wall
        d[...] = a
    prof = Profiles.load(damaged(mono, tmp_path / "d.h5", edit))
    assert prof.field("phi").min() == -0.03
    assert "allowed" in one_line_error(damaged(mono, tmp_path / "e.h5", lambda f: (edit(f), set_field("phi", -0.5)(f))),
                   "field all/phi", "noise_rms")


def test_negative_standard_error(mono, tmp_path):
    def edit(f):
        f["species/all"].create_dataset("phi_stderr", data=-np.ones(f["species/all/phi"].shape))
    assert "allowed" in one_line_error(damaged(mono, tmp_path / "d.h5", edit), "field all/phi_stderr", ">= 0")


def test_sparse_dataset_larger_than_the_grid_is_not_read(mono, tmp_path):
    def edit(f):
        del f["species/all/phi"]
        f["species/all"].create_dataset("phi", shape=(200000, 200000), dtype="f8")   # 298 GiB declared
    path = damaged(mono, tmp_path / "d.h5", edit)
    assert path.stat().st_size < 10 * 2**20
    assert "allowed" in one_line_error(path, "field all/phi has shape (200000, 200000)", "(ny, ngamma) = (41, 21)")


def test_grid_larger_than_memory_is_not_read(mono, tmp_path):
    def edit(f):
        for name in list(f["species/all"]):
            del f["species/all"][name]
        del f["grid/y"]
        f["grid"].create_dataset("y", shape=(10**11,), dtype="f8")                    # 745 GiB declared
    assert "allowed" in one_line_error(damaged(mono, tmp_path / "d.h5", edit), "GiB", "more than this machine's")


def test_profiles_larger_than_memory_are_refused_before_reading(mono, tmp_path, monkeypatch):
    monkeypatch.setattr(profiles_mod, "machine_memory", lambda: 1000)
    assert "allowed" in one_line_error(mono, "41 y x 21 gamma", "profiles that fit in memory")


def test_table_attributes_are_checked(tmp_path):
    path = tmp_path / "t.csv"
    manufactured_profiles("mono", ny=6, ng=4).to_csv(path)
    header, *rows = path.read_text().splitlines()
    col = header.split(",").index("H_y")                           # the channel attributes are columns
    rows = [",".join("-1.0" if i == col else v for i, v in enumerate(r.split(","))) for r in rows]
    text = "\n".join([header, *rows]) + "\n"
    path.write_text(text)
    with pytest.raises(ProfilesError) as exc:
        Profiles.from_table(path)
    msg = str(exc.value)
    assert "\n" not in msg and "attribute H_y" in msg and "allowed: a finite number > 0" in msg


# ---------------------------------------------------------------------------- command line
def run_cli(args, capsys):
    from suspflow.cli import main

    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("command,edit,words", [
    (["recover"], set_attr("H_y", "abc"), "attribute H_y"),
    (["flux", "--from", "phi"], set_attr("H_y", "abc"), "attribute H_y"),
    (["recover"], set_attr("H_y", np.nan), "attribute H_y"),
    (["recover"], set_attr("sigma_w", np.nan), "attribute sigma_w"),
    (["recover"], set_field("phi", -0.5), "field all/phi"),
    (["export"], lambda f: (f["species/all"].__delitem__("phi"),
                            f["species/all"].create_dataset("phi", shape=(200000, 200000), dtype="f8")),
     "field all/phi has shape"),
])
def test_cli_refuses_bad_data_and_writes_nothing(mono, tmp_path, capsys, command, edit, words):
    bad = damaged(mono, tmp_path / "bad.h5", edit)
    out = tmp_path / ("o.csv" if command == ["export"] else "o.h5")
    code, stdout, err = run_cli([command[0], bad, "-o", out, *command[1:]], capsys)
    lines = err.strip().splitlines()
    assert code != 0 and len(lines) == 1 and "Traceback" not in err, err
    assert words in lines[0] and "allowed" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]


def test_cli_refuses_bad_bidisperse_radius(bi, tmp_path, capsys):
    bad = damaged(bi, tmp_path / "bad.h5", set_attr("radius_small", "x"))
    code, _, err = run_cli(["recover", bad, "-o", tmp_path / "o.h5"], capsys)
    assert code != 0 and len(err.strip().splitlines()) == 1 and "attribute radius_small = 'x'" in err
    assert "allowed: a finite number > 0 and <= 1" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]
