"""[learn] stage: MOR-Physics operator learning of sigma22 from u_z (inverse.mor, paper Sec. 6).

Used by ``suspflow run`` and ``suspflow learn mor``. The keys are the fields of
``inverse.mor.MORSettings`` (defaults, bounds and docs are taken from it) plus the data:
``input`` (profiles files; empty: the profiles of the scene's previous stage) and
``test`` (files held out entirely, e.g. another scene, for generalisation). Writes the
model (``.pt``, reloadable without training), a figure like the paper's Figs. 22-27 (test
profiles at four strains, learned against true coloured by y) and returns the RMSEs.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from .. import phi_route
from inverse.mor_settings import MORSettings

from ..params import keys
from ..resources import check_device
from ..schema import Key, with_defaults


SCHEMA = {
    "method": Key(str, default="mor", choices=("mor",), doc="operator learning method"),
    "input": Key(list, default=[], item=str, doc="training profiles files (empty: the previous stage's profiles)"),
    "test": Key(list, default=[], item=str, doc="profiles files held out entirely (generalisation)"),
    "device": Key(str, default="cpu", choices=("cpu", "cuda")),
    "threads": Key(int, default=1, lo=1, hi=256, doc="torch CPU threads"),
    **keys(MORSettings),
}


def settings_from(opts):
    from inverse.mor_settings import MORSettings

    kw = {f.name: opts[f.name] for f in dataclasses.fields(MORSettings) if f.name in opts and opts[f.name] is not None}
    for key in ("split", "window", "inputs"):
        if key in kw:
            kw[key] = tuple(kw[key])
    return MORSettings(**kw)


def memory_estimate(opts):
    """(bytes, what) training a MOR-Physics operator with these [learn] options needs at least: the
    two pointwise networks h and g (depth hidden width x width layers each) as weights, gradients and
    the two Adam moments, and the activations of a batch (inverse.memory.mor_bytes)."""
    from inverse.memory import mor_bytes

    opts = with_defaults(SCHEMA, opts)
    width, depth, n_y, batch = (int(opts[k]) for k in ("width", "depth", "n_y", "batch"))
    need, params = mor_bytes(width, depth, n_y, batch or 1, opts["dtype"])
    return need, f"{params:.3g} weights (width {width}, depth {depth}, {opts['dtype']})"


def check_learn_memory(opts, fail):
    """Call ``fail(message)`` when training would not fit in this machine's memory."""
    from ..resources import memory_problem

    problem = memory_problem(*memory_estimate(opts), "a smaller width or depth")
    if problem:
        fail(problem)


def validate(scene):
    from inverse.mor_settings import MORError

    l = scene["learn"]
    check_device(scene, "learn", l["device"])
    systems = {}
    for key in ("input", "test"):
        for path in l[key]:
            if not phi_route.resolve_path(scene.path, path).is_file():
                raise scene.error("learn", key, l[key], "a list of existing profiles files")
            from ._inputs import load_input

            prof = load_input(scene, "learn", key, l[key], phi_route.resolve_path(scene.path, path))
            systems.setdefault(key, []).append((path, system_of(prof)))
    if systems.get("input"):
        like = systems["input"][0][1]
        for key, found in systems.items():
            for path, got in found:
                if not same_system(got, like):
                    raise scene.error("learn", key, l[key], f"files of the training data's system ({_describe(like)}; "
                                      f"{path}: {_describe(got)})")
    if not l["input"] and not any(s in scene.stages for s in ("data", "sbm", "particles")):
        raise scene.error("learn", "input", l["input"], "profiles files, or a [data], [sbm] or [particles] stage before it")
    try:
        settings_from(l).validate()
    except MORError as exc:
        key = str(exc).split(" = ")[0].replace("mor: ", "")
        raise scene.error("learn", key, l.get(key), str(exc).split("allowed: ")[-1]) from None
    from ..schema import SceneError

    def fail(msg):
        raise SceneError(f"{scene.path}: [learn] {msg}")
    check_learn_memory(l, fail)


def _check_fields(prof, settings, species, path):
    """The fields training needs (u_z for the inputs u and shear, phi for phi, and sigma22), named
    before anything about the window: phi-only data lack u_z and sigma22 altogether."""
    from inverse.mor_settings import MORError

    species = species or (("large", "small") if prof.bidisperse() else ("all",))
    need = (["u_z"] if {"u", "shear"} & set(settings.inputs) else []) + (["phi"] if "phi" in settings.inputs else [])
    need.append("sigma22")
    missing = [f for f in need if not all(prof.has(f, sp) for sp in species if sp in prof.species)]
    if missing:
        have = ", ".join(sorted({n for sp in prof.species for n in prof.fields.get(sp, {})})) or "none"
        raise MORError(f"{path}: has no {' and no '.join(missing)} (fields: {have}); allowed: profiles with "
                       f"{', '.join(need)}, e.g. from `suspflow forward` or a particle run's profiles.h5 "
                       "(a phi-only measurement trains no operator)")


def load_snapshots(paths, settings, species=None):
    from continuum.profiles import Profiles
    from inverse.mor import concatenate, snapshots_for

    parts = []
    for p in paths:
        prof = Profiles.load(p)
        _check_fields(prof, settings, species, p)
        parts.append(snapshots_for(prof, settings, species, name=str(p)))
    return concatenate(parts)


def learn(paths, opts, test_paths=(), progress=False, out=None):
    """Train on the files ``paths``; returns (MORModel, summary lines). Writes ``out`` (.pt) and its figure."""
    import time

    import torch

    from inverse.mor import train

    opts = with_defaults(SCHEMA, opts)
    settings = settings_from(opts).validate()
    check_systems(paths, test_paths)
    snaps = load_snapshots(paths, settings)
    test = load_snapshots(test_paths, settings, snaps.species) if test_paths else None
    threads = torch.get_num_threads()
    torch.set_num_threads(int(opts["threads"]))
    bar = None
    if progress:
        from continuum.progress import progress_bar

        bar = progress_bar(settings.steps, tty_interval=0.1, desc="MOR-Physics", unit="step",
                           leave=not sys.stderr.isatty())

    def step(info):
        if bar is not None:
            bar.update(info["step"] - bar.n)
            bar.set_postfix(loss=f"{info['loss']:.2e}", validation=f"{info['validation']:.2e}")
    t0 = time.perf_counter()
    try:
        model = train(snaps, settings, test=test, device=opts["device"], progress=step)
    finally:
        torch.set_num_threads(threads)
        if bar is not None:
            bar.close()
    r = model.report
    sp = ", ".join(model.species)

    def fmt(v):
        return "/".join(f"{x:.4f}" for x in v) if v is not None else "-"
    lines = [f"MOR-Physics ({sp}): {r['n_train']} train / {r['n_validation']} validation / {r['n_test']} test snapshots "
             f"from {len(paths)} file(s); width {settings.width}, depth {settings.depth}, "
             f"{'residual' if settings.residual else 'plain'} ELU, {settings.steps} steps, {settings.dtype}",
             f"RMSE / sigma_w ({sp}): train {fmt(r['train_rmse'])}, validation {fmt(r['validation_rmse'])}, "
             f"test {fmt(r['test_rmse'])}" + (f", held out {fmt(r['heldout_rmse'])}" if "heldout_rmse" in r else ""),
             f"best validation at step {r['best_step']}; training {r['seconds']:.1f} s "
             f"({time.perf_counter() - t0:.1f} s in all, {r['threads']} thread(s), {r['device']})"]
    if out is not None:
        from continuum.files import atomic_path

        from ..plots import plot_operator

        out = Path(out)
        png = out.with_suffix(".png")
        held = test if test is not None else None
        figsnaps = held if held is not None else snaps
        idx = np.arange(figsnaps.x.shape[0]) if held is not None else np.asarray(
            [i for i, g in enumerate(snaps.gamma) if g in set(r["test_gamma"])])
        with atomic_path(out, png) as (tmp, tmp_png):                 # the model and its figure, or neither
            model.save(tmp)
            plot_operator(model, figsnaps, idx, tmp_png,
                          title="held-out data" if held is not None else "test snapshots")
        lines.append(f"wrote {out} and {png}")
    return model, lines


def run(scene, out, progress=True, input_path=None, **_):
    l = dict(scene["learn"])
    paths = [phi_route.resolve_path(scene.path, p) for p in l["input"]] or [input_path]
    tests = [phi_route.resolve_path(scene.path, p) for p in l["test"]]
    _, lines = learn(paths, l, tests, progress, out)
    return lines


def system_of(prof):
    """What one operator is learned for: the suspension's kind, a_S / a_L (bidisperse) and the
    wall shear stress sigma_w of the channel."""
    bi = prof.bidisperse()
    ratio = prof.radius("small") / prof.radius("large") if bi else None
    return ("bidisperse" if bi else "monodisperse"), ratio, float(prof.attrs.get("sigma_w") or 1.0)


def same_system(a, b):
    """Whether two system_of values agree (kind exactly, a_S / a_L and sigma_w to rounding)."""
    close = lambda x, y: abs(x - y) <= 1e-9 * max(abs(x), abs(y), 1e-300)  # noqa: E731
    return a[0] == b[0] and (a[1] is None or close(a[1], b[1])) and close(a[2], b[2])


def _describe(system):
    kind, ratio, sw = system
    return kind + (f", a_S/a_L = {ratio:g}" if ratio is not None else "") + f", sigma_w = {sw:g}"


def check_systems(paths, test_paths=()):
    """Every training file (``paths``) and held-out file (``test_paths``) of the first file's system
    (system_of); else a one-line MORError naming the file and both systems."""
    from continuum.profiles import Profiles
    from inverse.mor import MORError

    like = None
    for held_out, group in ((False, paths), (True, test_paths)):
        for p in group:
            got = system_of(Profiles.load(p))
            if like is None:
                like = got
            elif not same_system(got, like):
                raise MORError(f"{p}{' (held-out data)' if held_out else ''}: another system ({_describe(got)}); "
                               f"allowed: data of the training data's system ({_describe(like)})")
