"""Files that lie (issue 32): model archives that inflate to far more than they hold, lubrication
table caches that are not tables, scenes built to exhaust the parser, and inputs that contradict
each other. Each is refused in one line, exit 2, inputs byte-identical, nothing written, within 60 s
and bounded memory (``expect_refused`` of the bad-input catalogue)."""

from __future__ import annotations

import resource
import struct
import zipfile
import zlib

import numpy as np
import pytest
import torch
from app_cli import run_cli
from test_bad_input_catalogue import GIB, expect_refused

from continuum.manufactured import manufactured_profiles

SYSTEM = "[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n"


# ------------------------------------------------------------------------------ zip bombs
def _zip(entries, dst):
    """Write a zip archive by hand: ``entries`` are (name, crc, declared size, method, payload chunks);
    the chunks are written one by one, so a huge stream costs no memory (sizes past 4 GiB in a ZIP64
    extra field)."""
    central = []
    with open(dst, "wb") as out:
        for name, crc, size, method, chunks in entries:
            off, raw = out.tell(), name.encode()
            big = size >= 1 << 32
            out.write(b"\0" * (30 + len(raw) + (20 if big else 0)))
            n = sum(out.write(c) for c in chunks)
            end = out.tell()
            extra = struct.pack("<HHQQ", 1, 16, size, n) if big else b""
            s32, n32, version = (0xFFFFFFFF, 0xFFFFFFFF, 45) if big else (size, n, 20)
            out.seek(off)
            out.write(struct.pack("<4sHHHHHIIIHH", b"PK\x03\x04", version, 0, method, 0, 0x21, crc, n32, s32,
                                  len(raw), len(extra)) + raw + extra)
            out.seek(end)
            central.append(struct.pack("<4sHHHHHHIIIHHHHHII", b"PK\x01\x02", version, version, 0, method, 0, 0x21,
                                       crc, n32, s32, len(raw), len(extra), 0, 0, 0, 0, off) + raw + extra)
        cd = out.tell()
        for c in central:
            out.write(c)
        out.write(struct.pack("<4sHHHHIIH", b"PK\x05\x06", 0, 0, len(central), len(central), out.tell() - cd, cd, 0))


def _zeros_stream(mib):
    """A raw deflate stream of ``mib`` MiB of zeros: one full-flush block of 1 MiB (about 1 KiB) repeated."""
    block = zlib.compressobj(9, zlib.DEFLATED, -15)
    one = block.compress(bytes(1 << 20)) + block.flush(zlib.Z_FULL_FLUSH)
    yield from (one for _ in range(mib))
    yield zlib.compressobj(9, zlib.DEFLATED, -15).flush()


def _zeros_crc(mib):
    z, crc = bytes(1 << 24), 0
    for _ in range(mib // 16):
        crc = zlib.crc32(z, crc)
    return crc


BOMB_MIB = 4352  # 4.25 GiB inflated, 4.4 MB on disk


@pytest.fixture(scope="module")
def bomb_crc():
    return _zeros_crc(BOMB_MIB)


def bomb_of(src, dst, crc, mib=BOMB_MIB, declared=None):
    """``src`` (a torch.save archive) with its first tensor record replaced by ``mib`` MiB of deflated zeros
    (declared as ``declared`` bytes; default the true size)."""
    with zipfile.ZipFile(src) as zf:
        entries = []
        for info in zf.infolist():
            if info.filename.endswith("/data/0"):
                entries.append((info.filename, crc, (mib << 20) if declared is None else declared,
                                zipfile.ZIP_DEFLATED, _zeros_stream(mib)))
            else:
                data = zf.read(info)
                entries.append((info.filename, zlib.crc32(data), len(data), zipfile.ZIP_STORED, [data]))
    _zip(entries, dst)
    return dst


@pytest.fixture
def mor_files(tmp_path):
    from inverse.mor import FORMAT, VERSION

    manufactured_profiles("mono", ny=21, ng=9).save(tmp_path / "data.h5")
    torch.save(dict(format=FORMAT, version=VERSION, settings={}, species=["all"], sigma_w=1.0, scaling={},
                    state={"h.inp.weight": torch.zeros(4, 3)}), tmp_path / "plain.pt")
    return tmp_path


def test_a_mor_zip_bomb_is_refused_before_inflating(mor_files, capsys, bomb_crc):
    bomb = bomb_of(mor_files / "plain.pt", mor_files / "bomb.pt", bomb_crc)
    assert bomb.stat().st_size < 8 << 20
    (mor_files / "plain.pt").unlink()
    err = expect_refused(["predict", bomb, mor_files / "data.h5", "-o", mor_files / "p.h5"], capsys, mor_files,
                         "would inflate to 4.25 GiB from 4.")
    assert str(bomb) in err and "zip bomb" in err and "allowed: a model file as suspflow writes it" in err


def test_a_model_entry_whose_stream_is_longer_than_declared_is_refused(mor_files, capsys, bomb_crc):
    bomb = bomb_of(mor_files / "plain.pt", mor_files / "liar.pt", 0, mib=2, declared=48)
    expect_refused(["predict", bomb, mor_files / "data.h5", "-o", mor_files / "p.h5"], capsys, mor_files,
                   "archive entry 'plain/data/0' cannot be inflated (Bad CRC-32")


def test_archive_limits(mor_files, tmp_path):
    """The cap on the inflated total, entries past the end of the file, and streams that inflate to
    another size than declared: each a reason naming the entry."""
    from inverse.archive import archive_problem

    plain = mor_files / "plain.pt"
    assert archive_problem(plain) is None
    assert "inflate to" in archive_problem(plain, max_inflated=100) and "in all" in archive_problem(plain, 100)
    cut = tmp_path / "cut.pt"
    raw = plain.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    assert "not a zip archive" in archive_problem(cut)
    # a compressed entry whose stream holds 1 MiB but declares 1 MiB + 1 byte
    short = bomb_of(plain, tmp_path / "short.pt", _zeros_crc(16), mib=1, declared=(1 << 20) + 1)
    assert "'plain/data/0' cannot be inflated" in archive_problem(short) or "inflates to" in archive_problem(short)


def test_a_gnn_zip_bomb_is_one_line_before_inflating(tmp_path, bomb_crc):
    from inverse.gnn import FORMAT, GNNResult

    torch.save(dict(format=FORMAT, networks=[{"state": {"w": torch.zeros(3)}}]), tmp_path / "g.pt")
    bomb = bomb_of(tmp_path / "g.pt", tmp_path / "bomb.gnn.pt", bomb_crc)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    with pytest.raises(ValueError) as exc:
        GNNResult.load(bomb)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - rss0 < GIB
    msg = str(exc.value)
    assert "\n" not in msg and str(bomb) in msg and "would inflate to 4.25 GiB" in msg


# ------------------------------------------------------------------------------ scenes built to exhaust the parser
def _scene(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("body,needle", [
    ("[sbm]\nstrains = " + "[" * 5000 + "]" * 5000 + "\n", "line 6: [sbm] strains: arrays or inline tables nested "
                                                            "more than 16 deep; allowed: values nested at most 16"),
    ("[sbm]\nxi = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n", "line 6: [sbm] xi: arrays or inline tables nested"),
    ("[sbm]\nplot_strains = [\n" + "[\n" * 3000 + "]\n" * 3000 + "]\n", "line 22: [sbm] plot_strains: arrays"),
], ids=["arrays", "inline-tables", "multiline"])
def test_deeply_nested_values_are_one_line(tmp_path, capsys, body, needle):
    scene = _scene(tmp_path, SYSTEM + body)
    expect_refused(["run", scene, "-o", tmp_path / "out"], capsys, tmp_path, needle)


def test_brackets_inside_strings_and_comments_are_not_nesting(tmp_path, capsys):
    scene = _scene(tmp_path, SYSTEM + "# [[[[[[[[[[[[[[[[[[[[[[[[[[\n[data]\n[flux]\nmodel = '" + "[" * 40 + "'\n"
                   "prior = \"\"\"{{{{{{{{{{{{{{{{{{{{{{{{{\n[[[[[[[[[[[[[[[[[[[[[[[[\"\"\"\n")
    err = expect_refused(["check", scene], capsys, tmp_path, "[flux] model = \"[[[[")
    assert "nested" not in err


def test_a_huge_scene_file_is_refused_by_its_size(tmp_path, capsys):
    scene = _scene(tmp_path, SYSTEM + "[sbm]\nstrains = [" + "1.0, " * 900_000 + "]\n")
    expect_refused(["forward", scene, "-o", tmp_path / "o.h5"], capsys, tmp_path,
                   "a scene file of 4500065 bytes (4.29 MiB); allowed: a scene of at most 4 MiB (4194304 bytes)")


def test_a_long_strains_list_is_refused_before_forward_runs(tmp_path, capsys):
    strains = ", ".join(f"{0.001 * i:g}" for i in range(150_000))
    scene = _scene(tmp_path, SYSTEM + f"[sbm]\nny_out = 2\nn_y = 8\nstrains = [{strains}]\n")
    err = expect_refused(["forward", scene, "-o", tmp_path / "o.h5"], capsys, tmp_path,
                         "(150000 entries): allowed a list of numbers, at most 100001 of them (this one has 150000)")
    assert "[sbm] strains = [0, 0.001, 0.002" in err and len(err) < 300


@pytest.mark.parametrize("body,needle", [
    ("[sbm]\n" + "k" * 100_000 + " = 1\n", "[sbm] a key name of 100000 characters (kkkkkkkkkkkkkkkkkkkkkkkk... "
                                           "(100000 characters)); allowed: names of at most 64 characters"),
    ("[sbm]\n[" + "s" * 100_000 + "]\n", "a section name of 100000 characters"),
    ("[data]\n[flux]\nmodel = '" + "p" * 100_000 + "'\n", "[flux] model = \"ppppp"),
    ("[sbm]\nclosure = '" + "c" * 100_000 + "'\n", "(100000 characters): allowed one of \"morris-boulay\", \"boyer\""),
    ("[sbm]\nstrain = '" + "c" * 100_000 + "'\n", "(100000 characters): allowed a number > 0"),
    ("[sbm]\nn_y = " + "1" * 5000 + "\n", "value has 5000 digits; allowed: numbers of at most 4300 digits"),
], ids=["key", "section", "string", "choice", "number", "digits"])
def test_long_names_and_values_are_named_in_a_short_line(tmp_path, capsys, body, needle):
    scene = _scene(tmp_path, SYSTEM + body)
    err = expect_refused(["check", scene], capsys, tmp_path, needle)
    assert len(err) < 400, err


def test_a_long_string_names_its_limit(tmp_path, capsys):
    scene = _scene(tmp_path, SYSTEM + "[data]\n[flux]\nmodel = '" + "p" * 5000 + "'\n")
    expect_refused(["check", scene], capsys, tmp_path,
                   "allowed a string of at most 4096 characters (this one has 5000)")


@pytest.mark.parametrize("body,needle", [
    ("[sbm]\n[s\u00e9ction]\n", "line 6, column 3: '\u00e9' (U+00E9) in a section or key name; allowed: names of "
                                "ASCII letters, digits, '_' and '-'"),
    ("[sbm]\ncl\u00f6sure = 1\n", "line 6, column 3: '\u00f6' (U+00F6) in a section or key name"),
    ("[sbm]\n[\"s\u00e9ction\"]\n", "unknown section [s\u00e9ction]; allowed: [channel]"),
    ("[sbm]\n[\"a\\nb\\u202e\"]\n", "unknown section [a\\nb\\u202e]; allowed"),
], ids=["bare-section", "bare-key", "quoted-section", "control-characters"])
def test_non_ascii_names_are_named(tmp_path, capsys, body, needle):
    scene = _scene(tmp_path, SYSTEM + body)
    expect_refused(["check", scene], capsys, tmp_path, needle)


# ------------------------------------------------------------------------------ lubrication table caches
BI_FCM = ("[channel]\nH_y = 8.0\nL_x = 8.0\nL_z = 8.0\n[suspension]\nkind = 'bidisperse'\nphi_B = 0.3\nlambda = 0.5\n"
          "beta = 0.5\n[particles]\nstrain = 0.01\noutput_every = 0.01\ncheckpoint_every = 0.01\ninflation_steps = 2\n"
          "effects = ['walls', 'contact', 'lubrication']\n")


def _table_arrays():
    from particles.near_field.lubrication import TABLE

    with np.load(TABLE.parent / "lubrication_fcm_lam0.6000_dx0.3333.npz") as t:
        arrays = {k: t[k] for k in t.files}
    arrays["lam"] = np.array(0.5)
    return arrays


def _broken_tables():
    def without(name):
        return lambda a: a.pop(name)

    def setting(name, value):
        return lambda a: a.__setitem__(name, value)

    return {
        "missing": (without("pair_fcm"), "no array 'pair_fcm'"),
        "object": (setting("gaps", np.array([1.0, "x"], dtype=object)), "holds object arrays, which are not read"),
        "shape": (setting("pair_fcm", np.zeros((3, 5))), "pair_fcm has shape [3, 5] and type float64; allowed: "
                                                         "numbers of shape [3, 33]"),
        "nan": (setting("wall_exact", np.full(33, np.nan)), "wall_exact holds values that are not finite"),
        "text": (setting("radii", np.array(["a", "b"])), "radii has shape [2] and type <U1"),
        "gaps": (setting("gaps", np.linspace(1.0, 0.1, 33)), "gaps are not at least 4 increasing positive values"),
    }


def _write_table(cache, kind):
    from particles.near_field.lubrication import table_name

    path = cache / table_name(0.5, 1 / 3)
    cache.mkdir(exist_ok=True)
    if kind == "garbage":
        path.write_bytes(b"not a table\n" * 10)
    elif kind == "truncated":
        arrays = _table_arrays()
        np.savez(path, **arrays)
        path.write_bytes(path.read_bytes()[:5000])
    else:
        arrays = _table_arrays()
        _broken_tables()[kind][0](arrays)
        np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("kind,needle", [("garbage", "not an .npz archive"), ("truncated", "not an .npz archive"),
                                         ("object", "holds object arrays")])
def test_simulate_refuses_a_broken_cached_table_naming_it(tmp_path, capsys, monkeypatch, kind, needle):
    from particles.near_field.lubrication import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    table = _write_table(tmp_path / "cache", kind)
    scene = _scene(tmp_path, BI_FCM, "bi.toml")
    err = expect_refused(["simulate", scene, "-o", tmp_path / "run"], capsys, tmp_path, needle)
    assert f"lubrication: {table}: not a usable table (" in err
    assert err.rstrip().endswith("delete it and the next run that needs it makes it again")


@pytest.mark.parametrize("kind", sorted(_broken_tables()))
def test_a_cached_table_that_lies_is_one_line(tmp_path, monkeypatch, kind):
    from particles.near_field.lubrication import CACHE_ENV, Correction, find_table

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    path = _write_table(tmp_path, kind)
    before = path.read_bytes()
    for attempt in (lambda: find_table(0.5, 1 / 3), lambda: Correction(path),
                    lambda: Correction.for_radii([1.0, 0.5], 1 / 3)):
        with pytest.raises(ValueError) as exc:
            attempt()
        msg = str(exc.value)
        assert "\n" not in msg and str(path) in msg and _broken_tables()[kind][1] in msg, msg
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_a_sound_cached_table_still_loads(tmp_path, monkeypatch):
    from particles.near_field.lubrication import CACHE_ENV, Correction, table_name

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    np.savez(tmp_path / table_name(0.5, 1 / 3), **_table_arrays())
    corr = Correction.for_radii([1.0, 0.5], 1 / 3)
    assert corr.path.parent == tmp_path and corr.lam == 0.5 and np.isfinite(corr.pair(0.05, kind=1))


# ------------------------------------------------------------------------------ inputs that contradict each other
@pytest.fixture
def data(tmp_path):
    manufactured_profiles("mono", ny=21, ng=9).save(tmp_path / "good.h5")   # y in [0, 40], H_y = 40
    return tmp_path


@pytest.mark.parametrize("fit,twice", [("K_n,K_n", "K_n"), ("alpha,xi,alpha,xi", "alpha, xi")])
def test_calibrate_refuses_a_parameter_named_twice(data, capsys, fit, twice):
    expect_refused(["calibrate", data / "good.h5", "-o", data / "fit.toml", "--fit", fit], capsys, data,
                   f"--fit {fit}: {twice} named more than once; allowed: each parameter once, from K_n, ")


@pytest.mark.parametrize("flag", ["--H-y", "--h-y"])
@pytest.mark.parametrize("source", ["sigma22", "phi"])
def test_flux_refuses_a_gap_smaller_than_the_data(data, capsys, source, flag):
    """The message names the flag as typed (the old spelling --H-y too, issue 31)."""
    expect_refused(["flux", data / "good.h5", "--from", source, "--replace", "-o", data / "o.h5", flag, "39.5"],
                   capsys, data, f"H_y = 39.5 ({flag}) is smaller than the data's extent, y from "
                                 "0 to 40; allowed: H_y >= 40")


@pytest.mark.parametrize("values,shown", [("0.5\n100,-1\n300,1", "-1 at gamma = 100"),
                                          ("0.5\n100,0\n300,1", "0 at gamma = 100"),
                                          ("-0.5\n300,1", "-0.5 at gamma = 0")])
@pytest.mark.parametrize("flag,name", [("--bulk-velocity", "bulk velocity"), ("--flow-rate", "flow rate")])
def test_flux_refuses_tables_of_zero_or_negative_velocity(data, capsys, values, shown, flag, name):
    table = data / "u.csv"
    table.write_text("gamma,U\n0," + values + "\n")
    expect_refused(["flux", data / "good.h5", "--from", "phi", "--replace", "-o", data / "o.h5", flag, table],
                   capsys, data, f"{name} table {table}: {shown}; allowed: values > 0 at every strain")


@pytest.fixture(scope="module")
def sbm_data(tmp_path_factory):
    from continuum.sbm import SBMParams, solve_forward

    d = tmp_path_factory.mktemp("learn_systems")
    y, g = np.linspace(0, 40, 81), np.linspace(20, 200, 16)
    solve_forward(SBMParams(), y=y, gamma=g).save(d / "mono.h5")
    solve_forward(SBMParams(phi_B=0.3), y=y, gamma=g).save(d / "mono03.h5")
    solve_forward(SBMParams(kind="bidisperse", lam=0.5, beta=0.5), y=y, gamma=g).save(d / "bi.h5")
    solve_forward(SBMParams(H_y=45.0), y=np.linspace(0, 45, 81), gamma=g).save(d / "wide.h5")
    return d


@pytest.mark.parametrize("train,test,needle", [
    ("mono.h5", "bi.h5", "bi.h5 (held-out data): another system (bidisperse, a_S/a_L = 0.5, sigma_w = 0.576); "
                         "allowed: data of the training data's system (monodisperse, sigma_w = 0.576)"),
    ("bi.h5", "mono.h5", "mono.h5 (held-out data): another system (monodisperse, sigma_w = 0.576)"),
    ("mono.h5", "wide.h5", "wide.h5 (held-out data): another system (monodisperse, sigma_w = 0.648)"),
])
def test_learn_refuses_held_out_data_of_another_system(sbm_data, capsys, train, test, needle):
    expect_refused(["learn", "mor", sbm_data / train, "--test", sbm_data / test, "-o", sbm_data / "m.pt",
                    "--steps", "2", "--width", "4", "--depth", "1"], capsys, sbm_data, needle)


def test_learn_takes_held_out_data_of_the_same_system(sbm_data, tmp_path, capsys):
    code, out, err = run_cli(["learn", "mor", sbm_data / "mono.h5", "--test", sbm_data / "mono03.h5", "-o",
                              tmp_path / "m.pt", "--steps", "2", "--width", "4", "--depth", "1", "-q"], capsys)
    assert code == 0, err
    assert "held out" in out and (tmp_path / "m.pt").is_file()


def test_a_learn_scene_with_held_out_data_of_another_system_is_refused_by_check(sbm_data, tmp_path, capsys):
    scene = _scene(tmp_path, SYSTEM + f"[learn]\ninput = ['{sbm_data / 'mono.h5'}']\ntest = ['{sbm_data / 'bi.h5'}']\n")
    expect_refused(["check", scene], capsys, tmp_path,
                   "allowed files of the training data's system (monodisperse, sigma_w = 0.576; ")


@pytest.mark.parametrize("args,needle", [
    (["flux", "{d}/loop.h5", "--from", "sigma22", "-o", "{d}/o.h5"],
     "{d}/loop.h5 (an input) runs into a loop of symbolic links ({d}/loop.h5 -> {d}/pool.h5 -> {d}/loop.h5); "
     "allowed: an existing file or a link to one"),
    (["recover", "{d}/loop.h5", "-o", "{d}/o.h5"], "{d}/loop.h5 (an input) runs into a loop"),
    (["export", "{d}/good.h5", "-o", "{d}/loop.csv"],
     "-o {d}/loop.csv: {d}/loop.csv (the output) runs into a loop of symbolic links ({d}/loop.csv -> {d}/pool.csv -> "
     "{d}/loop.csv); allowed: a new path, a file or a link to one"),
    (["export", "{d}/good.h5", "-o", "{d}/loop.xdmf"], "{d}/loop.xdmf (the output) runs into a loop"),
    (["export", "{d}/good.h5", "-o", "{d}/self/o.csv"], "{d}/self/o.csv (the output) runs into a loop"),
    (["flux", "{d}/good.h5", "--from", "sigma22", "--replace", "-o", "{d}/loop.h5"], "(the output) runs into a loop"),
], ids=["flux-input", "recover-input", "export-csv", "export-xdmf", "export-folder", "flux-output"])
def test_symbolic_link_loops_are_named(data, capsys, args, needle):
    for a, b in (("loop", "pool"), ("pool", "loop")):
        for ext in (".h5", ".csv", ".xdmf"):
            (data / f"{a}{ext}").symlink_to(data / f"{b}{ext}")
    (data / "self").symlink_to(data / "self")
    args = [a.replace("{d}", str(data)) for a in args]
    expect_refused(args, capsys, data, needle.replace("{d}", str(data)))
