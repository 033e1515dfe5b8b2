"""The files suspflow writes, opened by the clients their users have: MDAnalysis for the H5MD
trajectory (the line the module docstring of particles.trajectory.h5md documents), pandas for the CSV
export (``read_csv(path)``, no options), and the CSV back through ``suspflow import``."""

from __future__ import annotations

import re

import numpy as np
import pytest
from app_cli import run_cli, snapshot

from continuum.manufactured import manufactured_profiles
from continuum.profiles import Profiles
from particles.trajectory import h5md


def _trajectory(path, n=5, frames=4, seed=3):
    """A trajectory written by suspflow's writer; returns what it wrote."""
    rng = np.random.default_rng(seed)
    lengths = np.array([8.0, 10.0, 6.0])
    w = h5md.TrajectoryWriter(path, np.ones(n), np.zeros(n, int), lengths, True, {"config": {"dt": 1e-3}})
    wrote = []
    for k in range(frames):
        pos = rng.random((n, 3)) * lengths
        vel = rng.normal(size=(n, 3))
        w.write(10 * k, 0.01 * k, pos, np.zeros((n, 3), int), vel, np.zeros((n, 3, 3)), np.zeros((n, 3, 3)),
                0.5 * k, 1.0)
        wrote.append((0.01 * k, pos, vel))
    w.close()
    return lengths, wrote


def _documented_line():
    lines = [ln.strip() for ln in h5md.__doc__.splitlines() if ln.strip().startswith("u = mda.Universe(")]
    assert len(lines) == 1, "particles.trajectory.h5md documents one MDAnalysis line"
    return lines[0]


def test_mdanalysis_opens_the_trajectory_with_the_documented_line(tmp_path):
    mda = pytest.importorskip("MDAnalysis")
    import h5py

    path = str(tmp_path / "trajectory.h5")
    lengths, wrote = _trajectory(path)
    scope = {"mda": mda, "h5py": h5py, "path": path}
    exec(_documented_line(), scope)
    for u in (scope["u"], h5md.mdanalysis_universe(path)):
        assert u.atoms.n_atoms == 5 and u.trajectory.n_frames == len(wrote)
        for ts, (time, pos, vel) in zip(u.trajectory, wrote):
            np.testing.assert_allclose(ts.positions, pos, rtol=1e-6)      # MDAnalysis keeps float32
            np.testing.assert_allclose(ts.velocities, vel, rtol=1e-6)
            np.testing.assert_allclose(ts.dimensions[:3], lengths)
            assert ts.time == pytest.approx(time)


def _profiles():
    prof = manufactured_profiles("mono", ny=6, ng=5)
    prof.attrs.update(H_y=40.0, f_D=0.0288, sigma_w=0.576, bulk_velocity=list(np.linspace(1.06, 1.34, 5)))
    return prof


def test_the_csv_export_opens_in_pandas_and_comes_back_through_import(tmp_path, capsys):
    pd = pytest.importorskip("pandas")
    prof = _profiles()
    prof.save(tmp_path / "p.h5")
    code, out, err = run_cli(["export", tmp_path / "p.h5", "-o", tmp_path / "p.csv"], capsys)
    assert code == 0, err
    df = pd.read_csv(tmp_path / "p.csv")
    assert list(df.columns) == ["species", "y", "gamma", "phi", "flux", "sigma22", "H_y", "f_D", "sigma_w",
                                "radius_large", "bulk_velocity"]
    assert len(df) == 6 * 5 and (df["species"] == "all").all()
    row = df[(df["y"] == prof.y[2]) & (df["gamma"] == prof.gamma[3])].iloc[0]
    assert row["phi"] == prof.field("phi")[2, 3] and row["sigma22"] == prof.field("sigma22")[2, 3]
    assert row["H_y"] == 40.0 and row["bulk_velocity"] == prof.attrs["bulk_velocity"][3]
    code, out, err = run_cli(["import", tmp_path / "p.csv", "-o", tmp_path / "q.h5"], capsys)
    assert code == 0, err
    back = Profiles.load(tmp_path / "q.h5")
    for key in ("H_y", "f_D", "sigma_w", "radius_large"):
        assert back.attrs[key] == prof.attrs[key]
    np.testing.assert_array_equal(back.attrs["bulk_velocity"], prof.attrs["bulk_velocity"])
    for name in ("phi", "flux", "sigma22"):
        np.testing.assert_array_equal(back.field(name), prof.field(name))


def test_a_bidisperse_csv_opens_in_pandas(tmp_path):
    pd = pytest.importorskip("pandas")
    prof = manufactured_profiles("coupled", ny=5, ng=4)
    df = pd.read_csv(prof.to_csv(tmp_path / "b.csv"))
    assert set(df["species"]) == set(prof.species) and len(df) == len(prof.species) * 5 * 4
    back = Profiles.from_table(tmp_path / "b.csv")
    for sp in prof.species:
        assert set(back.fields[sp]) == set(prof.fields[sp])


GRID = "0,0,0.4\n1,0,0.4\n0,1,0.4\n1,1,0.4\n"


@pytest.mark.parametrize("text,needle", [
    ("y,gamma,phi\n0,-1,0.4\n1,-1,0.4\n0,1,0.4\n1,1,0.4\n", "gamma = -1 (species all); allowed: accumulated strains"),
    ("y,gamma\n0,0\n1,0\n0,1\n1,1\n", "no field column (only y, gamma); allowed: y, gamma and at least one of phi"),
    ("y,gamma,phi\n0,0,0.4\n2e6,0,0.4\n0,1,0.4\n2e6,1,0.4\n", "leaves every channel; allowed: y in [0, H_y]"),
    ("y,gamma,phi\n-3,0,0.4\n1,0,0.4\n-3,1,0.4\n1,1,0.4\n", "y from -3 to 1"),
    ("# suspflow-attrs: " + "[" * 100000 + "]" * 100000 + "\ny,gamma,phi\n" + GRID, "is not a JSON object; allowed"),
    ('# suspflow-attrs: {"H_y": ' + "[" * 1000 + "1" + "]" * 1000 + "}\ny,gamma,phi\n" + GRID, "not a JSON object"),
    ('# suspflow-attrs: {"H_y": ' + "[" * 50 + "1" + "]" * 50 + "}\ny,gamma,phi\n" + GRID, "H_y is not a finite number"),
    ("y,gamma,phi,H_y\n0,0,0.4,40\n1,0,0.4,40\n0,1,0.4,40\n1,1,0.4,20\n", "column 'H_y' is not the same in every row"),
    ("y,gamma,phi,bulk_velocity\n0,0,0.4,1\n1,0,0.4,2\n0,1,0.4,1\n1,1,0.4,1\n",
     "column 'bulk_velocity' differs between rows of strain 0"),
], ids=["negative_strain", "grid_only", "y_past_every_channel", "negative_y", "nested_deep", "nested_1000",
        "nested_50", "H_y_varies", "bulk_velocity_varies"])
def test_import_refuses_bad_tables_in_one_line(tmp_path, capsys, text, needle):
    (tmp_path / "t.csv").write_text(text)
    before = snapshot(tmp_path)
    code, out, err = run_cli(["import", tmp_path / "t.csv", "-o", tmp_path / "o.h5"], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("suspflow: error: "), err
    assert needle in err, err
    assert snapshot(tmp_path) == before


def test_the_export_help_says_how_the_csv_keeps_the_attributes(capsys):
    with pytest.raises(SystemExit):
        run_cli(["export", "-h"], capsys)
    text = re.sub(r"\s+", " ", capsys.readouterr().out)
    assert "pandas.read_csv" in text and "suspflow import" in text and "bulk_velocity" in text
