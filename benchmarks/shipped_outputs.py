"""Outputs of the shipped scenes before and after a change (issue 31: "outputs of the shipped
scenes are unchanged, bitwise where the arithmetic is unchanged").

    python benchmarks/shipped_outputs.py record --out DIR [--scenes GLOB] [--src TREE]
    python benchmarks/shipped_outputs.py compare BASE NEW [--scenes GLOB] [--rtol R --atol A --reason TEXT]

``record`` copies every scene of ``TREE/cases`` (default: this checkout) into ``DIR/_scenes`` in a
reduced form and runs the matching ones, one at a time, through ``suspflow run SCENE -o
DIR/<scene> -q`` with TREE first on PYTHONPATH and one thread for OpenMP, BLAS, Numba and torch.
Reduced form (:func:`reduce_scene`; every other key stays, so the code paths are the shipped ones):

- [particles]: about 40 steps (4 output and 2 checkpoint intervals; the strain per step from the
  expected bulk velocity f_D H_y^2 / 12 mu_r, mu_r = 2.83 with stresslets); a later stage's
  gamma window is scaled by the same factor. Paper-size boxes (more than 2000 spheres) run
  ``suspflow check`` and 3 steps (one output interval).
- [learn]: at most 100 Adam steps. [sbm], [data], [calibrate], [flux], [recover] run as shipped
  (seconds each).

Each run's stdout/stderr and the ``check`` verdict go to ``DIR/_logs``, the commands, exit codes
and wall times to ``DIR/manifest.json``.

``compare`` opens every file of both records: HDF5 datasets bitwise (else the largest absolute and
relative difference), HDF5 attributes except provenance (dates, argv, versions, platform, thread
counts, wall times), .npy/.npz arrays, torch .pt state, text files (.toml, .json, .csv, .txt and
the logs) after masking dates, wall times and the records' own paths, figures (.png) by existence
only (matplotlib metadata vary). It prints one line per file and a summary; exit 0 when every file
is identical (or within the stated --rtol/--atol, printed with --reason), 1 otherwise, 2 on bad
input. Run to run, the reduced runs are bitwise reproducible on one machine (FCM: planner
"wisdom", the machine's FFTW plans, particles/fcm/planning.py), so no field carries a tolerance; the
one file whose bytes vary is a run's FFTW wisdom (``fftw_wisdom.pkl``), compared as the set of its
entries (:func:`compare_wisdom`: the run that measured a grid's plans lists them in another order
than the later runs that import them).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import os
import pickle
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THREADS = {k: "1" for k in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                            "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")}
STEPS, OUTPUTS, CHECKPOINTS = 40, 4, 2
PAPER_N, PAPER_STEPS = 2000, 3
MU_R_STRESSLETS = 2.83
LEARN_STEPS = 100
WINDOW_STAGES = ("calibrate", "flux", "recover", "learn")

#: Keys (in JSON attributes and files) that record where, when and with what a run was made.
PROVENANCE_KEYS = frozenset({
    "created", "argv", "python", "platform", "machine", "versions", "threads", "host", "hostname", "node",
    "user", "cwd", "commit", "git", "date", "suspflow", "wall", "wall_time", "elapsed", "duration", "seconds",
    "timings", "timing", "walltime", "started", "finished", "modified"})
#: HDF5 attribute names that are provenance as a whole.
PROVENANCE_ATTRS = frozenset({"provenance", "history", "created", "date", "argv", "versions", "platform", "host",
                              "hostname", "wall_time", "elapsed"})
#: Top-level keys of manifest.json compared (the rest are this recording's own provenance).
MANIFEST_COMPARED = ("scenes",)
MANIFEST_SCENE_KEYS = ("mode", "changes", "check_rc", "run_rc")

_TIME = re.compile(r"(?<![\w.])[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?\s?(?:s|ms|us|µs|min|h|days?)\b")
_RATIO = re.compile(r"(ratio\s+)[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
_DATE = re.compile(r"\d{4}-\d\d-\d\d[T ]\d\d:\d\d:\d\d(?:\.\d+)?(?:[+-]\d\d:\d\d|Z)?")
_RATE = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?(\s?(?:it|steps?|particle-steps)/s)")
_RATE_AFTER = re.compile(r"(/s:?\s*)[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


class Bad(Exception):
    """Bad input: one line."""


# --------------------------------------------------------------------------- reduction

def _sig(x, digits=3):
    return float(f"{x:.{digits}g}")


def estimated_particles(doc):
    """Spheres in the periodic box (radius a_L = 1; small ones of radius lambda)."""
    ch, sus = doc.get("channel", {}), doc.get("suspension", {})
    vol = float(ch.get("L_x", 0)) * float(ch["H_y"]) * float(ch.get("L_z", 0))
    n = float(sus.get("phi_B", 0.4)) * vol / (4.0 / 3.0 * math.pi)
    if sus.get("kind") == "bidisperse":
        lam, beta = float(sus.get("lambda", 1.0)), float(sus.get("beta", 0.0))
        n *= (1 - beta) + beta / lam**3
    return n


def strain_per_step(doc):
    """dt U_z / h with U_z = f_D H_y^2 / (12 mu_r): the accumulated strain of one step."""
    ch, p = doc["channel"], doc["particles"]
    mu_r = MU_R_STRESSLETS if "stresslets" in p.get("effects", ("stresslets",)) else 1.0
    h = float(ch["H_y"]) / 2
    return float(p.get("dt", 2e-3)) * float(ch.get("f_D", 0.0288)) * float(ch["H_y"]) ** 2 / (12 * mu_r) / h


def reduce_scene(doc):
    """(reduced doc, [changes], mode) of a parsed scene; mode "run" or "check+steps"."""
    doc = json.loads(json.dumps(doc))
    changes, mode = [], "run"

    def put(section, key, value):
        old = doc[section].get(key)
        if old != value:
            doc[section][key] = value
            changes.append(f"[{section}] {key}: {old!r} -> {value!r}")

    if "particles" in doc:
        p = doc["particles"]
        per_step = strain_per_step(doc)
        old_strain = float(p.get("strain", 10.0))
        if estimated_particles(doc) > PAPER_N:
            mode = "check+steps"
            strain = _sig(PAPER_STEPS * per_step)
            put("particles", "output_every", strain)
            put("particles", "checkpoint_every", strain)
        else:
            every = _sig(STEPS * per_step / OUTPUTS)
            strain = _sig(OUTPUTS * every, 6)
            put("particles", "output_every", every)
            put("particles", "checkpoint_every", _sig(strain / CHECKPOINTS, 6))
        put("particles", "strain", strain)
        factor = strain / old_strain
        for stage in WINDOW_STAGES:
            win = doc.get(stage, {}).get("window")
            if win and len(win) == 4:
                put(stage, "window", [win[0], win[1], _sig(win[2] * factor, 6), _sig(win[3] * factor, 6)])
    if "learn" in doc:
        steps = int(doc["learn"].get("steps", 10000))
        if steps > LEARN_STEPS:
            put("learn", "steps", LEARN_STEPS)
        if int(doc["learn"].get("validate_every", 50)) > LEARN_STEPS // 2:
            put("learn", "validate_every", LEARN_STEPS // 2)
    return doc, changes, mode


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise Bad(f"scene value {v!r}: allowed: numbers, strings, booleans and lists of them")


def dump_toml(doc, header=()):
    lines = [f"# {h}" for h in header]
    for section, keys in doc.items():
        if not isinstance(keys, dict):
            raise Bad(f"scene key {section!r} outside a section; allowed: [section] tables only")
        lines += ["", f"[{section}]"] + [f"{k} = {_toml_value(v)}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- record

def _cli(python, args):
    return [python, "-m", "suspflow.cli", *args]


def _imported_from(python, env, src):
    """The suspflow package the runs import (refused unless it is ``src``'s)."""
    try:
        proc = subprocess.run([python, "-c", "import suspflow; print(suspflow.__file__)"], env=env, cwd=src.parent,
                              capture_output=True, text=True, timeout=120)
    except OSError as exc:
        raise Bad(f"--python {python}: {exc.strerror or exc}; allowed: a Python interpreter with the dependencies")
    got = proc.stdout.strip()
    if proc.returncode != 0 or Path(got).resolve().parent != (src / "suspflow").resolve():
        raise Bad(f"--python {python} imports suspflow from {got or 'nowhere'} with PYTHONPATH={src}; allowed: an "
                  f"interpreter that imports {src / 'suspflow'}")
    return got


def _run(cmd, env, cwd, log_base, timeout):
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
        rc, out, err = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out, err = "timeout", exc.stdout or "", (exc.stderr or "") + f"\n(killed after {timeout} s)\n"
        out, err = (x.decode() if isinstance(x, bytes) else x for x in (out, err))
    atomic_write_text(Path(f"{log_base}.stdout"), out)
    atomic_write_text(Path(f"{log_base}.stderr"), err)
    return rc, time.perf_counter() - t0


def record(out, scenes_glob, src, python, timeout, label=""):
    src = Path(src).resolve()
    cases = src / "cases"
    if not (src / "suspflow" / "cli.py").is_file() or not cases.is_dir():
        raise Bad(f"--src {src}: not a suspflow source tree; allowed: a folder with suspflow/cli.py and cases/")
    names = sorted(p.stem for p in cases.glob("*.toml"))
    chosen = [n for n in names if fnmatch.fnmatch(n, scenes_glob) or fnmatch.fnmatch(n + ".toml", scenes_glob)]
    if not chosen:
        raise Bad(f"--scenes {scenes_glob!r} matches no scene of {cases}; allowed: a glob of {', '.join(names)}")
    out = Path(out).resolve()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise Bad(f"--out {out}: exists and is not an empty folder; allowed: a new or empty folder")
    if out == src or src in out.parents:
        raise Bad(f"--out {out}: inside the source tree {src}; allowed: a folder outside it")
    reduced = {}
    for name in names:
        try:
            doc = tomllib.loads((cases / f"{name}.toml").read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise Bad(f"{cases / name}.toml: not TOML ({str(exc).splitlines()[0]}); allowed: a scene file") from None
        rdoc, changes, mode = reduce_scene(doc)
        header = [f"cases/{name}.toml reduced by benchmarks/shipped_outputs.py ({mode})"] + \
                 [f"  {c}" for c in changes]
        reduced[name] = (dump_toml(rdoc, header), changes, mode)
    env = {**os.environ, **THREADS, "PYTHONPATH": str(src) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("PYTHONSTARTUP", None)
    imported = _imported_from(python, env, src)
    (out / "_scenes").mkdir(parents=True)
    (out / "_logs").mkdir()
    for name, (text, changes, mode) in reduced.items():
        atomic_write_text(out / "_scenes" / f"{name}.toml", text)
    manifest = {"src": str(src), "out": str(out), "python": python, "env": THREADS, "suspflow": imported,
                "label": label, "commit": _git_commit(src),
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "scenes": {}}
    for name in chosen:
        _, changes, mode = reduced[name]
        scene = out / "_scenes" / f"{name}.toml"
        entry = {"mode": mode, "changes": changes}
        check = _cli(python, ["check", str(scene)])
        entry["check_rc"], entry["check_s"] = _run(check, env, out, out / "_logs" / f"{name}.check", timeout)
        run = _cli(python, ["run", str(scene), "-o", str(out / name), "-q"])
        entry["commands"] = [" ".join(check), " ".join(run)]
        entry["run_rc"], entry["run_s"] = _run(run, env, out, out / "_logs" / f"{name}.run", timeout)
        manifest["scenes"][name] = entry
        print(f"{name}: {mode}, check rc {entry['check_rc']} ({entry['check_s']:.1f} s), run rc {entry['run_rc']} "
              f"({entry['run_s']:.1f} s)", flush=True)
        atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1) + "\n")
    failed = [n for n, e in manifest["scenes"].items() if e["run_rc"] != 0 or e["check_rc"] != 0]
    print(f"recorded {len(chosen)} scenes into {out}" + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


def _git_commit(src):
    try:
        return subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10).stdout.strip() or None
    except OSError:
        return None


def atomic_write_text(path, text):
    """The record's files through the project's one write helper (continuum.files)."""
    from continuum.files import atomic_write_text as write

    write(path, text)


# --------------------------------------------------------------------------- compare

class Tolerance:
    """Accepted differences of numeric data: |a - b| <= atol + rtol |a| (0, 0: bitwise)."""

    def __init__(self, rtol=0.0, atol=0.0, reason=""):
        self.rtol, self.atol, self.reason = rtol, atol, reason

    @property
    def bitwise(self):
        return self.rtol == 0 and self.atol == 0


def mask_text(text, roots=()):
    """Text with dates, wall times, rates and the given folder paths (the records' roots, all one
    placeholder: the two records of a comparison live in different folders) replaced by placeholders."""
    for root in sorted((r for r in roots if r), key=len, reverse=True):     # longest first: a root may
        text = text.replace(root, "<ROOT>")                                   # begin with another
    text = _DATE.sub("<DATE>", text)
    text = _RATE.sub(r"<N>\1", text)
    text = _RATE_AFTER.sub(r"\1<N>", text)
    text = _TIME.sub("<TIME>", text)
    return "\n".join(_RATIO.sub(r"\1<N>", line) if "time" in line else line for line in text.split("\n"))


def mask_json(value, roots=()):
    """JSON data with provenance keys dropped and strings masked (:func:`mask_text`)."""
    if isinstance(value, dict):
        return {k: mask_json(v, roots) for k, v in value.items() if k not in PROVENANCE_KEYS}
    if isinstance(value, list):
        return [mask_json(v, roots) for v in value]
    if isinstance(value, str):
        return mask_text(value, roots)
    return value


def _norm_attr(value, roots, h5file):
    import h5py
    import numpy as np

    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if isinstance(value, np.bytes_):
        value = bytes(value).decode("utf-8", "replace")
    if isinstance(value, str):
        stripped = value.strip()
        if stripped[:1] in "[{":
            try:
                return ("json", json.dumps(mask_json(json.loads(value), roots), sort_keys=True))
            except ValueError:
                pass
        return ("str", mask_text(value, roots))
    if isinstance(value, h5py.Reference):
        return ("ref", h5file[value].name if value else None)
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "O" or value.dtype.names:
            return ("array", repr(_deref(value.tolist(), h5file)))
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, np.generic):
        return ("scalar", value.dtype.str, value.tobytes())
    return ("other", repr(value))


def _deref(obj, h5file):
    import h5py
    import numpy as np

    if isinstance(obj, (list, tuple)):
        return [_deref(o, h5file) for o in obj]
    if isinstance(obj, np.ndarray):
        return _deref(obj.tolist(), h5file)
    if isinstance(obj, h5py.Reference):
        return h5file[obj].name if obj else None
    if isinstance(obj, bytes):
        return obj.decode("utf-8", "replace")
    return obj


def compare_arrays(a, b, tol):
    """(status, detail): identical, within (tolerance), differs (max abs/rel) or shape/dtype change."""
    import numpy as np

    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return "differs", f"shape {a.shape} -> {b.shape}"
    if a.dtype != b.dtype:
        if a.dtype.kind in "fiu" and b.dtype.kind in "fiu":
            status, detail = compare_arrays(a.astype(np.float64), b.astype(np.float64), tol)
            return "differs", f"dtype {a.dtype} -> {b.dtype}; {detail}"
        return "differs", f"dtype {a.dtype} -> {b.dtype}"
    if a.dtype.kind == "O" or a.dtype.names:
        same = repr(a.tolist()) == repr(b.tolist())
        return ("identical", "") if same else ("differs", "values")
    if a.tobytes() == b.tobytes():
        return "identical", ""
    if a.dtype.kind not in "fiuc" or a.dtype.kind == "b":
        return "differs", f"{int(np.sum(a != b))} of {a.size} values"
    x, y = a.astype(np.complex128 if a.dtype.kind == "c" else np.float64), \
        b.astype(np.complex128 if b.dtype.kind == "c" else np.float64)
    both_nan = np.isnan(x) & np.isnan(y) if a.dtype.kind != "c" else np.zeros(x.shape, bool)
    nan_moved = int(np.sum(np.isnan(x) != np.isnan(y)))
    with np.errstate(invalid="ignore", over="ignore"):
        diff = np.where(both_nan, 0.0, np.abs(x - y))
        diff = np.where(np.isnan(diff), np.inf, diff)
        scale = np.abs(x)
        rel = np.where(diff == 0, 0.0, diff / np.where(scale > 0, scale, np.inf))
        rel = np.where((diff > 0) & (scale == 0), np.inf, rel)
    dmax, rmax = float(diff.max(initial=0.0)), float(rel.max(initial=0.0))
    ndiff = int(np.sum(diff > 0))
    detail = f"max abs {dmax:.3g}, max rel {rmax:.3g} ({ndiff} of {a.size} values" + \
             (f", {nan_moved} NaN moved" if nan_moved else "") + ")"
    if dmax == 0:
        return "identical", "same values, different bits (signed zeros or NaN payloads)"
    if not tol.bitwise and nan_moved == 0 and bool(np.all(diff <= tol.atol + tol.rtol * scale)):
        return "within", detail
    return "differs", detail


def compare_h5(pa, pb, tol, roots_a, roots_b):
    """[(item, status, detail)] of two HDF5 files: every dataset, group and attribute."""
    import h5py

    items = []
    with h5py.File(pa, "r") as fa, h5py.File(pb, "r") as fb:
        objs_a, objs_b = {"/": fa}, {"/": fb}
        fa.visititems(lambda n, o: objs_a.__setitem__("/" + n, o))
        fb.visititems(lambda n, o: objs_b.__setitem__("/" + n, o))
        for name in sorted(set(objs_a) | set(objs_b)):
            if name not in objs_b:
                items.append((name, "missing", "in NEW"))
                continue
            if name not in objs_a:
                items.append((name, "extra", "in NEW"))
                continue
            oa, ob = objs_a[name], objs_b[name]
            if isinstance(oa, h5py.Dataset) != isinstance(ob, h5py.Dataset):
                items.append((name, "differs", "dataset <-> group"))
                continue
            if isinstance(oa, h5py.Dataset):
                va, vb = oa[()], ob[()]
                if oa.dtype.kind == "O" or ob.dtype.kind == "O" or oa.dtype.kind == "S":
                    va = mask_text(repr(_deref(va, fa)), roots_a) if oa.dtype.kind in "OS" else va
                    vb = mask_text(repr(_deref(vb, fb)), roots_b) if ob.dtype.kind in "OS" else vb
                    st = ("identical", "") if va == vb else ("differs", "string values")
                else:
                    st = compare_arrays(va, vb, tol)
                items.append((name, *st))
            for key in sorted(set(oa.attrs) | set(ob.attrs)):
                label = f"{name}@{key}"
                if key in PROVENANCE_ATTRS:
                    continue
                if key not in ob.attrs:
                    items.append((label, "missing", "attribute"))
                elif key not in oa.attrs:
                    items.append((label, "extra", "attribute"))
                else:
                    na = _norm_attr(oa.attrs[key], roots_a, fa)
                    nb = _norm_attr(ob.attrs[key], roots_b, fb)
                    items.append((label, *(("identical", "") if na == nb else _attr_detail(na, nb, tol))))
    return items


def _attr_detail(na, nb, tol):
    import numpy as np

    if na[0] == nb[0] == "scalar" and na[1] == nb[1]:
        return compare_arrays(np.frombuffer(na[2], na[1]), np.frombuffer(nb[2], nb[1]), tol)
    if na[0] == nb[0] == "array" and len(na) == 4 and na[1] == nb[1]:
        va, vb = (np.frombuffer(n[3], n[1]).reshape(n[2]) for n in (na, nb))
        return compare_arrays(va, vb, tol)
    if na[0] == nb[0] == "json":
        return "differs", _first_diff(na[1], nb[1])
    return "differs", _first_diff(str(na[-1]), str(nb[-1]))


def _first_diff(a, b, width=60):
    i = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    lo = max(0, i - 20)
    return f"at char {i}: {a[lo:lo + width]!r} -> {b[lo:lo + width]!r}"


def compare_text(pa, pb, roots_a, roots_b):
    ta, tb = (mask_text(p.read_text(errors="replace"), r) for p, r in ((pa, roots_a), (pb, roots_b)))
    if pa.suffix == ".json":
        try:
            ta = json.dumps(mask_json(json.loads(ta), roots_a), sort_keys=True, indent=0)
            tb = json.dumps(mask_json(json.loads(tb), roots_b), sort_keys=True, indent=0)
        except ValueError:
            pass
    if ta == tb:
        return [("", "identical", "")]
    la, lb = ta.split("\n"), tb.split("\n")
    k = next((i for i, (x, y) in enumerate(zip(la, lb)) if x != y), min(len(la), len(lb)))
    n = sum(x != y for x, y in zip(la, lb)) + abs(len(la) - len(lb))
    first = (la[k] if k < len(la) else "<end>", lb[k] if k < len(lb) else "<end>")
    return [("", "differs", f"{n} lines differ, first line {k + 1}: {first[0][:100]!r} -> {first[1][:100]!r}")]


def compare_npy(pa, pb, tol):
    import numpy as np

    if pa.suffix == ".npy":
        return [("", *compare_arrays(np.load(pa, allow_pickle=False), np.load(pb, allow_pickle=False), tol))]
    items = []
    with np.load(pa, allow_pickle=False) as za, np.load(pb, allow_pickle=False) as zb:
        for key in sorted(set(za.files) | set(zb.files)):
            if key not in zb.files or key not in za.files:
                items.append((key, "missing" if key not in zb.files else "extra", "array"))
            else:
                items.append((key, *compare_arrays(za[key], zb[key], tol)))
    return items


def compare_torch(pa, pb, tol, roots_a, roots_b):
    import numpy as np
    import torch

    def flat(obj, prefix, out):
        if isinstance(obj, dict):
            for k, v in obj.items():
                flat(v, f"{prefix}/{k}", out)
        elif isinstance(obj, (list, tuple)) and any(isinstance(v, (dict, list, tuple, torch.Tensor)) for v in obj):
            for i, v in enumerate(obj):
                flat(v, f"{prefix}[{i}]", out)
        elif isinstance(obj, torch.Tensor):
            out[prefix] = obj.detach().cpu().numpy()
        elif isinstance(obj, np.ndarray):
            out[prefix] = obj
        else:
            out[prefix] = obj
        return out

    def load(p):
        try:
            return torch.load(p, map_location="cpu", weights_only=True)
        except Exception:  # noqa: BLE001 - a file of our own record: numpy or plain objects inside
            return torch.load(p, map_location="cpu", weights_only=False)

    fa, fb = flat(load(pa), "", {}), flat(load(pb), "", {})
    items = []
    for key in sorted(set(fa) | set(fb)):
        if key not in fb or key not in fa:
            items.append((key, "missing" if key not in fb else "extra", "entry"))
            continue
        va, vb = fa[key], fb[key]
        if isinstance(va, np.ndarray) and isinstance(vb, np.ndarray):
            items.append((key, *compare_arrays(va, vb, tol)))
        elif key.rsplit("/", 1)[-1] in PROVENANCE_KEYS:
            continue
        else:
            sa, sb = (json.dumps(mask_json(v, r), sort_keys=True, default=repr) for v, r in
                      ((va, roots_a), (vb, roots_b)))
            items.append((key, *(("identical", "") if sa == sb else ("differs", _first_diff(sa, sb)))))
    return items


class _DataUnpickler(pickle.Unpickler):
    """Plain data only (FFTW wisdom is a tuple of bytes): a pickle naming a class is refused."""

    def find_class(self, module, name):
        raise pickle.UnpicklingError(f"names {module}.{name}")


def compare_wisdom(pa, pb):
    """FFTW wisdom (``fftw_wisdom.pkl``: one text per precision) as the set of its entries: FFTW exports
    its hash table in insertion order, so the run that measured a grid's plans and a later one that
    imported them from the machine file list the same entries in different orders."""
    def entries(p):
        with open(p, "rb") as fh:
            obj = _DataUnpickler(fh).load()
        if not (isinstance(obj, tuple) and all(isinstance(x, bytes) for x in obj)):
            raise pickle.UnpicklingError("not a tuple of bytes")
        return [sorted(x.decode("ascii", "replace").splitlines()) for x in obj]

    try:
        ea, eb = entries(pa), entries(pb)
    except (pickle.UnpicklingError, EOFError, ValueError):
        same = pa.read_bytes() == pb.read_bytes()
        return [("", "identical" if same else "differs", "" if same else "bytes")]
    if ea == eb:
        order = "" if pa.read_bytes() == pb.read_bytes() else "same entries in another order"
        return [("", "identical", order)]
    n = sum(len(set(x) ^ set(y)) for x, y in zip(ea, eb)) + abs(len(ea) - len(eb))
    return [("", "differs", f"{n} wisdom entries differ (other FFTW plans)")]


TEXT = {".toml", ".json", ".csv", ".txt", ".dat", ".md", ".xdmf", ".xmf", ".stdout", ".stderr", ".log"}
EXISTENCE_ONLY = {".png", ".pdf", ".svg", ".lock"}


def compare_file(pa, pb, tol, roots_a, roots_b):
    """(status, [(item, status, detail)]) of one file present in both records."""
    suffix = pa.suffix.lower()
    if suffix in EXISTENCE_ONLY:
        return "identical", [("", "identical", "exists; contents not compared")]
    if suffix in (".h5", ".hdf5", ".h5md"):
        items = compare_h5(pa, pb, tol, roots_a, roots_b)
    elif suffix in (".npy", ".npz"):
        items = compare_npy(pa, pb, tol)
    elif suffix in (".pt", ".pth"):
        items = compare_torch(pa, pb, tol, roots_a, roots_b)
    elif suffix in TEXT:
        items = compare_text(pa, pb, roots_a, roots_b)
    elif suffix == ".pkl":
        items = compare_wisdom(pa, pb)
    else:
        same = pa.read_bytes() == pb.read_bytes()
        items = [("", "identical" if same else "differs", "" if same else "bytes")]
    statuses = {s for _, s, _ in items}
    if statuses & {"differs", "missing", "extra"}:
        return "differs", items
    return ("within" if "within" in statuses else "identical"), items


def _roots(record_dir):
    """Folders of a record whose paths appear in its outputs (the record, the source tree, cwd)."""
    roots = [str(record_dir.resolve())]
    try:
        man = json.loads((record_dir / "manifest.json").read_text())
        roots += [man.get("out") or "", man.get("src") or ""]
    except (OSError, ValueError):
        pass
    return [r for r in dict.fromkeys(roots) if r]


def _scene_of(rel):
    """The scene a record's file belongs to (DIR/<scene>/..., _logs/<scene>.*, _scenes/<scene>.toml)."""
    parts = Path(rel).parts
    return parts[1].split(".")[0] if parts[0] in ("_logs", "_scenes") and len(parts) > 1 else parts[0]


def _files(record_dir, scenes="*"):
    return sorted(rel for rel in (str(p.relative_to(record_dir)) for p in record_dir.rglob("*")
                                  if p.is_file() and p.name != "manifest.json")
                  if fnmatch.fnmatch(_scene_of(rel), scenes))


def compare(base, new, tol, verbose=False, scenes="*"):
    base, new = Path(base), Path(new)
    for label, p in (("BASE", base), ("NEW", new)):
        if not p.is_dir():
            raise Bad(f"{label} {p}: not a folder; allowed: a folder written by `shipped_outputs.py record`")
    roots_a, roots_b = _roots(base), _roots(new)
    fa, fb = _files(base, scenes), _files(new, scenes)
    if not fa and not fb:
        raise Bad(f"--scenes {scenes!r} matches no file of {base} or {new}; allowed: a glob of recorded scene names")
    counts = {"identical": 0, "within": 0, "differs": 0, "missing": 0, "extra": 0}
    for rel in sorted(set(fa) | set(fb)):
        if rel not in fb:
            print(f"{rel}: missing in NEW")
            counts["missing"] += 1
            continue
        if rel not in fa:
            print(f"{rel}: extra in NEW")
            counts["extra"] += 1
            continue
        try:
            status, items = compare_file(base / rel, new / rel, tol, roots_a, roots_b)
        except Exception as exc:  # noqa: BLE001 - a damaged or unreadable output is a difference, not a crash
            status, items = "differs", [("", "differs", f"unreadable: {type(exc).__name__}: {str(exc)[:120]}")]
        counts[status] += 1
        n_items = len(items)
        if status == "identical":
            note = f" ({n_items} items)" if n_items > 1 else (f" ({items[0][2]})" if items[0][2] else "")
            print(f"{rel}: identical{note}")
        else:
            print(f"{rel}: {status}")
        for item, st, detail in items:
            if st != "identical" or (verbose and n_items > 1):
                print(f"    {item or '(file)'}: {st}" + (f": {detail}" if detail else ""))
    _compare_manifests(base, new, counts, scenes)
    total = sum(counts.values())
    note = f" (tolerance rtol {tol.rtol:g}, atol {tol.atol:g}: {tol.reason})" if not tol.bitwise else ""
    ok = counts["differs"] == counts["missing"] == counts["extra"] == 0
    print(f"{'SAME' if ok else 'DIFFERENT'}: {total} files, {counts['identical']} identical, {counts['within']} "
          f"within tolerance{note}, {counts['differs']} differ, {counts['missing']} missing, {counts['extra']} extra")
    return 0 if ok else 1


def _compare_manifests(base, new, counts, scenes="*"):
    ma, mb = (base / "manifest.json", new / "manifest.json")
    if not (ma.is_file() and mb.is_file()):
        if ma.is_file() != mb.is_file():
            print(f"manifest.json: {'missing' if ma.is_file() else 'extra'} in NEW")
            counts["missing" if ma.is_file() else "extra"] += 1
        return
    try:
        sa, sb = (json.loads(m.read_text()).get("scenes", {}) for m in (ma, mb))
    except ValueError as exc:
        print(f"manifest.json: differs: unreadable ({exc})")
        counts["differs"] += 1
        return
    pick, pick_b = ({n: {k: e.get(k) for k in MANIFEST_SCENE_KEYS} for n, e in m.items() if fnmatch.fnmatch(n, scenes)}
                    for m in (sa, sb))
    if pick == pick_b:
        print("manifest.json: identical (scenes, reductions, exit codes)")
        counts["identical"] += 1
    else:
        bad = sorted(n for n in set(pick) | set(pick_b) if pick.get(n) != pick_b.get(n))
        print(f"manifest.json: differs: scenes {', '.join(bad)} (reduction or exit code)")
        counts["differs"] += 1


# --------------------------------------------------------------------------- command line

class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"shipped_outputs: error: {message.splitlines()[0]}\n")


def _nonneg(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; allowed: a number >= 0") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}; allowed: a finite number >= 0")
    return v


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer; allowed: an integer >= 1") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r}; allowed: an integer >= 1")
    return v


def build_parser():
    p = _Parser(prog="shipped_outputs.py", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    r = sub.add_parser("record", help="run the reduced shipped scenes into a folder")
    r.add_argument("--out", required=True, help="new or empty folder, outside the source tree")
    r.add_argument("--scenes", default="*", help="glob of scene names in cases/ (default all)")
    r.add_argument("--src", default=str(ROOT), help="source tree whose code and cases/ run (default this checkout)")
    r.add_argument("--python", default=sys.executable, help="interpreter with the dependencies (default this one)")
    r.add_argument("--label", default="", help="what the source tree is (e.g. a commit), kept in manifest.json")
    r.add_argument("--timeout", type=_positive_int, default=900, help="seconds per command (default 900)")
    c = sub.add_parser("compare", help="compare two recorded folders")
    c.add_argument("base")
    c.add_argument("new")
    c.add_argument("--rtol", type=_nonneg, default=0.0, help="accepted relative difference (default 0: bitwise)")
    c.add_argument("--atol", type=_nonneg, default=0.0, help="accepted absolute difference (default 0)")
    c.add_argument("--reason", default="", help="why the tolerance is right (required with --rtol/--atol)")
    c.add_argument("--scenes", default="*", help="glob of the scene names compared (default all)")
    c.add_argument("-v", "--verbose", action="store_true", help="list identical items too")
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        if args.command == "record":
            return record(args.out, args.scenes, args.src, args.python, args.timeout, args.label)
        if (args.rtol or args.atol) and not args.reason.strip():
            raise Bad("--rtol/--atol need --reason; allowed: a sentence saying why the arithmetic changed")
        return compare(args.base, args.new, Tolerance(args.rtol, args.atol, args.reason), args.verbose,
                       args.scenes)
    except Bad as exc:
        print(f"shipped_outputs: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"shipped_outputs: error: {exc.filename or ''}: {exc.strerror or exc}; allowed: readable/writable "
              "folders", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
