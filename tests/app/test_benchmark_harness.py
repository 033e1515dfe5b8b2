"""The benchmark harness (issue 31, "a benchmark suite with a runner"): each study writes its ratios as
JSON beside its Markdown (benchmarks/harness.record), and ``run.py --check NAME`` fails (exit 1, the
ratio named) when a ratio fell by more than the margin, as on a deliberately slowed kernel."""

import ast
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "benchmarks"
RATIO = "loop: reference time / kernel time"

# A synthetic study: the kernel under test and a reference doing the same work, timed interleaved,
# best of 9; TOY_SLOW (this test's own variable) makes the kernel that many times slower.
TOY = textwrap.dedent(f"""
    import os, sys, time
    sys.path.insert(0, {str(BENCH)!r})
    from harness import record
    from machine import results_dir

    RESULTS = results_dir()

    def work(n):
        s = 0
        for i in range(n):
            s += i * i
        return s

    def kernel(n):
        for _ in range(int(os.environ.get("TOY_SLOW", "1"))):
            work(n)

    best = {{"kernel": 1e9, "reference": 1e9}}
    for _ in range(9):
        for label, fn in (("kernel", kernel), ("reference", work)):
            t = time.perf_counter()
            fn(20000)
            best[label] = min(best[label], time.perf_counter() - t)
    record("toy", ratios={{{RATIO!r}: best["reference"] / best["kernel"]}}, values=best,
           markdown="# toy\\n", results=RESULTS)
""")


def _harness():
    sys.path.insert(0, str(BENCH))
    try:
        import harness
    finally:
        sys.path.remove(str(BENCH))
    return harness


@pytest.fixture
def toy(tmp_path, monkeypatch):
    scripts, records = tmp_path / "scripts", tmp_path / "records"
    scripts.mkdir()
    (scripts / "bench_toy.py").write_text(TOY)
    monkeypatch.delenv("TOY_SLOW", raising=False)
    h = _harness()
    assert h.run_study("toy", [], records, scripts=scripts) is not None  # the committed record, unslowed
    return h, scripts, records


def test_record_writes_json_beside_the_markdown(toy):
    h, scripts, records = toy
    got = json.loads((records / "toy.json").read_text())
    assert (records / "toy.md").read_text() == "# toy\n" and got["markdown"] == "toy.md"
    assert got["study"] == "toy" and got["args"] == [] and got["command"] == "python benchmarks/bench_toy.py"
    assert "core CPU" in got["machine"] and got["date"].endswith("UTC")
    assert set(got["ratios"]) == {RATIO} and 0.3 < got["ratios"][RATIO] < 3
    assert set(got["values"]) == {"kernel", "reference"}


def test_check_passes_unslowed_and_fails_on_a_slowed_kernel(toy, monkeypatch, capsys):
    h, scripts, records = toy
    assert h.check(["toy"], records=records, scripts=scripts, repeat=2) == 0
    out = capsys.readouterr().out
    assert f"| {RATIO} |" in out and "| ok |" in out and "toy: ok" in out

    monkeypatch.setenv("TOY_SLOW", "4")  # the kernel 4x slower: the ratio falls by about 75 %
    assert h.check(["toy"], records=records, scripts=scripts) == 1
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith(f"| {RATIO} |"))
    assert row.endswith("| REGRESSED |") and "toy: REGRESSED" in out
    change = int(row.split("|")[4].strip().rstrip("%"))
    assert -98 < change < -50  # about -75 %; a loaded machine (load 10 on 2 cores) moved it to -94 %


def test_compare_margin_missing_and_new_ratios():
    h = _harness()
    rec = {"ratios": {"a": 2.0, "b": 1.0, "c": 3.0}}
    rows, bad = h.compare(rec, [{"ratios": {"a": 1.6, "b": 0.7, "d": 5.0}}, {"ratios": {"a": 1.4, "b": 0.74}}])
    status = {r[0]: r[4] for r in rows}
    assert status == {"a": "ok", "b": "REGRESSED", "c": "MISSING", "d": "new"} and bad  # a: 1.6 >= 0.75 x 2
    rows, bad = h.compare(rec, [{"ratios": {"a": 2.0, "b": 1.0}}], same_args=False)
    assert {r[0]: r[4] for r in rows}["c"] == "not measured" and not bad
    rows, bad = h.compare({"ratios": {"a": 1.0}}, [{"ratios": {"a": float("nan")}}])
    assert rows[0][4] == "REGRESSED" and bad


@pytest.mark.parametrize("argv, message", [
    (["--check"], "--check needs the NAME of at least one study"),
    (["--check", "newton", "--margin", "2"], "--margin must lie in (0, 1), not 2"),
    (["--check", "newton", "--repeat", "x"], "--repeat needs a whole number"),
    (["newton", "--margin", "0.1"], "--margin and --repeat go with --check"),
    (["--check", "--record", "newton"], "--check and --record exclude each other"),
    (["--check", "nosuch"], "unknown benchmark 'nosuch'; allowed: "),
    (["--bogus"], "unknown option '--bogus'"),
    (["--smallest", "--check", "newton"], "--smallest goes with neither --check, --record nor -- ARGS"),
    (["--smallest", "newton", "--", "--sizes", "300"], "--smallest goes with neither"),
])
def test_run_py_bad_arguments_are_one_line(argv, message):
    got = subprocess.run([sys.executable, str(BENCH / "run.py"), *argv], capture_output=True, text=True, timeout=60)
    assert got.returncode == 2 and got.stdout == ""
    lines = got.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("benchmarks/run.py: error: ") and message in lines[0]


def test_check_without_a_record_says_how_to_make_one(tmp_path, capsys):
    h = _harness()
    assert h.check(["toy"], records=tmp_path) == 2
    err = capsys.readouterr().err
    assert f"no record {tmp_path / 'toy.json'}" in err and "run.py --record toy" in err


def _flags(tree):
    """The option strings of a script's add_argument calls."""
    return {a.value for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "attr", "") == "add_argument"
            for a in n.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}


STUDIES = sorted(p.stem[len("bench_"):] for p in BENCH.glob("bench_*.py"))
# the studies whose records carry speed ratios, so that `run.py --check NAME` compares something
WITH_RATIOS = {"backends", "ensemble_overhead", "fcm_core", "fcm_dynamics", "gnn_output_solver", "lubrication", "lubrication_device",
               "newton", "recovery_fe", "sbm"}


@pytest.mark.parametrize("name", STUDIES)
def test_every_study_runs_through_the_harness(name):
    """Each bench_NAME.py, read without running it: it parses its flags with harness.parser, records
    through harness.record (no writer of its own), is a script with main(argv), and declares its smallest
    arguments (SMALLEST, what `run.py --smallest NAME` passes) with flags it defines and inputs that exist."""
    h = _harness()
    script = BENCH / f"bench_{name}.py"
    tree = ast.parse(script.read_text())
    imported = {a.name for n in tree.body if isinstance(n, ast.ImportFrom) and n.module == "harness" for a in n.names}
    assert {"parser", "record"} <= imported, name
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") in ("record", "parser")]
    assert {c.func.id for c in calls} == {"record", "parser"}, name
    for c in calls:
        if c.func.id == "record":
            study = next((k.value.value for k in c.keywords if k.arg == "study"), None)
            first = c.args[0]
            assert study == name or (isinstance(first, ast.Constant) and first.value == name), name
    assert ".write_text(" not in script.read_text(), name
    main = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main")
    assert [a.arg for a in main.args.args] == ["argv"], name
    assert any(isinstance(n, ast.If) and "__main__" in ast.unparse(n.test) for n in tree.body), name
    small = h.smallest(name)
    assert isinstance(small, list) and small, name
    defined = _flags(tree)
    assert {a for a in small if a.startswith("--")} <= defined, (name, small, sorted(defined))
    for a in small:
        if "/" in a and not a.startswith("out/"):
            assert (ROOT / a).exists(), (name, a)


def test_committed_records_name_their_study_and_its_flags():
    """Every harness record in benchmarks/results/ names a study, arguments that study defines, and its
    Markdown beside it; the studies with speed ratios are the ones `run.py --check` can check."""
    h = _harness()
    with_ratios = set()
    for path in sorted((BENCH / "results").glob("*.json")):
        got = json.loads(path.read_text())
        if not (isinstance(got, dict) and "schema" in got):
            continue  # another tool's data (truth_study.json)
        name = got["study"]
        assert name in STUDIES, path.name
        assert got.get("record", name) == path.stem, path.name
        flags = _flags(ast.parse((BENCH / f"bench_{name}.py").read_text()))
        assert {a for a in got["args"] if a.startswith("--")} <= flags, (path.name, got["args"])
        assert got["command"] == h.command(name, got["args"]), path.name
        assert (BENCH / "results" / got["markdown"]).is_file(), path.name
        assert got["machine"] and got["date"], path.name
        if got["ratios"]:
            with_ratios.add(name)
            assert all(v > 0 for v in got["ratios"].values()), path.name
    assert with_ratios == WITH_RATIOS
    assert [p.name for p, _ in h.records_of("backends")] == ["backends_cpu.json"]


def test_check_fails_on_a_regressed_ratio_of_a_converted_study(tmp_path, capsys):
    """bench_lubrication_device.py (converted to harness.record) rerun by --check against a fake record
    whose ratio is 1000 times what this machine measures: exit 1, that ratio REGRESSED; the same record at
    a thousandth of it passes (the rerun measured the ratio, about 0.1-10, and compared it)."""
    h = _harness()
    ratio = "N = 300, torch (cpu): host build time / device build time"
    fake = {"schema": 1, "study": "lubrication_device", "command": "", "args": h.smallest("lubrication_device"),
            "date": "2026-12-24 00:00 UTC", "machine": "fake", "ratios": {ratio: 1000.0}, "values": {}}
    (tmp_path / "lubrication_device.json").write_text(json.dumps(fake))
    assert h.check(["lubrication_device"], records=tmp_path) == 1
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith(f"| {ratio} |"))
    assert row.endswith("| REGRESSED |") and "lubrication_device: REGRESSED" in out
    now = float(row.split("|")[3])
    assert 0.01 < now < 100
    fake["ratios"] = {ratio: now / 1000}
    (tmp_path / "lubrication_device.json").write_text(json.dumps(fake))
    rows, bad = h.compare(fake, [{"ratios": {ratio: now}}])
    assert rows[0][4] == "ok" and not bad


# A launcher that replaces a real kernel before the study imports it: continuum.derivatives.derivative_fe
# (the Eq. 11 FE smoothing) made 4x slower by repeating it; the study is bench_recovery_fe.py --quick.
SLOW_FE = textwrap.dedent(f"""
    import runpy, sys
    sys.path[:0] = [{str(ROOT)!r}, {str(BENCH)!r}]
    import continuum.derivatives as d
    fast = d.derivative_fe
    def slowed(*a, **k):
        for _ in range(3):
            fast(*a, **k)
        return fast(*a, **k)
    d.derivative_fe = slowed
    sys.argv = sys.argv[1:]
    runpy.run_path(sys.argv[0], run_name="__main__")
""")


@pytest.mark.slow
def test_check_fails_on_a_slowed_real_kernel(tmp_path, capsys):
    """bench_recovery_fe --quick recorded, then checked with derivative_fe slowed: its ratio regresses."""
    h = _harness()
    launcher = tmp_path / "slow_fe.py"
    launcher.write_text(SLOW_FE)
    records = tmp_path / "records"
    assert h.run_study("recovery_fe", ["--quick"], records) is not None
    ratio = "Eq. 11 derivative: polyfit time / FE smoothing time"
    assert ratio in json.loads((records / "recovery_fe.json").read_text())["ratios"]
    assert h.check(["recovery_fe"], records=records, python=[sys.executable, str(launcher)]) == 1
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith(f"| {ratio} |"))
    assert row.endswith("| REGRESSED |")


def test_lubrication_times_a_cold_coupled_solve(tmp_path, monkeypatch):
    """bench_lubrication's best-of-two solve: each repeat on a fresh mobility, so that the second is not
    started from the first's answer (lubrication_velocity_start) and converged at 0 GMRES iterations (the
    plain GMRES at the dynamics setting, N = 95, takes 19 on a cold start, as in lubrication.md)."""
    monkeypatch.setenv("SUSPFLOW_BENCH_OUT", str(tmp_path))
    monkeypatch.syspath_prepend(str(BENCH))
    import importlib

    B = importlib.import_module("bench_lubrication")
    import numpy as np

    box, radii, pos = B.scene(40)
    forces = np.random.default_rng(0).normal(size=(len(radii), 3))
    res, seconds = B.solve(box, radii, pos, forces, 1e-2, 1e-2, preconditioned=False, repeat=2)
    assert res.lubrication_iterations > 0 and seconds > 0
