"""Documented commands leave the source tree as it was (issue 30, "Documented commands that rewrite
committed files"): ``python -m particles.near_field.lubrication --make-table`` writes to the cache directory
unless ``-o`` names a file (the committed table only when named), and the benchmarks write to
out/benchmarks/ (ignored by git) unless ``--record`` asks for benchmarks/results/."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from particles.near_field import lubrication

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "benchmarks"


def tree_state():
    """Hashes of the committed tables and records, and git's view of the tree (when git is there)."""
    files = sorted((ROOT / "particles" / "data").glob("*")) + sorted((BENCH / "results").glob("*"))
    state = {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.is_file()}
    try:
        state["git"] = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT,
                                      capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pass
    return state


@pytest.fixture
def cheap_tables(monkeypatch, tmp_path):
    """The table command with the committed numbers instead of the FCM solves (seconds, not minutes),
    and its cache directory in tmp_path."""
    t = dict(np.load(lubrication.TABLE))
    monkeypatch.setattr(lubrication, "fcm_table_data",
                        lambda gaps, lam=1.0, dx=1 / 3: {k: t[k] for k in t if k.endswith("_fcm")})
    monkeypatch.setattr(lubrication, "exact_table_data",
                        lambda gaps, lam=1.0: {k: t[k] for k in t if k.endswith("_exact")})
    monkeypatch.setenv(lubrication.CACHE_ENV, str(tmp_path / "cache"))
    return tmp_path


def test_make_table_writes_the_cache_not_the_committed_table(cheap_tables, capsys):
    before = tree_state()
    assert lubrication.main(["--make-table"]) == 0
    out = capsys.readouterr().out
    made = cheap_tables / "cache" / lubrication.TABLE.name
    assert f"wrote {made}" in out and made.is_file()
    assert tree_state() == before
    # -o names the file: written there (whole), nothing else
    assert lubrication.main(["--make-table", "-o", str(cheap_tables / "mine.npz")]) == 0
    assert np.load(cheap_tables / "mine.npz")["version"] == lubrication.TABLE_VERSION
    assert not list(cheap_tables.glob(".*.tmp"))
    assert tree_state() == before


@pytest.mark.parametrize("argv, says", [
    (["-o", "table.txt"], "-o table.txt: allowed: a file name ending in .npz"),
    (["-o", "no/such/folder/t.npz"], "the folder no/such/folder does not exist"),
    (["-o", "t.npz", "--cache"], "with --cache: allowed: one of the two"),
    (["--lam", "2"], "allowed 0 < lam <= 1"),
])
def test_make_table_refusals_are_one_line_and_write_nothing(cheap_tables, capsys, argv, says, monkeypatch):
    monkeypatch.chdir(cheap_tables)
    before = sorted(p.name for p in cheap_tables.rglob("*"))
    assert lubrication.main(["--make-table", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("python -m particles.near_field.lubrication: error: ") and says in err
    assert sorted(p.name for p in cheap_tables.rglob("*")) == before


@pytest.mark.slow
def test_the_real_table_command_leaves_the_tree_unchanged(tmp_path):
    """The command as documented, in a fresh interpreter (the FCM solves: tens of seconds)."""
    before = tree_state()
    env = dict(os.environ, **{lubrication.CACHE_ENV: str(tmp_path)})
    run = subprocess.run([sys.executable, "-m", "particles.near_field.lubrication", "--make-table"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / lubrication.TABLE.name).is_file()
    assert tree_state() == before


def _machine():
    sys.path.insert(0, str(BENCH))
    try:
        import machine
    finally:
        sys.path.remove(str(BENCH))
    return machine


def test_benchmarks_write_outside_the_tree_unless_recording(tmp_path):
    m = _machine()
    argv = ["bench_newton.py", "--quick"]
    out = m.results_dir(argv, env={})
    assert out == ROOT / "out" / "benchmarks" and argv == ["bench_newton.py", "--quick"]
    rel = out.relative_to(ROOT)
    try:
        ignored = subprocess.run(["git", "check-ignore", "-q", str(rel / "x.md")], cwd=ROOT).returncode == 0
    except OSError:
        ignored = True
    assert ignored, f"{rel} is not ignored by git"
    argv = ["bench_newton.py", "--record", "--quick"]
    assert m.results_dir(argv, env={}) == BENCH / "results" and argv == ["bench_newton.py", "--quick"]
    assert m.results_dir([], env={m.RECORD_ENV: "1"}) == BENCH / "results"
    assert m.results_dir([], env={m.OUT_ENV: str(tmp_path / "o")}) == tmp_path / "o"


def test_every_benchmark_takes_its_folder_from_the_one_helper():
    """No script names benchmarks/results itself: all go through machine.results_dir."""
    for script in sorted(BENCH.glob("bench_*.py")):
        text = script.read_text()
        assert "results_dir()" in text, script.name
        assert '/ "results"' not in text, script.name


def test_a_benchmark_script_writes_to_out(tmp_path):
    """A cheap entry point's output path, end to end: bench_newton's RESULTS under the default and --record."""
    code = ("import sys; sys.argv = ['bench_newton.py'] + sys.argv[1:]; sys.path.insert(0, 'benchmarks'); "
            "import runpy; g = runpy.run_path('benchmarks/bench_newton.py', run_name='not_main'); print(g['RESULTS'])")
    before = tree_state()
    env = {k: v for k, v in os.environ.items() if k not in ("SUSPFLOW_BENCH_RECORD", "SUSPFLOW_BENCH_OUT")}
    got = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert got.returncode == 0, got.stderr
    assert Path(got.stdout.split()[-1]) == ROOT / "out" / "benchmarks"
    got = subprocess.run([sys.executable, "-c", code, "--record"], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert Path(got.stdout.split()[-1]) == BENCH / "results"
    assert tree_state() == before
