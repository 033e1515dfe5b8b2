"""Shear-induced migration in the small FCM channels (paper Figs. 2 and 7, scaled down).

    python benchmarks/bench_fcm_migration.py [--scene cases/small_mono_fcm.toml]
        [--out out/small_mono_fcm] [--strain G] [--analyse-only] [--window W]

Runs (or resumes) the scene's [particles] stage into --out, then averages the
volume fraction over strain windows of width W, symmetrised about the centreline,
and reports the centreline value (|y - h| < 1 a), the wall layer (within 2 a of
a wall), the outer halves of the half-channels (|y - h| > h/2) and, for bidisperse runs, the large-particle share phi_L / phi there.
Writes out/benchmarks/fcm_migration_<scene>.md, .png and .json (harness.record: the window means
as values; no speed ratio, the physics is the result).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from particles.trajectory.averages import trajectory_profiles
from suspflow.scenes import load_scene

from harness import parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--scene", "cases/small_mono_fcm.toml", "--out", "out/benchmarks/fcm_migration_smallest",
            "--strain", "1", "--window", "0.5"]


def window_means(prof, species, width):
    phi = prof.field("phi", species)
    phi = 0.5 * (phi + phi[::-1])
    g = prof.gamma
    edges = np.arange(0.0, g[-1] + 1e-9, width)
    out = []
    for lo in edges:
        sel = (g >= lo) & (g < lo + width)
        if sel.sum() >= 1:
            out.append((lo, lo + width, phi[:, sel].mean(axis=1), int(sel.sum())))
    return out


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--scene", default="cases/small_mono_fcm.toml")
    ap.add_argument("--out", default=None)
    ap.add_argument("--strain", type=float, default=None)
    ap.add_argument("--analyse-only", action="store_true")
    ap.add_argument("--window", type=float, default=5.0)
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    scene = load_scene(args.scene)
    out = Path(args.out or f"out/{scene.name}")
    if not args.analyse_only:
        import time

        from suspflow.pipeline import run_stage

        t0 = time.perf_counter()
        summary = run_stage(scene, "particles", out, progress=True, strain=args.strain)
        summary.append(f"wall time of this invocation: {time.perf_counter() - t0:.0f} s")
        for line in summary:
            print(line)
    else:
        summary = []
    prof = trajectory_profiles(out / "trajectory.h5", dy=0.25)
    H = prof.y[-1] + prof.y[0]
    h = 0.5 * H
    centre = np.abs(prof.y - h) < 1.0
    wall = (prof.y < 2.0) | (prof.y > H - 2.0)
    outer = np.abs(prof.y - h) > 0.5 * h
    bi = prof.bidisperse()
    lines = [f"# Migration, {scene.name}", "",
             f"Command: `python benchmarks/bench_fcm_migration.py --scene {args.scene} --out {out}"
             + (f" --strain {args.strain:g}" if args.strain else "") + "`", "",
             f"Trajectory: {len(prof.gamma)} frames, strain {prof.gamma[0]:.2f} to {prof.gamma[-1]:.2f}; "
             f"H_y = {H:g} a, profiles symmetrised about y = h, windows of {args.window:g} strain.", "",
             "| strain window | frames | phi centre (abs(y-h) < 1) | phi wall layer (2 a) "
             "| phi outer halves (abs(y-h) > h/2) | phi mean |"
             + (" phi_L/phi centre | phi_L/phi wall layer |" if bi else ""),
             "|---|---|---|---|---|---|" + ("---|---|" if bi else "")]
    if summary:
        lines[4:4] = ["Run summary:", "", "```", *summary, "```", ""]
    wins = window_means(prof, "all", args.window)
    large = window_means(prof, "large", args.window) if bi else None
    values = []
    for k, (lo, hi, phi, nf) in enumerate(wins):
        row = (f"| {lo:g}-{hi:g} | {nf} | {phi[centre].mean():.4f} | {phi[wall].mean():.4f} "
               f"| {phi[outer].mean():.4f} | {phi.mean():.4f} |")
        if bi:
            pl = large[k][2]
            row += f" {pl[centre].mean() / phi[centre].mean():.4f} | {pl[wall].mean() / phi[wall].mean():.4f} |"
        lines.append(row)
        values.append(dict(window=[lo, hi], frames=nf, centre=phi[centre].mean(), wall=phi[wall].mean(),
                           outer=phi[outer].mean(), mean=phi.mean()))
    RESULTS.mkdir(parents=True, exist_ok=True)
    md = RESULTS / f"fcm_migration_{scene.name}.md"
    png = md.with_suffix(".png")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2 if bi else 1, figsize=(10 if bi else 5.5, 4), squeeze=False)
    for lo, hi, phi, _ in wins:
        axes[0, 0].plot(prof.y, phi, label=f"{lo:g}-{hi:g}")
    axes[0, 0].set_xlabel("y / a")
    axes[0, 0].set_ylabel("phi (symmetrised)")
    axes[0, 0].legend(title="strain", fontsize=7)
    if bi:
        for (lo, hi, phi, _), (_, _, pl, _) in zip(wins, large):
            axes[0, 1].plot(prof.y, np.divide(pl, phi, out=np.zeros_like(pl), where=phi > 1e-3), label=f"{lo:g}-{hi:g}")
        axes[0, 1].set_xlabel("y / a")
        axes[0, 1].set_ylabel("phi_L / phi")
    fig.suptitle(scene.name)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    lines += ["", f"![profiles]({png.name})"]
    record(md.stem, values={"windows": values, "summary": summary}, markdown="\n".join(lines), results=RESULTS,
           argv=argv, study="fcm_migration")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
