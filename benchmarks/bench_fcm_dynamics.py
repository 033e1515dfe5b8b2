"""Throughput of the FCM dynamics at phi_B = 0.4 with walls, with and without stresslets.

    python benchmarks/bench_fcm_dynamics.py [--sizes 300 1000 3000 6875] [--steps-per-strain S]

For each N a channel with H_y = 20a and L_x = L_z chosen for phi_B = 0.4 (the
paper's 30a x 40a x 60a for N = 6875) starts from the random state and takes a few
steps after two warm-up steps (Numba compiled, FFTW planned). Reported: particle-
steps per second, mobility solves per step, CG iterations per solve and the cost
split per step (spreading = envelope weights + spreading, transforms = FFTs,
y-solve = the y boundary-value problems and wall correction, interpolation, CG
vector work and the rest of the solve (total minus the four phases), contacts =
neighbour list + Eq. 1 + guard). The projected wall time of
the paper's monodisperse run (600 strains, U_z = 1.28, h = 20a) is

    T = 600 (h / U_z) / dt  x  (solves per step in steady flow)  x  (seconds per solve at N = 6875),

with the steady solves-per-step factor taken from a recorded small run (the
benchmark's own steps start contact-free). Writes benchmarks/results/fcm_dynamics.md.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np

from particles.dynamics import SimConfig, State, Stepper, default_mobility
from particles.initial import composition, random_start

RESULTS = Path(__file__).resolve().parent / "results"
PHASES = {"spreading": ("weights", "spread"), "transforms": ("fft",),
          "y-solve": ("green", "wall_correction"), "interpolation": ("interpolate",)}


def geometry(n):
    if n == 6875:
        return 30.0, 40.0, 60.0
    ly = 20.0
    side = math.sqrt(n * 4.0 / 3.0 * math.pi / (0.4 * ly))
    return side, ly, side


def measure(n, stresslets, steps):
    lx, ly, lz = geometry(n)
    eff = ("walls", "contact", "stresslets") if stresslets else ("walls", "contact")
    cfg = SimConfig(lx=lx, ly=ly, lz=lz, f_d=0.0288, dt=4e-3, effects=eff)
    comp = composition(lx, ly, lz, 0.4)
    pos = random_start(comp, cfg.lengths, True, seed=0)
    stepper = Stepper(cfg, comp.radii, default_mobility(cfg, comp.radii))
    state = State(positions=pos, images=np.zeros(pos.shape, np.int64))
    ev = stepper.evaluate(state.positions)
    for _ in range(2):
        ev = stepper.advance(state, ev)
    stepper.mobility_timings.clear()
    for key in stepper.timers:
        stepper.timers[key] = 0.0
    solves0, cg0, sub0 = stepper.solves, stepper.cg_iterations, state.substeps
    t0 = time.perf_counter()
    for _ in range(steps):
        ev = stepper.advance(state, ev)
    wall = time.perf_counter() - t0
    solves = stepper.solves - solves0
    split = {k: sum(stepper.mobility_timings.get(p, 0.0) for p in ps) / steps for k, ps in PHASES.items()}
    split["cg"] = stepper.mobility_timings.get("total", 0.0) / steps - sum(split.values())
    split["contacts"] = (stepper.timers["contacts"] + stepper.timers["guard"]) / steps
    return dict(n=comp.n, stresslets=stresslets, wall=wall, steps=steps, solves=solves,
                rate=comp.n * steps / wall, per_solve=wall / solves,
                cg=(stepper.cg_iterations - cg0) / solves, split=split,
                grid=(stepper.mobility.grid.nx, stepper.mobility.grid.ny, stepper.mobility.grid.nz),
                substeps=state.substeps - sub0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000, 6875])
    ap.add_argument("--steps-per-strain-factor", type=float, default=3.5,
                    help="mobility solves per step over the recorded 60-strain small_mono_fcm run (288856 / 82649)")
    args = ap.parse_args()
    rows = []
    for n in args.sizes:
        for st in (False, True):
            steps = 10 if n <= 1000 else 2
            r = measure(n, st, steps)
            rows.append(r)
            print(f"N={r['n']:5d} stresslets={st!s:5} {r['rate']:9.1f} particle-steps/s "
                  f"{r['per_solve']:.3f} s/solve cg/solve {r['cg']:.1f}", flush=True)
    threads = os.environ.get("NUMBA_NUM_THREADS", "default")
    lines = ["# FCM dynamics throughput", "",
             f"Command: `NUMBA_NUM_THREADS={threads} python benchmarks/bench_fcm_dynamics.py "
             f"--sizes {' '.join(map(str, args.sizes))}`", "",
             "phi_B = 0.4, walls, contact on, dt = 4e-3, grid spacing a/3, CG tol 1e-2 (warm-started).",
             "Steps timed after two warm-up steps from the random start (few contacts: about 1 solve per step).",
             "Cost split in seconds per step; cg = the rest of the mobility solve (CG vector work, assembly).",
             "A warm-started stresslet solve costs two Stokes solves even at 0 CG iterations (the guess is applied once).", "",
             "| N | stresslets | grid | particle-steps/s | s/solve | solves/step | CG it/solve | spreading | transforms | y-solve | interpolation | cg | contacts |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s = r["split"]
        lines.append(f"| {r['n']} | {'yes' if r['stresslets'] else 'no'} | {'x'.join(map(str, r['grid']))} | "
                     f"{r['rate']:.1f} | {r['per_solve']:.3f} | {r['solves'] / r['steps']:.2f} | {r['cg']:.1f} | "
                     + " | ".join(f"{s[k]:.4f}" for k in ("spreading", "transforms", "y-solve", "interpolation", "cg", "contacts"))
                     + " |")
    paper = [r for r in rows if r["n"] == 6875]
    if paper:
        lines += ["", "## Projected wall time of the paper's monodisperse run", "",
                  f"600 strains x (h / U_z = 20 / 1.28) / dt = {600 * 20 / 1.28 / 4e-3:.3g} steps, "
                  f"x {args.steps_per_strain_factor} steady solves per step (guard subdivisions):", ""]
        for r in paper:
            t = 600 * 20 / 1.28 / 4e-3 * args.steps_per_strain_factor * r["per_solve"]
            lines.append(f"- stresslets {'yes' if r['stresslets'] else 'no'}: {r['per_solve']:.2f} s/solve -> "
                         f"{t:.3g} s = {t / 86400:.0f} days on this machine")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fcm_dynamics.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
