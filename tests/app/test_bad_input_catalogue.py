"""A catalogue of bad inputs, as a new and as a hostile user would give them.

Every case must end with exit status 2 and one line on stderr (no traceback), write nothing
new, leave every input byte-for-byte unchanged, finish well within 60 s and stay under 2 GiB.
The scene cases are made from the stage schemas (every key: a value of the wrong type and one
past each bound or outside its choices), so a key added later is covered without editing this
file; the file, flag, output-path and resume cases are written out.
"""

from __future__ import annotations

import os
import resource
import signal
import stat

import h5py
import numpy as np
import pytest
from app_cli import run_cli, snapshot as _snapshot

from continuum.manufactured import manufactured_profiles
from suspflow import scenes
from suspflow.schema import REQUIRED

GIB = 1024 ** 3
HANG_LIMIT_S = 60

SYSTEM = "[channel]\nH_y = 40.0\n[suspension]\nphi_B = 0.4\n"
FCM_SYSTEM = "[channel]\nH_y = 8.0\nL_x = 8.0\nL_z = 8.0\n[suspension]\nphi_B = 0.3\n"
#: A valid scene around each section (the bad key is put into its section).
BASE = {
    "channel": SYSTEM + "[data]\n",
    "suspension": SYSTEM + "[data]\n",
    "data": SYSTEM + "[data]\n",
    "particles": FCM_SYSTEM + "[particles]\nstrain = 1.0\n",
    "sbm": SYSTEM + "[sbm]\n",
    "recover": SYSTEM + "[data]\n[recover]\n",
    "learn": SYSTEM + "[sbm]\n[learn]\n",
    "flux": SYSTEM + "[data]\n[flux]\n",
}


def _toml(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def _bad_values(key):
    """Values that ``key`` must refuse: wrong type, past each bound, outside the choices."""
    out = []
    if key.type is list:
        out.append(7)                                    # a scalar where a list is wanted
        item = key.item
        if key.length:
            out.append([1] * (key.length + 1) if item in (int, float) else ["a"] * (key.length + 1))
        if key.choices is not None:
            out.append(["no-such-choice"])
        if item in (int, float):
            out.append(["text"] * (key.length or 1))
            if key.lo is not None:
                out.append([key.lo if key.lo_open else key.lo - 1] * (key.length or 1))
            if key.hi is not None:
                out.append([key.hi if key.hi_open else key.hi + 1] * (key.length or 1))
        return out
    if key.type is bool:
        return ["yes", 1]
    if key.type is str:
        out.append(12)
        if key.choices is not None:
            out.append("no-such-choice")
        return out
    # numbers
    out.append(True if (key.words or key.path) else "text")
    if key.choices is not None:
        out.append(max(key.choices) + 1000)
    if key.lo is not None:
        out.append(key.lo if key.lo_open else key.lo - 1)
    if key.hi is not None:
        out.append(key.hi if key.hi_open else key.hi + 1)
    if key.type is int:
        out.append(1.5)
    return out


def _with_key(base, section, name, value):
    line = f"{name} = {_toml(value)}\n"
    marker = f"[{section}]\n"
    i = base.index(marker) + len(marker)
    # replace a key the base already sets
    rest = base[i:].split("\n")
    rest = [r for r in rest if not r.startswith(f"{name} = ")]
    return base[:i] + line + "\n".join(rest)


def _scene_cases():
    cases = []
    for section, base in BASE.items():
        schema = scenes.section_schemas()[section]
        for name, key in schema.items():
            for v in _bad_values(key):
                cases.append(pytest.param(_with_key(base, section, name, v), f"{name} = ",
                                          id=f"{section}.{name}={_toml(v)[:20]}"))
    return cases


SCENE_CASES = _scene_cases()

def _cuda_present():
    import torch

    return torch.cuda.is_available()


HAND_SCENES = [
    ("[channel\nH_y = 40.0\n", "not valid TOML"),
    ("", "names no stage"),
    ("[data]\n", "missing section [channel]"),
    (SYSTEM, "names no stage"),
    (SYSTEM + "[dat]\n", "unknown section [dat]"),
    (SYSTEM + "[data]\ncolour = 1\n", "unknown key 'colour'"),
    ("[channel]\n[suspension]\nphi_B = 0.4\n[data]\n", "missing key 'H_y'"),
    ("[channel]\nH_y = 40.0\n[suspension]\n[data]\n", "missing key 'phi_B'"),
    (SYSTEM.replace("phi_B = 0.4", "phi_B = 0.4\nlambda = 0.6") + "[data]\n", "only with kind"),
    (SYSTEM.replace("phi_B = 0.4", "kind = 'bidisperse'\nphi_B = 0.4") + "[data]\n", "needs 'lambda'"),
    (SYSTEM + "[sbm]\nn_strains = 100001\nny_out = 100001\n", "would need about"),
    ("[channel]\nH_y = 10.0\nL_x = 1e6\nL_z = 1e6\n[suspension]\nphi_B = 0.4\n[particles]\n", "would need about"),
    (FCM_SYSTEM + "[particles]\ngrid_spacing = 1e-4\n", "would need about"),
    (FCM_SYSTEM + "[particles]\nmembers = 2\nscheduler = 'nonsense'\n", "scheduler address"),
    (FCM_SYSTEM + "[particles]\nscheduler = 'tcp://host:8786'\n", "unless members >= 2"),
    (FCM_SYSTEM + "[particles]\nbackend = 'jax'\n", "allowed one of"),
    (FCM_SYSTEM + "[particles]\ndevice = 'cuda'\n", "needs backend 'torch'"),
    (FCM_SYSTEM + "[particles]\nprecision = 'float32'\n", "needs backend 'torch'"),
    (FCM_SYSTEM + "[particles]\nbackend = 'torch'\nprecision = 'float32'\ntol = 1e-7\n",
     "cannot be reached in float32"),
    *([(FCM_SYSTEM + "[particles]\nbackend = 'torch'\ndevice = 'cuda'\n", "sees no CUDA device")]
      if not _cuda_present() else []),
    ("[channel]\nH_y = 10.0\nL_x = 14.0\nL_z = 14.0\n[suspension]\nkind = 'bidisperse'\nphi_B = 0.4\n"
     "lambda = 1e-4\nbeta = 0.5\n[particles]\n", "would need about"),
    (SYSTEM + "[data]\n[recover]\nmesh = [100000, 100000]\n", "mesh"),
    (SYSTEM + "[data]\n[recover]\nmethod = 'gnn'\nquadrature = [100000, 100000]\n", "quadrature"),
    (SYSTEM + "[data]\n[recover]\nmethod = 'gnn'\nquadrature = [2048, 2048]\n", "would need about"),
    (SYSTEM + "[data]\n[recover]\nmethod = 'gnn'\nn_bases = 12\nwidth0 = 4096\n", "would need about"),
    (SYSTEM + "[particles]\n", "L_x"),
    (SYSTEM + "[data]\n[recover]\nwindow = [30.0, 10.0, 20.0, 200.0]\n", "window"),
    (SYSTEM + "[data]\n[recover]\ninput = 'nowhere.h5'\n", "input"),
    (SYSTEM + "[data]\n[recover]\nboundary_stress = 'nowhere.csv'\n", "boundary_stress"),
    (SYSTEM + "[recover]\n", "input"),
    (SYSTEM + "[learn]\n", "input"),
    (SYSTEM + "[sbm]\n[learn]\ninputs = ['phi']\n", "inputs"),
    (SYSTEM + "[sbm]\n[learn]\nsplit = [0.5, 0.5, 0.5]\n", "split"),
    (SYSTEM.replace("kind", "kind") + "[data]\n[recover]\neps_ab = 0.5\n", "eps_ab"),
]


# ------------------------------------------------------------------------------ helpers
class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang(f"no answer within {HANG_LIMIT_S} s")


def expect_refused(args, capsys, root, needle=None, cwd=None):
    """Run ``suspflow ARGS``: exit 2, one stderr line containing needle, nothing written or changed;
    returns the error line."""
    before = _snapshot(root)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(HANG_LIMIT_S)
    here = os.getcwd()
    if cwd:
        os.chdir(cwd)
    try:
        code, out, err = run_cli(args, capsys)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
        os.chdir(here)
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    assert code == 2, (code, out, err)
    assert err.count("\n") == 1 and err.startswith("suspflow"), err
    assert "Traceback" not in err + out
    if needle:
        assert needle in err, err
    assert _snapshot(root) == before, "something was written or changed"
    assert rss1 - rss0 < 2 * GIB
    return err


@pytest.fixture
def files(tmp_path):
    """Valid and broken inputs in one folder: profiles, tables, scenes, checkpoints."""
    d = tmp_path
    good = manufactured_profiles("mono", ny=21, ng=9)
    good.save(d / "good.h5")
    raw = bytearray((d / "good.h5").read_bytes())
    (d / "empty.h5").write_bytes(b"")
    (d / "text.h5").write_text("not hdf5\n")
    (d / "truncated.h5").write_bytes(bytes(raw[: len(raw) // 3]))
    for off in (2048, 10240):
        z = bytearray(raw)
        z[off:off + 2048] = bytes(min(2048, len(raw) - off))
        (d / f"zeroed{off}.h5").write_bytes(bytes(z))
    with h5py.File(d / "foreign.h5", "w") as f:
        f["x"] = np.arange(3)
    import shutil

    for name, edit in {
        "badversion.h5": lambda f: f.attrs.__setitem__("version", 99),
        "groupfield.h5": lambda f: (f.__delitem__("species/all/phi"), f.create_group("species/all/phi")),
        "stringfield.h5": lambda f: (f.__delitem__("species/all/phi"),
                                     f.create_dataset("species/all/phi", data=np.array([b"a"] * 21 * 9).reshape(21, 9))),
        "noflux.h5": lambda f: f.__delitem__("species/all/flux"),
        "nangrid.h5": lambda f: f["grid/y"].__setitem__(0, np.nan),
    }.items():
        shutil.copy(d / "good.h5", d / name)
        with h5py.File(d / name, "r+") as f:
            edit(f)
    (d / "good.csv").write_text("y,gamma,phi,flux\n0,0,0.4,0\n1,0,0.4,0\n0,1,0.4,0\n1,1,0.4,0\n")
    (d / "binary.csv").write_bytes(b"\xff\xfe\x00y,gamma\n")
    (d / "latin.csv").write_bytes("y,gamma,phi # caf\u00e9\n0,0,0.4\n".encode("latin-1"))
    (d / "headonly.csv").write_text("y,gamma,phi\n")
    (d / "nonnumeric.csv").write_text("y,gamma,phi\n0,0,x\n1,0,0.4\n")
    (d / "ragged.csv").write_text("y,gamma,phi\n0,0\n1,0,0.4\n")
    (d / "nogamma.csv").write_text("y,phi\n0,0.4\n1,0.4\n")
    (d / "nan.csv").write_text("y,gamma,phi\n0,0,nan\n1,0,0.4\n0,1,0.4\n1,1,0.4\n")
    (d / "scene.toml").write_text(SYSTEM + "[data]\nny = 21\nngamma = 9\n[recover]\nmesh = [8, 4]\n")
    (d / "fcm.toml").write_text(FCM_SYSTEM + "[particles]\nstrain = 0.01\noutput_every = 0.01\ncheckpoint_every = 0.01\ninflation_steps = 2\n")
    (d / "binary.toml").write_bytes(b"\xff\xfe\x00[channel]\n")
    (d / "latin.toml").write_bytes("[channel]\nH_y = 4 # caf\u00e9\n".encode("latin-1"))
    (d / "sub").mkdir()
    ro = d / "readonly"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    (d / "afile").write_text("in the way\n")
    # resumes: a run folder whose checkpoint is broken in several ways
    for name, content in {"ck_empty": b"", "ck_text": b"hello\n"}.items():
        (d / name).mkdir()
        (d / name / "checkpoint.h5").write_bytes(content)
    (d / "ck_foreign").mkdir()
    with h5py.File(d / "ck_foreign" / "checkpoint.h5", "w") as f:
        f["x"] = 1
    (d / "ck_truncated").mkdir()
    (d / "ck_truncated" / "checkpoint.h5").write_bytes(bytes(raw[:500]))
    yield d
    ro.chmod(stat.S_IRWXU)


# ------------------------------------------------------------------------------ scenes
@pytest.mark.parametrize("text,needle", SCENE_CASES + [pytest.param(t, n, id=f"hand{i}")
                                                       for i, (t, n) in enumerate(HAND_SCENES)])
def test_bad_scene(tmp_path, capsys, text, needle):
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    err = expect_refused(["run", scene, "-o", tmp_path / "out"], capsys, tmp_path, needle)
    assert err.startswith("suspflow: error: ") and str(scene) in err and needle in err


@pytest.mark.parametrize("text", [
    "[channel]\nH_y = 10.0\nL_x = 1e6\nL_z = 1e6\n[suspension]\nphi_B = 0.4\n[particles]\n",
    SYSTEM + "[sbm]\nn_strains = 100001\nny_out = 100001\n"])
def test_sizes_that_do_not_fit_are_refused_by_check_too(tmp_path, capsys, text):
    scene = tmp_path / "big.toml"
    scene.write_text(text)
    expect_refused(["check", scene], capsys, tmp_path, "would need about")


def test_the_base_scenes_are_valid(tmp_path, capsys):
    for section, text in BASE.items():
        scene = tmp_path / f"{section}.toml"
        scene.write_text(text)
        code, out, err = run_cli(["check", scene], capsys)
        assert code == 0, (section, err)


def test_the_catalogue_is_large():
    assert len(SCENE_CASES) + len(HAND_SCENES) + len(FILE_CASES) >= 150


# ------------------------------------------------------------------------------ files, flags, outputs, resumes
FILE_CASES = [
    # scene files
    (["check", "{d}/binary.toml"], "not UTF-8"),
    (["check", "{d}/latin.toml"], "not UTF-8"),
    (["check", "{d}/nowhere.toml"], "no such scene file"),
    (["check", "{d}/sub"], "no such scene file"),
    (["run", "{d}/binary.toml", "-o", "{d}/o"], "not UTF-8"),
    # tables
    (["import", "{d}/binary.csv", "-o", "{d}/o.h5"], "not UTF-8"),
    (["import", "{d}/latin.csv", "-o", "{d}/o.h5"], "not UTF-8"),
    (["import", "{d}/headonly.csv", "-o", "{d}/o.h5"], None),
    (["import", "{d}/nonnumeric.csv", "-o", "{d}/o.h5"], None),
    (["import", "{d}/ragged.csv", "-o", "{d}/o.h5"], None),
    (["import", "{d}/nogamma.csv", "-o", "{d}/o.h5"], None),
    (["import", "{d}/nan.csv", "-o", "{d}/o.h5"], None),
    (["import", "{d}/nowhere.csv", "-o", "{d}/o.h5"], None),
    (["import", "{d}/good.csv", "-o", "{d}/o.h5", "--H-y", "-40"], "--H-y -40"),
    (["import", "{d}/good.csv", "-o", "{d}/o.h5", "--H-y", "40", "--f-D", "nan"], "--f-D nan"),
    (["import", "{d}/good.csv", "-o", "{d}/good.csv"], None),
    (["import", "{d}/good.csv", "-o", "{d}/o.h5", "--radius-small", "1.5"], "--radius-small 1.5"),
    (["flux", "{d}/good.h5", "--from", "sigma22", "-o", "{d}/o.h5", "--H-y", "0"], "--H-y 0"),
    (["calibrate", "{d}/good.h5", "-o", "{d}/fit.toml", "--fit", "alpha", "--phi-B", "1.2"], "--phi-B 1.2"),
    (["calibrate", "{d}/good.h5", "-o", "{d}/fit.toml", "--fit", "alpha", "--tol", "1"], "--tol 1"),
    (["calibrate", "{d}/good.h5", "-o", "{d}/fit.toml", "--fit", "alpha", "--fields", "colour"], "--fields"),
    # profiles files, for every command that reads them
    *[([cmd, "{d}/" + bad, *rest], None)
      for bad in ("empty.h5", "text.h5", "truncated.h5", "zeroed2048.h5", "zeroed10240.h5", "foreign.h5",
                  "badversion.h5", "groupfield.h5", "stringfield.h5", "nangrid.h5", "nowhere.h5")
      for cmd, rest in (("recover", ["-o", "{d}/o.h5"]), ("export", ["-o", "{d}/o.xdmf"]),
                        ("plot", ["-o", "{d}/o.png"]))],
    (["recover", "{d}/noflux.h5", "-o", "{d}/o.h5"], "flux"),
    (["flux", "{d}/noflux.h5", "--from", "sigma22", "-o", "{d}/o.h5", "--H-y", "-1"], None),
    (["flux", "{d}/good.h5", "--from", "phi", "-o", "{d}/o.h5"], "--replace"),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/m.pt"], None),
    (["learn", "mor", "{d}/text.h5", "-o", "{d}/m.pt"], None),
    (["predict", "{d}/good.h5", "{d}/good.h5", "-o", "{d}/o.h5"], None),
    (["predict", "{d}/text.h5", "{d}/good.h5", "-o", "{d}/o.h5"], None),
    # flags
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--epochs", "0"], "--epochs 0"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--epochs", "-3"], "--epochs -3"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--bases", "0"], "--bases 0"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--bases", "100"], "--bases 100"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--width", "0"], "--width 0"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--tol", "2"], "--tol 2"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--threads", "0"], "--threads 0"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--quadrature", "1x1"], "--quadrature"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--quadrature", "100000x100000"],
     "--quadrature"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--quadrature", "2048x2048"], "would need about"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--method", "gnn", "--bases", "12", "--width", "4096"],
     "would need about"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--alpha", "-5"], "--alpha -5"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--phi-m", "1.5"], "--phi-m 1.5"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "-C", "0"], "-C 0"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--mesh", "0x5"], "--mesh"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--mesh", "ten"], "--mesh"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--mesh", "100000x100000"], "--mesh"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--window", "1,2,3"], "--window"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--window", "30,10,20,200"], None),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--window", "20,20.001,20,200"], None),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--order", "3"], "invalid choice"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--hindrance", "none"], "invalid choice"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--eps-ab", "0.5"], "eps_ab"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--species", "large"], None),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--model", "{d}/nowhere.toml"], "--model"),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--boundary-stress", "{d}/nowhere.csv"], None),
    (["recover", "{d}/good.h5", "-o", "{d}/o.h5", "--device", "tpu"], "invalid choice"),
    (["flux", "{d}/good.h5", "--from", "sigma22", "-o", "{d}/o.h5", "--degree", "-1"], "--degree"),
    (["flux", "{d}/good.h5", "--from", "phi", "--replace", "-o", "{d}/o.h5", "--bulk-velocity", "nope"],
     "--bulk-velocity"),
    (["flux", "{d}/good.h5", "--from", "nothing", "-o", "{d}/o.h5"], "invalid choice"),
    (["plot", "{d}/good.h5", "-o", "{d}/o.png", "--strains", "0"], "--strains 0"),
    (["plot", "{d}/good.h5", "-o", "{d}/o.png", "--strains", "-1"], "--strains -1"),
    (["plot", "{d}/good.h5", "-o", "{d}/o.png", "--strains", "51"], "--strains 51"),
    (["plot", "{d}/good.h5", "-o", "{d}/o.png", "--strains", "20,1e9"], "--strains"),
    (["plot", "{d}/good.h5", "-o", "{d}/o.png", "--fields", "nosuch"], "nosuch"),
    (["plot", "{d}/good.h5", "-o", "{d}/o.png", "--species", "large"], None),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/m.pt", "--steps", "0"], "steps"),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/m.pt", "--lr", "0"], "lr"),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/m.pt", "--width", "0"], "width"),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/m.pt", "--split", "1,0,0"], "split"),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/m.pt", "--inputs", "phi"], "inputs"),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/m.pt", "--dtype", "float16"], "invalid choice"),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/m.pt", "--window", "5,35,20"], "window"),
    (["simulate", "{d}/fcm.toml", "-o", "{d}/run", "--steps", "0"], "--steps 0"),
    (["simulate", "{d}/fcm.toml", "-o", "{d}/run", "--strain", "-1"], "--strain -1"),
    (["simulate", "{d}/scene.toml", "-o", "{d}/run"], "no [particles]"),
    (["forward", "{d}/scene.toml", "-o", "{d}/o.h5"], "no [sbm]"),
    (["frobnicate"], "invalid choice"),
    (["recover"], None),
    # output paths
    (["recover", "{d}/good.h5", "-o", "{d}/good.h5"], None),
    (["recover", "{d}/good.h5", "-o", "{d}/o.txt"], "allowed file types"),
    (["recover", "{d}/good.h5", "-o", "{d}/sub"], None),
    *([(["recover", "{d}/good.h5", "-o", "{d}/readonly/o.h5"], None),
       (["export", "{d}/good.h5", "-o", "{d}/readonly/o.csv"], None),
       (["run", "{d}/scene.toml", "-o", "{d}/readonly/x"], None)] if os.geteuid() != 0 else []),  # root writes anyway
    (["recover", "{d}/good.h5", "-o", "/proc/suspflow-nowhere/o.h5"], None),
    (["export", "{d}/good.h5", "-o", "/proc/suspflow-nowhere.csv"], None),
    (["simulate", "{d}/fcm.toml", "-o", "/proc/suspflow-nowhere"], None),
    (["recover", "{d}/good.h5", "-o", "{d}/afile/o.h5"], None),
    (["export", "{d}/good.h5", "-o", "{d}/o.vtk"], None),
    (["flux", "{d}/good.h5", "--from", "sigma22", "-o", "{d}/good.h5"], None),
    (["plot", "{d}/good.h5", "-o", "{d}/good.h5"], None),
    (["forward", "{d}/scene.toml", "-o", "{d}/scene.toml"], None),
    (["learn", "mor", "{d}/good.h5", "-o", "{d}/good.h5"], None),
    (["run", "{d}/scene.toml", "-o", "{d}/afile"], None),
    (["simulate", "{d}/fcm.toml", "-o", "{d}/afile"], None),
    # resumes
    (["simulate", "{d}/fcm.toml", "-o", "{d}/ck_empty"], "checkpoint"),
    (["simulate", "{d}/fcm.toml", "-o", "{d}/ck_text"], "checkpoint"),
    (["simulate", "{d}/fcm.toml", "-o", "{d}/ck_foreign"], "checkpoint"),
    (["simulate", "{d}/fcm.toml", "-o", "{d}/ck_truncated"], "checkpoint"),
]


@pytest.mark.parametrize("args,needle", FILE_CASES, ids=[f"f{i}:{' '.join(a[:2])}" for i, (a, _) in enumerate(FILE_CASES)])
def test_bad_files_flags_outputs_and_resumes(files, capsys, args, needle):
    args = [str(a).replace("{d}", str(files)) for a in args]
    err = expect_refused(args, capsys, files, needle and needle.replace("{d}", str(files)), cwd=files)
    assert err.startswith("suspflow") and err.count("\n") == 1 and "Traceback" not in err
    if needle:
        assert needle in err


def test_a_resume_with_another_step_or_a_broken_trajectory_is_refused(tmp_path, capsys):
    text = (FCM_SYSTEM + "[particles]\nstrain = 0.01\noutput_every = 0.01\ncheckpoint_every = 0.01\n"
            "inflation_steps = 2\neffects = ['walls', 'contact']\n")
    scene = tmp_path / "fcm.toml"
    scene.write_text(text)
    code, out, err = run_cli(["simulate", scene, "-o", tmp_path / "run", "--steps", "2", "-q"], capsys)
    assert code == 0, err
    scene.write_text(text + "dt = 1e-3\n")
    expect_refused(["simulate", scene, "-o", tmp_path / "run", "-q"], capsys, tmp_path, "differs in dt")
    # the same scene again, but its trajectory truncated or gone
    scene.write_text(text)
    traj = tmp_path / "run" / "trajectory.h5"
    traj.write_bytes(traj.read_bytes()[:300])
    expect_refused(["simulate", scene, "-o", tmp_path / "run", "-q"], capsys, tmp_path, "trajectory")
    traj.unlink()
    expect_refused(["simulate", scene, "-o", tmp_path / "run", "-q"], capsys, tmp_path, "trajectory")
