"""Lubrication: what accuracy costs (work-precision of the coupled GMRES) and how exact the table is.

    python benchmarks/bench_lubrication.py [--sizes 95 300] [--quick]

1. Work-precision of `Mobility(..., lubrication=True)` at a dense random start (phi_B = 0.4, walls,
   stresslets): for GMRES tolerances 1e-2 ... 1e-8 (stresslet CG at 1e-9, so that the GMRES alone
   sets the error) and for the dynamics' setting (CG tol 1e-2, the GMRES asked no more than the CG),
   preconditioned and plain: GMRES iterations, seconds per solve and the largest velocity and
   rotation-rate errors against a reference at GMRES and CG tolerance 1e-10.
2. Tabulation: at the geometric mid-points between the table's gaps (below the taper), this FCM's
   resistance solved afresh plus the interpolated correction, against the exact resistance; the
   error left is the table's (interpolation in log gap) alone: squeeze, sliding and counter-rotation
   of a pair, wall normal.

Writes out/benchmarks/lubrication.md and lubrication.json (harness.record); its ratios, per N: the
dynamics setting's seconds per solve with the plain GMRES over those preconditioned (what the
near-field preconditioner buys, both timed in the same run).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from harness import command, parser, record
from machine import machine, results_dir
from particles import Box, Mobility
from particles.motion.initial import composition, random_start
from particles.near_field.lubrication import (GAP_TAPER, TABLE_GAPS, Correction, exact_table_data, fcm_table_data,
                                   tangential_modes)

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--quick"]
TOLS = (1e-2, 1e-3, 1e-4, 1e-6, 1e-8)


def scene(n_target, seed=3):
    """A walled box at phi_B = 0.4 with about n_target unit spheres, from the random start."""
    side = (n_target * 4.0 / 3.0 * np.pi / 0.4) ** (1.0 / 3.0)
    comp = composition(side, side, side, 0.4, "monodisperse", 1.0, 0.5)
    box = np.array([side, side, side])
    return Box(side, side, side), comp.radii, random_start(comp, box, True, seed=seed)


def solve(box, radii, pos, forces, cg_tol, gmres_tol, preconditioned=True, repeat=2):
    """The coupled solve, best of ``repeat``, each on a fresh mobility: a mobility keeps its last answer
    and starts the next solve from it (lubrication_velocity_start, the warm inner CGs), so a second solve
    of the same positions on the same object would time a solve that is already converged."""
    best = np.inf
    for _ in range(repeat):
        mob = Mobility(box, radii, grid_spacing=1 / 3, stresslets=True, tol=cg_tol, lubrication=True,
                       lubrication_tol=gmres_tol, lubrication_preconditioner=preconditioned, planner="FFTW_ESTIMATE",
                       max_iter=400)
        t = time.perf_counter()
        res = mob.solve(pos, forces, body_force=(0.0, 0.0, 0.0288))
        best = min(best, time.perf_counter() - t)
    return res, best


def work_precision(sizes, lines, measured):
    lines += ["## Work-precision of the coupled solve", "",
              "Dense random start (phi_B = 0.4, walls, grid a/3, stresslets), random unit-variance forces plus the "
              "driving force; reference: GMRES and stresslet CG at 1e-10. 'GMRES tol' rows: stresslet CG at 1e-9, "
              "so the GMRES tolerance sets the error; 'dynamics' rows: CG at 1e-2, the GMRES asked 1e-2 (no finer "
              "than the mobility). Errors: max |V - V_ref| / max |V_ref|, the same for the rotation rates. Seconds: "
              "best of two solves.", "",
              "| N | pairs in range | setting | preconditioned | GMRES it | s/solve | velocity error | rotation error |",
              "|---|---|---|---|---|---|---|---|"]
    for n in sizes:
        box, radii, pos = scene(n)
        forces = np.random.default_rng(0).normal(size=(len(radii), 3))
        ref, _ = solve(box, radii, pos, forces, 1e-10, 1e-10, repeat=1)
        from particles.near_field.lubrication import LubricationOperator

        npairs = len(LubricationOperator(pos, radii, box.lengths, True).pairs)
        vmax, wmax = np.abs(ref.velocities).max(), np.abs(ref.rotations).max()
        rows = [(f"GMRES tol {t:g}", 1e-9, t) for t in TOLS] + [("dynamics (CG 1e-2)", 1e-2, 1e-2)]
        for label, cg, gm in rows:
            for pc in (True, False):
                res, sec = solve(box, radii, pos, forces, cg, gm, pc)
                ev = np.abs(res.velocities - ref.velocities).max() / vmax
                ew = np.abs(res.rotations - ref.rotations).max() / wmax
                lines.append(f"| {len(radii)} | {npairs} | {label} | {'yes' if pc else 'no'} | "
                             f"{res.lubrication_iterations} | {sec:.3f} | {ev:.1e} | {ew:.1e} |")
                measured.append(dict(n=len(radii), pairs=npairs, setting=label, preconditioned=pc,
                                 gmres=int(res.lubrication_iterations), seconds=sec, velocity_error=ev, rotation_error=ew))
                print(lines[-1], flush=True)
    lines.append("")


def tabulation(lines, lam=1.0):
    corr = Correction()
    g = TABLE_GAPS[TABLE_GAPS < GAP_TAPER]
    mid = np.sqrt(g[:-1] * g[1:])
    fresh = fcm_table_data(mid, lam)
    exact = exact_table_data(mid, lam)
    q = tangential_modes(mid)
    proj = lambda m: np.einsum("gki,gkl,glj->gij", q, m, q)  # noqa: E731
    fcm_t, ex_t = proj(fresh["pair_tangential_fcm"][0]), proj(exact["pair_tangential_exact"][0])
    x = np.log(mid)
    tang = corr._tan[0](x)                       # the interpolated correction, before the PSD part
    err = {
        "pair squeeze": (fresh["pair_fcm"][0] + corr._pair[0](x)) / exact["pair_exact"][0] - 1.0,
        "pair counter-rotation": (fcm_t[:, 0, 0] + tang[:, 0, 0]) / ex_t[:, 0, 0] - 1.0,
        "pair sliding": (fcm_t[:, 1, 1] + tang[:, 1, 1]) / ex_t[:, 1, 1] - 1.0,
        "wall normal": (fresh["wall_fcm"][0] + corr._wall[0](x)) / exact["wall_exact"] - 1.0,
    }
    lines += ["## Tabulation error", "",
              f"Equal spheres, grid a/3, the committed table ({len(TABLE_GAPS)} gaps, 1e-3 to 1.5 a, cubic in log gap). "
              f"At the {len(mid)} geometric mid-points between its gaps below {GAP_TAPER} a (where the correction is "
              "whole): this FCM solved afresh plus the interpolated correction, against the exact resistance.", "",
              "| mode | max relative error | at gap / a | mean |absolute| relative error |",
              "|---|---|---|---|"]
    for name, e in err.items():
        k = int(np.argmax(np.abs(e)))
        lines.append(f"| {name} | {e[k]:+.1e} | {mid[k]:.3g} | {np.abs(e).mean():.1e} |")
    lines.append("")


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--sizes", type=int, nargs="*", default=[95, 300])
    ap.add_argument("--quick", action="store_true", help="N = 95 only")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    sizes = [95] if args.quick else args.sizes
    lines = ["# Lubrication: work-precision and tabulation", "",
             f"Command: `{command('lubrication', argv)}`; {machine()}, "
             f"{time.strftime('%Y-%m-%d %H:%M')}.", ""]
    tabulation(lines)
    rows = []
    work_precision(sizes, lines, rows)
    text = "\n".join(lines) + "\n"
    print(text)
    dyn = {(r["n"], r["preconditioned"]): r["seconds"] for r in rows if r["setting"].startswith("dynamics")}
    ratios = {f"N = {n}, dynamics setting: plain GMRES s / preconditioned s": dyn[n, False] / dyn[n, True]
              for n, pc in dyn if pc and (n, False) in dyn}
    record("lubrication", ratios=ratios, values={"rows": rows}, markdown=text, results=RESULTS, argv=argv)


if __name__ == "__main__":
    main()
