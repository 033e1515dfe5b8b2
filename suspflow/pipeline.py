"""Run what a scene names, in order, and nothing else.

Each stage writes into the output folder; a later stage that needs profiles
(e.g. [recover]) takes those of the last earlier stage that produced them.
"""

from __future__ import annotations

import inspect
from pathlib import Path

from .scenes import stage_module

# Where each stage writes, relative to the run's output folder, and the profiles it leaves
# for the stages after it (None: it leaves none; [calibrate] writes a fitted scene).
OUTPUTS = {
    "data": ("data.h5", "data.h5"),
    "particles": ("particles", "particles/profiles.h5"),
    "sbm": ("sbm.h5", "sbm.h5"),
    "calibrate": ("calibrate.toml", None),
    "flux": ("flux.h5", "flux.h5"),
    "recover": ("recover.h5", "recover.h5"),
    "learn": ("learn.pt", None),
}


def run_stage(scene, name, out, progress=True, **kw):
    """Run one stage of a validated scene; returns its summary lines."""
    mod = stage_module(name)
    params = inspect.signature(mod.run).parameters
    kw = {k: v for k, v in kw.items() if k in params and v is not None}
    return mod.run(scene, Path(out), progress=progress, **kw)


#: Files of a particles run folder (the stage resumes from them, so an input there would be overwritten).
PARTICLE_FILES = ("trajectory.h5", "checkpoint.h5", "fftw_wisdom.pkl", "profiles.h5")
#: Stages that write a figure beside their output (OUT.png).
FIGURES = ("sbm", "flux", "recover", "learn")


def planned_outputs(scene, outdir):
    """[(path, what)] of every file ``run_scene`` will write into ``outdir``."""
    outdir = Path(outdir)
    out = []
    for name in scene.stages:
        target = outdir / OUTPUTS[name][0]
        if name == "particles":
            out += [(target / f, f"the [particles] stage's {f}") for f in PARTICLE_FILES]
            continue
        out.append((target, f"the [{name}] stage's output"))
        if name in FIGURES:
            out.append((target.with_suffix(".png"), f"the [{name}] stage's figure"))
        if name == "data" and scene["data"]["source"] == "sbm":
            from .stages.data import truth_path

            out.append((truth_path(target), "the [data] stage's truth"))
    return out


def scene_inputs(scene):
    """[(path, what)] of the files a scene reads: the scene itself and every key that names an
    existing file (as written, or relative to the scene's folder)."""
    from .phi_route import resolve_path

    found = [(scene.path, "the scene")]
    for section, keys in scene.sections.items():
        for key, value in keys.items():
            for v in (value if isinstance(value, list) else [value]):
                if not isinstance(v, str) or not v.strip():
                    continue
                for p in {resolve_path(scene.path, v), scene.path.parent / v}:
                    if p.is_file():
                        found.append((p, f"[{section}] {key}"))
    return found


def check_run_outputs(scene, outdir, label=None):
    """Before any work: ``outdir`` is (or can be made) a folder, every file the run writes there can
    be written, and none of them is the scene or one of its inputs (OutputPathError otherwise)."""
    from .outputs import OutputPathError, check_written, writable_folder

    outdir = Path(outdir)
    label = label or f"-o {outdir}"
    if outdir.exists() and not outdir.is_dir():
        raise OutputPathError(f"{label}: exists and is not a folder; allowed: a new or existing output folder")
    writable_folder(outdir / "x", label)
    if "particles" in scene.stages and (outdir / OUTPUTS["particles"][0]).exists() \
            and not (outdir / OUTPUTS["particles"][0]).is_dir():
        raise OutputPathError(f"{label}: {outdir / OUTPUTS['particles'][0]} (the [particles] stage's run folder) "
                              "is a file; allowed: an output folder without a file named particles")
    check_written(planned_outputs(scene, outdir), scene_inputs(scene), label)


def run_scene(scene, outdir, progress=True):
    """Run every stage the scene names; returns the paths written. The run holds ``outdir``
    (continuum.files.locked, the lock of a simulate or ensemble folder) while it runs: a second
    ``suspflow run`` on the same folder is refused in one line, and a killed run leaves no lock."""
    from continuum.files import hold

    from .outputs import OutputPathError

    outdir = Path(outdir)
    check_run_outputs(scene, outdir)
    made = not outdir.exists()
    try:
        holder = hold(outdir)
    except BlockingIOError:
        raise OutputPathError(f"{outdir}: another suspflow command (run, simulate or ensemble) is running in this "
                              "folder; allowed: wait for it to end, or another output folder") from None
    try:
        return _run_stages(scene, outdir, progress)
    except BaseException:
        if made and not any(outdir.iterdir()):
            outdir.rmdir()
        raise
    finally:
        holder.release()


def _run_stages(scene, outdir, progress):
    written = []
    last_profiles = None
    calibrated = truth = None
    for name in scene.stages:
        target, profiles = OUTPUTS[name]
        kw = {"calibrated": calibrated, "truth": truth}
        if name in ("calibrate", "flux", "recover", "learn") and not scene[name]["input"]:
            kw["input_path"] = last_profiles
        print(f"[{name}]")
        for line in run_stage(scene, name, outdir / target, progress=progress, **kw):
            print(f"  {line}")
        if profiles is not None and (outdir / profiles).exists():
            last_profiles = outdir / profiles
        if name == "calibrate":
            calibrated = outdir / target
        if name == "data" and scene["data"]["source"] == "sbm":
            from .stages.data import truth_path

            truth = truth_path(outdir / target)
            written.append(truth)
        written.append(outdir / target)
        png = (outdir / target).with_suffix(".png")
        if png.exists():
            written.append(png)
    return written
