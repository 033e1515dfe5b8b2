"""Throughput of the FCM step on each backend: numba-CPU, torch-CPU, torch-CUDA (issue 13).

    python benchmarks/bench_backends.py                      # this machine's backends, N = 300 .. 6875
    python benchmarks/bench_backends.py --sizes 300 1000 --budget 120 --out /tmp/b.md
    python benchmarks/bench_backends.py --gpu-large 27500 55000   # with a GPU: larger N there too

One run per machine: every backend this machine has (torch-CUDA when torch sees a GPU, in
float64 and float32) steps the same channels, phi_B = 0.4 with walls, contacts (IMEX),
dt = 4e-3, grid spacing a/3, CG tol 1e-2 warm-started, with and without stresslets,
from the same random start (benchmarks/bench_fcm_dynamics.py's geometry: H_y = 20a and
L_x = L_z for phi_B = 0.4; the paper's 30a x 40a x 60a at N = 6875). Each measurement
takes two warm-up steps (Numba compiled, FFT plans and CUDA kernels made) and then times
steps until ``--seconds`` have passed (at least 2 steps). Reported: particle-steps/s,
seconds per step, the cost split per step (spreading = weights + spreading, transforms,
y-solve = Green's function + wall correction, interpolation, cg = the rest of the mobility
solve, contacts) and the ratio to numba-CPU at the same N and effects, and the projected
wall time of the paper's monodisperse run,

    T = 600 (h / U_z = 20 / 1.28) / dt  x  (seconds per step at N = 6875),

against the issue's goals on one H100: >= 1e6 particle-steps/s without stresslets, the
stresslet run within 24 hours. ``--budget`` (seconds) skips the measurements that would
not fit (estimated from the smaller N), so the whole run ends in time on any machine;
skipped rows say so. Writes out/benchmarks/backends_<machine>.md (or ``--out``) and its JSON
beside it (harness.record: the rows as values); its ratios, per N, effects and backend other than
numba-cpu: that backend's particle-steps/s over numba-cpu's in the same run ('vs numba-cpu').
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fcm_dynamics import PHASES, geometry  # noqa: E402
from harness import parser, record  # noqa: E402
from machine import machine, results_dir  # noqa: E402

from particles.motion.dynamics import SimConfig, State, Stepper, default_mobility  # noqa: E402
from particles.motion.initial import composition, random_start  # noqa: E402

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--sizes", "300", "--gpu-large", "--seconds", "0.5", "--study-n", "0"]
PAPER_STEPS = 600 * 20 / 1.28 / 4e-3
GOAL_RATE = 1e6
GOAL_SECONDS = 86400.0


def backends():
    """(label, backend, device, precision) of every backend this machine has."""
    import torch

    out = [("numba-cpu", "numba", "cpu", "float64"), ("torch-cpu", "torch", "cpu", "float64")]
    if torch.cuda.is_available():
        out += [("torch-cuda", "torch", "cuda", "float64"), ("torch-cuda-f32", "torch", "cuda", "float32")]
    return out


def device_name(device):
    import torch

    if device == "cuda":
        p = torch.cuda.get_device_properties(0)
        return f"{p.name} ({p.total_memory / 2**30:.0f} GiB), torch {torch.__version__}, CUDA {torch.version.cuda}"
    return machine()


_STARTS = {}


def start(n):
    """Random start of the N-sphere channel (made once per N, shared by every backend)."""
    if n not in _STARTS:
        lx, ly, lz = geometry(n)
        comp = composition(lx, ly, lz, 0.4)
        _STARTS[n] = (comp, random_start(comp, np.array([lx, ly, lz]), True, seed=0))
    return _STARTS[n]


def measure(n, stresslets, backend, device, precision, seconds):
    lx, ly, lz = geometry(n)
    eff = ("walls", "contact", "stresslets") if stresslets else ("walls", "contact")
    cfg = SimConfig(L_x=lx, H_y=ly, L_z=lz, f_D=0.0288, dt=4e-3, effects=eff, planner="estimate",
                    backend=backend, device=device, precision=precision)
    comp, pos = start(n)
    t_build = time.perf_counter()
    stepper = Stepper(cfg, comp.radii, default_mobility(cfg, comp.radii))
    state = State(positions=pos.copy(), images=np.zeros(pos.shape, np.int64))
    ev = stepper.evaluate(state.positions)
    for _ in range(2):
        ev = stepper.advance(state, ev)
    warm = time.perf_counter() - t_build
    stepper.mobility_timings.clear()
    for key in stepper.timers:
        stepper.timers[key] = 0.0
    solves0, cg0 = stepper.solves, stepper.cg_iterations
    steps = 0
    t0 = time.perf_counter()
    while steps < 2 or time.perf_counter() - t0 < seconds:
        ev = stepper.advance(state, ev)
        steps += 1
    wall = time.perf_counter() - t0
    solves = stepper.solves - solves0
    split = {k: sum(stepper.mobility_timings.get(p, 0.0) for p in ps) / steps for k, ps in PHASES.items()}
    split["cg"] = stepper.mobility_timings.get("total", 0.0) / steps - sum(split.values())
    split["contacts"] = (stepper.timers["contacts"] + stepper.timers["guard"]) / steps
    g = stepper.mobility.grid
    return dict(n=comp.n, stresslets=stresslets, steps=steps, wall=wall, warm=warm, per_step=wall / steps,
                rate=comp.n * steps / wall, solves=solves / steps, cg=(stepper.cg_iterations - cg0) / max(solves, 1),
                split=split, grid=f"{g.nx}x{g.nyp}x{g.nz}")


STUDY_TOLS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5)


def precision_study(n, kinds, repeats=2):
    """Work-precision of one stresslet mobility solve at N on each backend and precision: seconds
    per solve (best of ``repeats``, after a warm-up) and the error of velocities and stresslets
    against numba at tol 1e-8, over the CG tolerances STUDY_TOLS (float32 stops at its floor)."""
    from particles import Box, Mobility
    from particles.backends.torch_fcm import FLOAT32_TOL_FLOOR

    comp, pos = start(n)
    lx, ly, lz = geometry(n)
    box = Box(lx, ly, lz, walls=True)
    rng = np.random.default_rng(1)
    forces = rng.normal(size=(comp.n, 3))
    body = (0.0, 0.0, 0.0288)
    ref = Mobility(box, comp.radii, tol=1e-8, max_iter=400, planner="FFTW_ESTIMATE").solve(pos, forces,
                                                                                           body_force=body)
    rows = []
    for label, backend, device, precision in kinds:
        for tol in STUDY_TOLS:
            if precision == "float32" and tol < FLOAT32_TOL_FLOOR:
                continue
            mob = Mobility(box, comp.radii, tol=tol, planner="FFTW_ESTIMATE", backend=backend, device=device,
                           precision=precision)
            mob.solve(pos, forces, body_force=body)
            best = math.inf
            for _ in range(repeats):
                t = time.perf_counter()
                res = mob.solve(pos, forces, body_force=body)
                best = min(best, time.perf_counter() - t)
            ev = float(np.abs(res.velocities - ref.velocities).max() / np.abs(ref.velocities).max())
            es = float(np.abs(res.stresslets - ref.stresslets).max() / np.abs(ref.stresslets).max())
            rows.append(dict(label=label, tol=tol, seconds=best, cg=res.cg_iterations, err_v=ev, err_s=es))
            print(f"{label:15s} tol {tol:.0e}: {best:.4f} s, CG {res.cg_iterations}, error V {ev:.2e} S {es:.2e}",
                  flush=True)
    return rows


def study_table(n, rows):
    out = [f"## Work-precision of one stresslet solve (N = {n}, phi_B = 0.4, walls, from the random start)", "",
           "Error: max over particles of |value - numba at tol 1e-8| / max |value|; seconds: best of 2 solves after a "
           "warm-up (cold CG start).", "",
           "| backend | CG tol | CG it | s/solve | velocity error | stresslet error |", "|---|---|---|---|---|---|"]
    out += [f"| {r['label']} | {r['tol']:.0e} | {r['cg']} | {r['seconds']:.4f} | {r['err_v']:.2e} | {r['err_s']:.2e} |"
            for r in rows]
    return out


def estimate(rows, label, n, stresslets):
    """Seconds a measurement would take (warm-up + timing), from this backend's smaller N."""
    done = [r for r in rows if r["label"] == label and r["stresslets"] == stresslets and "per_step" in r]
    if not done:
        return 0.0
    r = max(done, key=lambda r: r["n"])
    scale = n / r["n"]
    return (r["warm"] + 3 * r["per_step"]) * scale


def table(rows):
    base = {(r["n"], r["stresslets"]): r for r in rows if r["label"] == "numba-cpu" and "rate" in r}
    out = ["| backend | N | stresslets | grid | particle-steps/s | vs numba-cpu | s/step | solves/step | CG it/solve "
           "| spreading | transforms | y-solve | interpolation | cg | contacts |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        head = f"| {r['label']} | {r['n']} | {'yes' if r['stresslets'] else 'no'} | "
        if "rate" not in r:
            out.append(head + f"- | skipped: {r['skipped']} | | | | | | | | | | |")
            continue
        b = base.get((r["n"], r["stresslets"]))
        ratio = f"{r['rate'] / b['rate']:.2f}" if b else "-"
        s = r["split"]
        out.append(head + f"{r['grid']} | {r['rate']:.4g} | {ratio} | {r['per_step']:.4f} | {r['solves']:.2f} | "
                   f"{r['cg']:.1f} | " + " | ".join(f"{s[k]:.4f}" for k in (
                       "spreading", "transforms", "y-solve", "interpolation", "cg", "contacts")) + " |")
    return out


def ratios(rows):
    """{label: particle-steps/s of a backend over numba-cpu's at the same N and effects} (the 'vs numba-cpu' column)."""
    base = {(r["n"], r["stresslets"]): r["rate"] for r in rows if r["label"] == "numba-cpu" and "rate" in r}
    return {f"N = {r['n']}, stresslets {'yes' if r['stresslets'] else 'no'}: {r['label']} / numba-cpu particle-steps/s":
            r["rate"] / base[r["n"], r["stresslets"]] for r in rows
            if r["label"] != "numba-cpu" and "rate" in r and (r["n"], r["stresslets"]) in base}


def projections(rows):
    out = []
    for r in rows:
        if r["n"] != 6875 or "rate" not in r:
            continue
        t = PAPER_STEPS * r["per_step"]
        goal = (f"goal >= {GOAL_RATE:.0e} particle-steps/s: {'met' if r['rate'] >= GOAL_RATE else 'not met'}"
                if not r["stresslets"] else f"goal <= 24 h: {'met' if t <= GOAL_SECONDS else 'not met'}")
        out.append(f"- {r['label']}, stresslets {'yes' if r['stresslets'] else 'no'}: {r['per_step']:.4f} s/step "
                   f"-> {t:.3g} s = {t / 3600:.1f} h = {t / 86400:.2f} days ({goal})")
    return out


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000, 6875])
    ap.add_argument("--gpu-large", type=int, nargs="*", default=[27500],
                    help="larger N measured on the GPU backends only")
    ap.add_argument("--seconds", type=float, default=3.0, help="timing per measurement (after warm-up)")
    ap.add_argument("--budget", type=float, default=420.0, help="seconds for the whole run (skips what would not fit)")
    ap.add_argument("--backends", nargs="*", default=None, help="labels to run (default: all this machine has)")
    ap.add_argument("--out", type=Path, default=None, help="results file (default: backends_<machine>.md in out/benchmarks/, or "
                    "benchmarks/results/ with --record)")
    ap.add_argument("--study-n", type=int, default=1000,
                    help="N of the work-precision study of one solve (0: none); runs first")
    args = ap.parse_args(argv)
    t_all = time.perf_counter()
    kinds = [b for b in backends() if args.backends is None or b[0] in args.backends]
    gpu = any(d == "cuda" for _, _, d, _ in kinds)
    rows = []
    sizes = sorted(set(args.sizes))
    plan = [(n, st, b) for n in sizes for st in (False, True) for b in kinds]
    plan += [(n, st, b) for n in args.gpu_large for st in (False, True) for b in kinds if b[2] == "cuda"]
    import torch

    name = "gpu" if gpu else "cpu"
    out = args.out or RESULTS / f"backends_{name}.md"
    threads = {"numba": int(__import__("numba").config.NUMBA_NUM_THREADS), "torch": torch.get_num_threads()}
    argv = sys.argv[1:] if argv is None else argv
    command = " ".join(argv)
    study_kinds = kinds + [(f"{label}-f32", b, d, "float32") for label, b, d, p in kinds
                           if b == "torch" and d == "cpu" and p == "float64"]
    study = precision_study(args.study_n, study_kinds) if args.study_n else []

    def write(final):
        lines = ["# FCM step throughput by backend", "",
                 f"Command: `python benchmarks/bench_backends.py {command}`",
                 f"Date: {time.strftime('%Y-%m-%d %H:%M')}; host: {platform.node()}; CPU: {machine()}; "
                 f"threads {threads}",
                 *(f"GPU: {device_name('cuda')}" for _ in [0] if gpu),
                 f"Whole run: {time.perf_counter() - t_all:.0f} s{'' if final else ' (still running)'}.", "",
                 "phi_B = 0.4, walls, contacts (IMEX), dt = 4e-3, grid spacing a/3, CG tol 1e-2 warm-started, from "
                 "the random start (the same positions for every backend); phases in seconds per step; 'vs "
                 "numba-cpu' is the ratio of particle-steps/s measured in this run.", "", *table(rows), "",
                 "## Projected wall time of the paper's monodisperse run (N = 6875)", "",
                 f"600 strains x (h / U_z = 20 / 1.28) / dt = {PAPER_STEPS:.3g} steps x (s/step above):", "",
                 *(projections(rows) or ["- N = 6875 not measured in this run"]),
                 *([""] + study_table(args.study_n, study) if study else [])]
        record(out.stem, ratios=ratios(rows), values={"rows": rows, "precision": study}, markdown="\n".join(lines),
               results=out.parent, argv=argv, study="backends")
        return lines

    for n, st, (label, backend, device, precision) in plan:
        left = args.budget - (time.perf_counter() - t_all)
        need = estimate(rows, label, n, st)
        if need > left:
            rows.append(dict(label=label, n=n, stresslets=st, skipped=f"estimated {need:.0f} s, {left:.0f} s left"))
            print(f"{label:15s} N={n:6d} stresslets={st!s:5} skipped ({need:.0f} s > {left:.0f} s left)", flush=True)
            continue
        r = measure(n, st, backend, device, precision, args.seconds)
        r["label"] = label
        rows.append(r)
        print(f"{label:15s} N={r['n']:6d} stresslets={st!s:5} {r['rate']:10.4g} particle-steps/s "
              f"{r['per_step']:.4f} s/step (warm-up {r['warm']:.1f} s)", flush=True)
        write(False)           # what has been measured survives a timeout
    print("\n".join(write(True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
