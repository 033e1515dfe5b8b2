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


def run_scene(scene, outdir, progress=True):
    """Run every stage the scene names; returns the paths written."""
    outdir = Path(outdir)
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
