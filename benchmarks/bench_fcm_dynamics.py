"""Throughput of the FCM dynamics at phi_B = 0.4 with walls, with and without stresslets.

    python benchmarks/bench_fcm_dynamics.py [--sizes 300 1000 3000 6875] [--compare-n 300]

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

with the steady solves-per-step factor measured on a developed dense state: a
channel of --compare-n spheres is first run for 2 strain units (IMEX), then each
contact scheme (explicit AB2 with the stiffness rule, IMEX SBDF2) continues from
that same state for 0.5 strain units; reported are solves per strain, seconds per
strain and their ratio, the Newton and CG work of the IMEX step and the closest
approaches. Writes benchmarks/results/fcm_dynamics.md.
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


def measure(n, stresslets, steps, scheme="imex"):
    lx, ly, lz = geometry(n)
    eff = ("walls", "contact", "stresslets") if stresslets else ("walls", "contact")
    cfg = SimConfig(lx=lx, ly=ly, lz=lz, f_d=0.0288, dt=4e-3, effects=eff, contact_scheme=scheme)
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


def compare_schemes(n, develop=2.0, span=0.5):
    """Explicit AB2 vs IMEX from the same developed state (monopoles, dt = 4e-3)."""
    import dataclasses

    lx, ly, lz = geometry(n)
    cfg = SimConfig(lx=lx, ly=ly, lz=lz, f_d=0.0288, dt=4e-3, effects=("walls", "contact"))
    comp = composition(lx, ly, lz, 0.4)
    mob = default_mobility(cfg, comp.radii)
    stepper = Stepper(cfg, comp.radii, mob)
    state = State(positions=random_start(comp, cfg.lengths, True, seed=0),
                  images=np.zeros((comp.n, 3), np.int64))
    ev = stepper.evaluate(state.positions)
    while state.strain < develop:
        ev = stepper.advance(state, ev)
    start = state.positions.copy()
    out = {}
    for scheme in ("explicit", "imex"):
        st = Stepper(dataclasses.replace(cfg, contact_scheme=scheme), comp.radii, mob)
        s = State(positions=start.copy(), images=np.zeros((comp.n, 3), np.int64))
        e = st.evaluate(s.positions)
        t0 = time.perf_counter()
        while s.strain < span:
            e = st.advance(s, e)
        wall = time.perf_counter() - t0
        out[scheme] = dict(steps=s.step, substeps=s.substeps, strain=s.strain, wall=wall,
                           solves_per_step=(st.solves - 1) / s.step,
                           solves_per_strain=(st.solves - 1) / s.strain, s_per_strain=wall / s.strain,
                           newton=st.newton_iterations / max(s.substeps, 1),
                           cg=st.newton_cg_iterations / max(st.newton_iterations, 1),
                           contacts=e.contacts, min_pair=st.min_pair, min_wall=st.min_wall,
                           timers={k: v / s.step for k, v in st.timers.items()})
    return comp.n, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000, 6875])
    ap.add_argument("--compare-n", type=int, default=300)
    args = ap.parse_args()
    n_cmp, cmp = compare_schemes(args.compare_n)
    for k, v in cmp.items():
        print(k, v, flush=True)
    factor = cmp["imex"]["solves_per_step"]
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
             "phi_B = 0.4, walls, contact on, dt = 4e-3, grid spacing a/3, CG tol 1e-2 (warm-started), IMEX contacts.",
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
    ex, im = cmp["explicit"], cmp["imex"]
    lines += ["", f"## Contact schemes on a developed state (N = {n_cmp}, H_y = 20a, monopoles, dt = 4e-3)", "",
              f"After 2 strain units from the random start, each scheme runs {im['strain']:.2f} strain units "
              "from the same positions.", "",
              "| scheme | steps | solves/step | solves/strain | s/strain | Newton it/step | CG it/Newton | contacts | min r/2abar | min d/a |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in cmp.items():
        lines.append(f"| {name} | {v['steps']} | {v['solves_per_step']:.2f} | {v['solves_per_strain']:.0f} | "
                     f"{v['s_per_strain']:.2f} | {v['newton']:.2f} | {v['cg']:.1f} | {v['contacts']} | "
                     f"{v['min_pair']:.5f} | {v['min_wall']:.5f} |")
    lines += ["", f"Ratio explicit / IMEX: {ex['solves_per_strain'] / im['solves_per_strain']:.2f} in solves per strain, "
              f"{ex['s_per_strain'] / im['s_per_strain']:.2f} in seconds per strain (same run). "
              f"IMEX Newton + guard: {im['timers']['guard']:.4f} s per step against "
              f"{im['timers']['mobility']:.4f} s of mobility solves."]
    paper = [r for r in rows if r["n"] == 6875]
    if paper:
        lines += ["", "## Projected wall time of the paper's monodisperse run", "",
                  f"600 strains x (h / U_z = 20 / 1.28) / dt = {600 * 20 / 1.28 / 4e-3:.3g} steps, "
                  f"x {factor:.2f} solves per step (IMEX on the developed state above):", ""]
        for r in paper:
            t = 600 * 20 / 1.28 / 4e-3 * factor * r["per_solve"]
            lines.append(f"- stresslets {'yes' if r['stresslets'] else 'no'}: {r['per_solve']:.2f} s/solve -> "
                         f"{t:.3g} s = {t / 86400:.0f} days on this machine")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fcm_dynamics.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
