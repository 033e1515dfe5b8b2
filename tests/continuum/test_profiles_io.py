"""Profiles: the HDF5 layout, atomic writes, plain tables in and out, XDMF export."""

import h5py
import numpy as np
import pytest

from continuum.manufactured import manufactured_profiles
from continuum.profiles import Profiles, ProfilesError


def small_profiles():
    y = np.array([0.5, 1.0, 2.0, 4.0])
    g = np.array([0.0, 10.0, 30.0])
    phi = 0.4 + 0.001 * np.outer(y, g)  # a volume fraction in [0, 1) (Profiles.load checks it)
    return Profiles(y, g, {"all": {"phi": phi, "sigma22": -phi}}, {"H_y": 8.0, "sigma_w": 0.1152, "note": "x",
                                                                   "closure": {"K_n": 0.75}})


def test_hdf5_roundtrip_and_layout(tmp_path):
    p = small_profiles()
    path = p.save(tmp_path / "p.h5")
    q = Profiles.load(path)
    np.testing.assert_array_equal(q.y, p.y)
    np.testing.assert_array_equal(q.field("sigma22"), p.field("sigma22"))
    assert q.attrs["H_y"] == 8.0 and q.attrs["closure"] == {"K_n": 0.75}
    with h5py.File(path) as f:
        d = f["species/all/phi"]
        assert d.dims[0].label == "y" and d.dims[1].label == "gamma"
        np.testing.assert_array_equal(d.dims[0][0][()], p.y)
        assert d.attrs["units"] == b"1" and f["grid/y"].attrs["units"] == b"a"  # fixed-length UTF-8
        assert f.attrs["format"] == b"suspflow-profiles"
    assert [x.name for x in tmp_path.iterdir()] == ["p.h5"]  # no temporary left behind


def test_failed_save_leaves_old_file(tmp_path):
    p = small_profiles()
    path = p.save(tmp_path / "p.h5")
    before = path.read_bytes()
    p.attrs["bad"] = object()  # h5py cannot store it: the write fails midway
    with pytest.raises(TypeError):
        p.save(path)
    assert path.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.h5"]


@pytest.mark.parametrize("bad,msg", [
    ({"y": [0, 0, 1]}, "strictly increasing"),
    ({"fields": {"all": {"phi": np.full((3, 2), np.nan)}}}, "NaN"),
    ({"fields": {"all": {"velocity": np.zeros((3, 2))}}}, "unknown field"),
    ({"fields": {"medium": {"phi": np.zeros((3, 2))}}}, "unknown species"),
    ({"fields": {"all": {"phi": np.zeros((2, 2))}}}, "shape"),
])
def test_bad_profiles_rejected(bad, msg):
    kw = {"y": [0, 1, 2], "gamma": [0, 1], "fields": {}}
    kw.update(bad)
    with pytest.raises(ProfilesError, match=msg):
        Profiles(**kw)


def test_load_rejects_foreign_files(tmp_path):
    with h5py.File(tmp_path / "x.h5", "w") as f:
        f["a"] = 1
    with pytest.raises(ProfilesError, match="not a suspflow profiles"):
        Profiles.load(tmp_path / "x.h5")
    (tmp_path / "t.h5").write_text("hello")
    with pytest.raises(ProfilesError, match="not an HDF5"):
        Profiles.load(tmp_path / "t.h5")


def write_table(path, y, g, cols, sep=",", shuffle=True, species=None):
    Y, G = np.meshgrid(y, g, indexing="ij")
    rows = [Y.ravel(), G.ravel()] + [c.ravel() for c in cols.values()]
    data = np.column_stack(rows)
    if shuffle:
        data = data[np.random.default_rng(0).permutation(len(data))]
    head = ["y", "gamma", *cols]
    lines = [sep.join(head)] + [sep.join(repr(float(v)) for v in r) for r in data]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_table_gauss_legendre_grid_roundtrip(tmp_path):
    """A non-uniform (Gauss-Legendre) grid in y, rows in any order, whitespace-separated."""
    x, _ = np.polynomial.legendre.leggauss(12)
    y = 20 + 15 * x
    g = np.array([5.0, 7.5, 40.0, 120.0])
    Y, G = np.meshgrid(y, g, indexing="ij")
    phi = 0.4 + 1e-3 * Y * np.sqrt(G)
    t = write_table(tmp_path / "t.dat", y, g, {"phi": phi, "sigma22": -phi}, sep=" ")
    p = Profiles.from_table(t)
    np.testing.assert_allclose(p.y, y)
    np.testing.assert_allclose(p.field("phi"), phi)
    out = p.to_csv(tmp_path / "o.csv")
    q = Profiles.from_table(out)
    np.testing.assert_array_equal(q.field("sigma22"), p.field("sigma22"))
    assert out.read_text().splitlines()[0] == "species,y,gamma,phi,sigma22"


def test_bidisperse_csv_roundtrip(tmp_path):
    p = manufactured_profiles("bi", ny=9, ng=5)
    q = Profiles.from_table(p.to_csv(tmp_path / "b.csv"))
    assert set(q.species) == {"large", "small", "all"}
    np.testing.assert_array_equal(q.field("flux", "small"), p.field("flux", "small"))


@pytest.mark.parametrize("edit,msg", [
    (lambda L: L[:-1], "not a tensor grid"),
    (lambda L: L + [L[1]], "duplicate"),
    (lambda L: [L[0].replace("phi", "phase")] + L[1:], "unknown column 'phase'"),
    (lambda L: L[:1] + [L[1].rsplit(",", 1)[0] + ",nan"] + L[2:], "NaN or inf"),
    (lambda L: L[:1] + [L[1].rsplit(",", 1)[0] + ",inf"] + L[2:], "NaN or inf"),
    (lambda L: [L[0].replace("gamma", "phi2")] + L[1:], "unknown column"),
    (lambda L: L[:1] + [L[1] + ",3"] + L[2:], "has 4 values"),
    (lambda L: [L[0].replace("gamma,", "")] + [",".join(r.split(",")[::2]) for r in L[1:]], "missing column 'gamma'"),
])
def test_bad_tables_rejected(tmp_path, edit, msg):
    y, g = np.linspace(0, 1, 3), np.linspace(0, 2, 4)
    t = write_table(tmp_path / "t.csv", y, g, {"phi": np.full((3, 4), 0.3)}, shuffle=False)
    lines = t.read_text().splitlines()
    t.write_text("\n".join(edit(lines)) + "\n")
    with pytest.raises(ProfilesError, match=msg) as exc:
        Profiles.from_table(t)
    assert "\n" not in str(exc.value)


def test_xdmf_export(tmp_path):
    import meshio

    p = small_profiles()
    path = p.to_xdmf(tmp_path / "p.xdmf")
    m = meshio.read(path)
    assert m.points.shape == (12, 3)
    np.testing.assert_allclose(m.point_data["all_phi"], p.field("phi").ravel())


def test_csv_round_trip_keeps_the_channel_data(tmp_path):
    """H_y, f_D, sigma_w, radii and the strain-dependent bulk velocity survive to_csv -> from_table
    (the phi-only route needs them); a malformed attributes line is a one-line error."""
    prof = manufactured_profiles("mono", ny=11, ng=7)
    prof.attrs.update(H_y=40.0, f_D=0.0288, sigma_w=0.576, bulk_velocity=np.linspace(1.06, 1.34, 7))
    back = Profiles.from_table(prof.to_csv(tmp_path / "t.csv"))
    for key in ("H_y", "f_D", "sigma_w"):
        assert back.attrs[key] == prof.attrs[key]
    np.testing.assert_array_equal(back.attrs["bulk_velocity"], prof.attrs["bulk_velocity"])
    assert Profiles.from_table(tmp_path / "t.csv", attrs={"H_y": 20.0}).attrs["H_y"] == 20.0  # flags win
    bare = Profiles(prof.y, prof.gamma, prof.fields, {})           # no attribute columns: the older comment line
    text = bare.to_csv(tmp_path / "bare.csv").read_text()
    for line, msg in (('# suspflow-attrs: {"H_y": "wide"}', "not a number"),
                      ('# suspflow-attrs: {"colour": 1}', "allowed: H_y"),
                      ("# suspflow-attrs: [1, 2]", "not a JSON object"),
                      ('# suspflow-attrs: {"bulk_velocity": [1, 2]}', "2 values for 7 strains")):
        (tmp_path / "b.csv").write_text(line + "\n" + text)
        with pytest.raises(ProfilesError, match=msg) as exc:
            Profiles.from_table(tmp_path / "b.csv")
        assert "\n" not in str(exc.value)
