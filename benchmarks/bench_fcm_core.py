"""Benchmarks and accuracy studies of the FCM core (particles.Mobility).

    python benchmarks/bench_fcm_core.py            # timings + accuracy tables (about 6 minutes on 2 cores)
    python benchmarks/bench_fcm_core.py --quick    # smaller sizes, for a smoke run
    python benchmarks/bench_fcm_core.py --previous-only [--rounds 9]

Writes out/benchmarks/fcm_core.md (and fcm_core.png). Timings are medians of
repeated solves after a Numba/FFTW warm-up; every ratio compares numbers measured in
the same run on the same grid. The section "Monopole solve against the previous FCM
core" times the FCM core of commit PREVIOUS (read with git, benchmarks/baseline.py)
and today's in alternating rounds of one process; --previous-only runs just that and
replaces its section of the results file. Beside the table, fcm_core.json (harness.record); its
ratios, per thread count: the previous core's solve time over today's (V only, and V + grad V),
medians of the per-round ratios; the other tables' numbers are values.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numba as nb
import numpy as np

from baseline import previous_fcm
from harness import parser, record
from machine import machine, results_dir
from particles import Box, Mobility
from particles.fcm import fcm_kernels as K
from particles.fcm.fcm_references import channel_reference, hasimoto

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
PAPER_BOX = np.array([30.0, 40.0, 60.0])
PAPER_N = 6875
SMALLEST = ["--quick", "--previous-only", "--rounds", "3"]


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def paper_density_scene(n, rng):
    """N spheres of radius 1 at phi = 0.4 in a walled box of the paper's aspect ratio.

    Non-overlapping: N sites of the coarsest simple-cubic lattice (spacing d > 2a) that
    offers N sites with centres at least 1a from the walls, each jittered by up to
    0.45 (d - 2) a per direction, so every gap is positive.
    """
    lengths = PAPER_BOX * (n / PAPER_N) ** (1.0 / 3.0)
    box = Box(*lengths, walls=True)
    d = 2.4
    while True:
        counts = [int(lengths[0] // d), int((lengths[1] - 2.0) // d) + 1, int(lengths[2] // d)]
        if np.prod(counts) >= n or d < 2.02:
            break
        d -= 0.005
    grid = np.stack(np.meshgrid(*(np.arange(c) for c in counts), indexing="ij"), -1).reshape(-1, 3) * d
    grid[:, 1] += 1.0
    grid[:, [0, 2]] += 0.5 * d
    pos = grid[rng.choice(len(grid), size=n, replace=False)]
    pos += rng.uniform(-1, 1, pos.shape) * 0.45 * (d - 2.0)
    pos[:, 1] = np.clip(pos[:, 1], 1.0, lengths[1] - 1.0)
    return box, pos


def bench_solves(sizes, repeats, rng, lines, threads):
    lines += ["## Mobility solve against N (phi = 0.4, box 30 x 40 x 60 a scaled, walls, dx = a/3, "
              f"{threads} threads)", "",
              "| N | grid | points | stresslets | CG its | solves | t solve [s] | bare FFTs [s] | "
              "solve / (solves x FFTs) | spread | FFT | green+wall | interp | weights |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = []
    for n in sizes:
        box, pos = paper_density_scene(n, rng)
        forces = rng.normal(size=(n, 3))
        for stresslets in (False, True):
            mob = Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=stresslets, tol=1e-2,
                           threads=threads)
            mob.solve(pos, forces, body_force=(0, 0, 0.0288))
            out = {}

            def run():
                out["res"] = mob.solve(pos, forces, body_force=(0, 0, 0.0288))

            t = median_time(run, repeats)
            res = out["res"]
            t_fft = median_time(mob.stokes.transforms_only, max(3, repeats))
            tm = res.timings
            g = mob.grid
            split = [tm.get("spread", 0), tm.get("fft", 0), tm.get("green", 0) + tm.get("wall_correction", 0),
                     tm.get("interpolate", 0), tm.get("weights", 0)]
            lines.append(f"| {n} | {g.nx}x{g.nyp}x{g.nz} | {g.points / 1e6:.2f}M | {stresslets} | "
                         f"{res.cg_iterations} | {res.solves} | {t:.3f} | {t_fft:.3f} | "
                         f"{t / (res.solves * t_fft):.2f} | " + " | ".join(f"{x:.3f}" for x in split) + " |")
            rows.append((n, stresslets, t, t_fft, res.solves))
            print(lines[-1], flush=True)
    lines += ["", "Phase columns: seconds inside one solve (all its Stokes solves); 'bare FFTs': the "
              "forward and inverse transforms of one Stokes solve (3 components) on the same grid.", ""]
    return rows


def bench_grid(spacings, repeats, rng, lines, threads):
    n = 1000
    box, pos = paper_density_scene(n, rng)
    forces = rng.normal(size=(n, 3))
    lines += [f"## Mobility solve against grid spacing (N = {n}, box {box.L_x:.1f} x {box.H_y:.1f} x "
              f"{box.L_z:.1f} a, no stresslets)", "",
              "| dx/a | grid | points | t solve [s] | bare FFTs [s] | ratio |", "|---|---|---|---|---|---|"]
    for dx in spacings:
        mob = Mobility(box, np.ones(n), grid_spacing=dx, stresslets=False, threads=threads)
        mob.solve(pos, forces)
        t = median_time(lambda: mob.solve(pos, forces), repeats)
        t_fft = median_time(mob.stokes.transforms_only, max(3, repeats))
        g = mob.grid
        lines.append(f"| {dx:.3f} | {g.nx}x{g.nyp}x{g.nz} | {g.points / 1e6:.2f}M | {t:.3f} | {t_fft:.3f} | "
                     f"{t / t_fft:.2f} |")
        print(lines[-1], flush=True)
    lines.append("")


def bench_kernels(n, repeats, rng, lines, threads_list):
    box, pos = paper_density_scene(n, rng)
    lines += [f"## Spreading and interpolation per particle (N = {n}, dx = a/3, support 4 s: "
              "15^3 nodes per particle)", "",
              "Spreading overwrites the grid (its zeroing included), as in a solve; interpolation without the "
              "wall quadrature correction.", "",
              "| threads | weights | spread F | spread F + G | interp V | interp V + grad V |",
              "|---|---|---|---|---|---|"]
    for threads in threads_list:
        mob = Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=True, threads=threads)
        nb.set_num_threads(threads)
        st, g = mob.stokes, mob.grid
        forces = rng.normal(size=(n, 3))
        dip = rng.normal(size=(n, 3, 3))
        v = np.empty((n, 3))
        grad = np.empty((n, 3, 3))
        st.velocity[...] = rng.normal(size=st.velocity.shape)
        fns = [
            lambda: mob._set_positions(pos),
            lambda: K.spread_monopoles(st.force, mob._order, mob._start, mob._idx, mob._gm, forces, mob.half, True),
            lambda: K.spread_multipoles(st.force, mob._order, mob._start, mob._idx, mob._gm, mob._gd, mob._dgd,
                                        forces, dip, mob.half, True),
            lambda: K.interpolate_velocity(st.velocity, mob._locality, mob._idx, mob._gm, g.quad_y, g.cell_volume, mob.half, v),
            lambda: K.interpolate_velocity_gradient(st.velocity, mob._locality, mob._idx, mob._gm, mob._gd, mob._dgd, g.quad_y,
                                                    g.cell_volume, mob.half, v, grad),
        ]
        for f in fns:
            f()
        us = [median_time(f, repeats) / n * 1e6 for f in fns]
        lines.append(f"| {threads} | " + " | ".join(f"{u:.2f} us" for u in us) + " |")
        print(lines[-1], flush=True)
    lines.append("")


PREVIOUS = "e40f95a"     # the FCM core when issue 13 was filed
SCALAR = "0430af0"       # the last core with scalar z rows (before the padded, vectorised rows)


def bench_previous(n, rounds, lines, threads_list, rev=PREVIOUS, rev2=SCALAR, ratios=None):
    """Monopole solve of the FCM core at commits ``rev`` and ``rev2`` (benchmarks/baseline.py)
    against today's, in alternating rounds of one process: the previous paths (``rev``: V and
    grad V interpolated; ``rev2``: V only, as the dynamics asks), today's with rotations=False
    and today's full solve. Its own random scene (seed 2024), the same with or without the other
    sections. ``ratios`` (a dict) receives the previous core's solve time over today's per path."""
    ratios = {} if ratios is None else ratios
    rng = np.random.default_rng(2024)
    old = previous_fcm(rev)
    if old is None:
        lines += [f"## Monopole solve against {rev}", "", f"(skipped: commit {rev} not readable with git)", ""]
        return
    old2 = previous_fcm(rev2)
    box, pos = paper_density_scene(n, rng)
    forces = rng.normal(size=(n, 3))
    body = (0.0, 0.0, 0.0288)
    lines += [f"## Monopole solve against the previous FCM core ({rev}), same run", "",
              f"N = {n}, grid a/3, walls, no stresslets. Paths: `{rev}` = that commit's particles/"
              "{fcm_kernels,stokes,mobility}.py (read with git, benchmarks/baseline.py), whose solve "
              "interpolates V and grad V; `now, V only` = `Mobility.solve(..., rotations=False)` (the dynamics' "
              "call); `now, V + grad V` = the default solve. The three solve in turn, "
              f"{rounds} rounds; medians over rounds. Spreading = envelope weights + spreading (grid zeroing "
              "included); interpolation = interpolation + wall quadrature correction; FFT set = "
              "`StokesSolver.transforms_only()` of the same solver, timed after each of its solves (the bare "
              "forward and inverse transforms of one Stokes solve); solve / FFT set = the whole "
              "`Mobility.solve` (weights, spreading, Stokes solve, interpolation, Python) over one FFT set; "
              "Stokes / FFT set = transforms + Green's function + wall correction inside that solve over one "
              f"FFT set. Ratios now / previous are medians of the per-round ratios; `{rev2}, V only` is "
              "the core before its z rows were padded and vectorised (the last columns compare with it: "
              "V only with V only, V + grad V with V + grad V).", "",
              "| threads | path | spreading [us/particle] | interpolation [us/particle] | sum [us/particle] | "
              f"t solve [ms] | FFT set [ms] | solve / FFT set | Stokes / FFT set | sum now/prev | solve now/prev | "
              f"sum vs {rev2} | solve vs {rev2} |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for threads in threads_list:
        nb.set_num_threads(threads)
        mobs = {rev: old.Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=False, threads=threads)}
        calls = {rev: lambda m: m.solve(pos, forces, body_force=body)}
        if old2 is not None:
            mobs[f"{rev2}, V only"] = old2.Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=False,
                                                    threads=threads)
            mobs[f"{rev2}, V + grad V"] = mobs[f"{rev2}, V only"]
            calls[f"{rev2}, V only"] = lambda m: m.solve(pos, forces, body_force=body, rotations=False)
            calls[f"{rev2}, V + grad V"] = lambda m: m.solve(pos, forces, body_force=body)
        mobs["now, V only"] = Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=False, threads=threads)
        mobs["now, V + grad V"] = mobs["now, V only"]
        calls["now, V only"] = lambda m: m.solve(pos, forces, body_force=body, rotations=False)
        calls["now, V + grad V"] = lambda m: m.solve(pos, forces, body_force=body)
        for name, m in mobs.items():
            calls[name](m)
        samples = {name: [] for name in mobs}
        for _ in range(rounds):
            for name, m in mobs.items():
                tm = calls[name](m).timings
                t0 = time.perf_counter()
                m.stokes.transforms_only()
                fft = time.perf_counter() - t0
                samples[name].append(dict(spread=(tm["weights"] + tm["spread"]) / n * 1e6,
                                          interp=tm["interpolate"] / n * 1e6, total=tm["total"], fft=fft,
                                          stokes=tm["fft"] + tm.get("green", 0) + tm.get("wall_correction", 0)))
        prev = samples[rev]

        def ratios_of(rows, base):
            if base is None:
                return "-", "-"
            return (f'{np.median([(r["spread"] + r["interp"]) / (p["spread"] + p["interp"]) for r, p in zip(rows, base)]):.2f}',
                    f'{np.median([r["total"] / p["total"] for r, p in zip(rows, base)]):.2f}')

        for name, rows in samples.items():
            med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
            ratio_sum, ratio_solve = ratios_of(rows, prev)
            same = f"{rev2}, " + name.split(", ", 1)[1] if name.startswith("now") else None
            vs_sum, vs_solve = ratios_of(rows, samples.get(same))
            if name.startswith("now"):
                ratios[f"N = {n}, {threads} threads: {rev} solve time / {name} solve time"] = 1.0 / float(
                    np.median([r["total"] / p["total"] for r, p in zip(rows, prev)]))
            per_set = np.median([r["total"] / r["fft"] for r in rows])
            stokes_set = np.median([r["stokes"] / r["fft"] for r in rows])
            lines.append(f"| {threads} | {name} | {med['spread']:.2f} | {med['interp']:.2f} | "
                         f"{med['spread'] + med['interp']:.2f} | {med['total'] * 1e3:.1f} | {med['fft'] * 1e3:.1f} | "
                         f"{per_set:.2f} | {stokes_set:.2f} | {ratio_sum} | {ratio_solve} | {vs_sum} | {vs_solve} |")
            print(lines[-1], flush=True)
        del mobs
    lines.append("")


def bench_threads(n, repeats, rng, lines):
    box, pos = paper_density_scene(n, rng)
    forces = rng.normal(size=(n, 3))
    lines += [f"## Thread scaling (N = {n}, dx = a/3)", "",
              "| stresslets | t 1 thread [s] | t 2 threads [s] | speed-up |", "|---|---|---|---|"]
    for stresslets in (False, True):
        ts = []
        for threads in (1, 2):
            mob = Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=stresslets, tol=1e-2, threads=threads)
            mob.solve(pos, forces)
            ts.append(median_time(lambda: mob.solve(pos, forces), repeats))
        lines.append(f"| {stresslets} | {ts[0]:.3f} | {ts[1]:.3f} | {ts[0] / ts[1]:.2f} |")
        print(lines[-1], flush=True)
    lines.append("")


def bench_tolerance(n, rng, lines, threads):
    box, pos = paper_density_scene(n, rng)
    forces = rng.normal(size=(n, 3))
    ref = Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=True, tol=1e-8, threads=threads)
    r_ref = ref.solve(pos, forces, body_force=(0, 0, 0.0288))
    lines += [f"## Stresslet CG tolerance: cost and error (N = {n}, phi = 0.4)", "",
              "| tol | CG its | t solve [s] | max velocity error (vs tol 1e-8) | max stresslet error |",
              "|---|---|---|---|---|"]
    vscale = np.abs(r_ref.velocities).max()
    sscale = np.abs(r_ref.stresslets).max()
    for tol in (1e-1, 1e-2, 1e-3, 1e-4, 1e-6):
        mob = Mobility(box, np.ones(n), grid_spacing=1 / 3, stresslets=True, tol=tol, threads=threads)
        t = time.perf_counter()
        r = mob.solve(pos, forces, body_force=(0, 0, 0.0288))
        t = time.perf_counter() - t
        lines.append(f"| {tol:g} | {r.cg_iterations} | {t:.3f} | "
                     f"{np.abs(r.velocities - r_ref.velocities).max() / vscale:.1e} | "
                     f"{np.abs(r.stresslets - r_ref.stresslets).max() / sscale:.1e} |")
        print(lines[-1], flush=True)
    lines += ["", f"(tol 1e-8 took {r_ref.cg_iterations} iterations; errors relative to the largest value.)", ""]


def accuracy_support(lines):
    lines += ["## Envelope truncation radius (periodic cube L = 10a, dx = a/3)", "",
              "| support R/s | stencil | mobility error vs Hasimoto | rotation W 8 pi a^3 / T |",
              "|---|---|---|---|"]
    box = Box(10.0, 10.0, 10.0, walls=False)
    for sup in (3.0, 3.5, 4.0, 5.0):
        mob = Mobility(box, [1.0], grid_spacing=1 / 3, stresslets=True, tol=1e-8, support=sup,
                       planner="FFTW_ESTIMATE")
        r = mob.solve([[5.1, 4.9, 5.05]], [[1, 0, 0]], torques=[[0, 0, 1]])
        lines.append(f"| {sup} | {2 * mob.half + 1}^3 | {r.velocities[0, 0] * 6 * np.pi / hasimoto(0.1) - 1:+.1e} | "
                     f"{r.rotations[0, 2] * 8 * np.pi:.5f} |")
        print(lines[-1], flush=True)
    lines += ["", "(the rotation includes the periodic-array correction, about -c = -0.0042 at L = 10a)", ""]


def accuracy_hasimoto(lines):
    lines += ["## Periodic cubic array (Hasimoto), dx = a/3", "", "| L/a | FCM | Hasimoto | error |",
              "|---|---|---|---|"]
    for length in (10.0, 20.0, 40.0):
        box = Box(length, length, length, walls=False)
        mob = Mobility(box, [1.0], grid_spacing=1 / 3, stresslets=True, tol=1e-6, planner="FFTW_ESTIMATE")
        m = 6 * np.pi * mob.solve([[0.3, 0.7, 1.1]], [[0, 0, 1.0]]).velocities[0, 2]
        lines.append(f"| {length:.0f} | {m:.5f} | {hasimoto(1 / length):.5f} | {m / hasimoto(1 / length) - 1:+.2e} |")
        print(lines[-1], flush=True)
    lines.append("")


def accuracy_wall(spacings, lines, length=40.0, height=40.0):
    heights = (1.2, 1.5, 2.0, 3.0, 5.0, 10.0)
    refs = {(h, d): channel_reference(h, height, d, length, length) for h in heights
            for d in ("perpendicular", "parallel")}
    lines += [f"## Sphere near a wall: channel {length:.0f} x {height:.0f} x {length:.0f} a, stresslets (tol 1e-4)", "",
              "Reference: Brenner (perpendicular) / Faxen (parallel) for the near wall; far wall by "
              "superposition plus its exact point-force multiple-reflection term; periodic images of the "
              "box at the same order (particles.fcm.fcm_references). Errors in per cent.", "",
              "| h/a | direction | reference | superposition only | " +
              " | ".join(f"FCM dx=a/{1 / dx:.0f}" for dx in spacings) + " | " +
              " | ".join(f"err a/{1 / dx:.0f}" for dx in spacings) + " | err vs superposition (a/3) |",
              "|---|---|---|---|" + "---|" * (2 * len(spacings)) + "---|"]
    values = {}
    for dx in spacings:
        box = Box(length, height, length, walls=True)
        mob = Mobility(box, [1.0], grid_spacing=dx, stresslets=True, tol=1e-4, planner="FFTW_ESTIMATE")
        for h in heights:
            values[dx, h] = 6 * np.pi * mob.solve([[length / 2, h, length / 2]], [[1.0, 1.0, 0.0]]).velocities[0]
        del mob
    for h in heights:
        for comp, d in ((1, "perpendicular"), (0, "parallel")):
            ref = refs[h, d]
            ms = [values[dx, h][comp] for dx in spacings]
            errs = [100 * (m / ref["periodic"] - 1) for m in ms]
            sup_err = 100 * (values[min(spacings, key=lambda s: abs(s - 1 / 3)), h][comp] / ref["superposition"] - 1)
            lines.append(f"| {h} | {d} | {ref['periodic']:.4f} | {ref['superposition']:.4f} | " +
                         " | ".join(f"{m:.4f}" for m in ms) + " | " + " | ".join(f"{e:+.2f}" for e in errs) +
                         f" | {sup_err:+.2f} |")
            print(lines[-1], flush=True)
    lines.append("")


def plot(rows, path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for stresslets, style in ((False, "o-"), (True, "s-")):
        r = [row for row in rows if row[1] == stresslets]
        ax.loglog([x[0] for x in r], [x[2] for x in r], style, label=f"solve, stresslets={stresslets}")
    r = [row for row in rows if not row[1]]
    ax.loglog([x[0] for x in r], [x[3] for x in r], "k--", label="bare FFTs of one Stokes solve")
    ax.set_xlabel("N (phi = 0.4)")
    ax.set_ylabel("time [s]")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def replace_section(text, heading, block):
    """``text`` with the section starting at ``heading`` (to the next '## ' or the end) replaced by
    ``block`` (appended if absent)."""
    lines = text.rstrip("\n").split("\n") if text else []
    if heading in lines:
        a = lines.index(heading)
        b = next((i for i in range(a + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        lines = lines[:a] + block + lines[b:]
    else:
        lines = lines + [""] + block
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--threads", type=int, default=nb.config.NUMBA_NUM_THREADS)
    ap.add_argument("--previous-only", action="store_true",
                    help=f"only the comparison with {PREVIOUS}: replace its section of the results file")
    ap.add_argument("--rounds", type=int, default=9, help="rounds of the comparison with the previous core")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    rng = np.random.default_rng(2024)
    ratios = {}
    name = "fcm_core_quick" if args.quick else "fcm_core"
    out = RESULTS / f"{name}.md"
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    # warm up the Numba kernels (compilation or cache load) and FFTW
    warm = Mobility(Box(6.0, 8.0, 6.0), np.ones(4), stresslets=True, planner="FFTW_ESTIMATE")
    warm.solve(np.array([[1, 2, 3], [3, 4, 1], [5, 6, 2], [2, 2, 5.0]]), np.ones((4, 3)), torques=np.ones((4, 3)))
    sizes = (300, 1000) if args.quick else (300, 1000, 3000, PAPER_N)
    big = 1000 if args.quick else PAPER_N
    repeats = 2 if args.quick else 3
    if args.previous_only:
        lines = []
        bench_previous(big, args.rounds, lines, (1, 2), ratios=ratios)
        lines[2:2] = [f"Command: `python benchmarks/bench_fcm_core.py --previous-only --rounds {args.rounds}` "
                      f"({time.strftime('%Y-%m-%d %H:%M')}; {machine()}; {nb.config.NUMBA_NUM_THREADS} Numba threads; "
                      f"load average at start {load0:.1f}, at the end {os.getloadavg()[0]:.1f}).", ""]
        text = out.read_text() if out.exists() else "# FCM core benchmarks (particles.Mobility)\n"
        record(name, ratios=ratios, values={"previous": lines}, markdown=replace_section(text, lines[0], lines),
               results=RESULTS, argv=argv, study="fcm_core")
        print("\n".join(lines))
        return
    lines = ["# FCM core benchmarks (particles.Mobility)", "",
             f"Command: `python benchmarks/bench_fcm_core.py{' --quick' if args.quick else ''}`  ",
             f"Machine: {platform.processor() or platform.machine()}, {nb.config.NUMBA_NUM_THREADS} Numba threads, "
             f"Python {sys.version.split()[0]}, numba {nb.__version__}, numpy {np.__version__}  ",
             f"Date: {time.strftime('%Y-%m-%d %H:%M')}; load average at start {os.getloadavg()[0]:.1f} on "
             f"{os.cpu_count()} cores (shared with other jobs: absolute times carry noise of tens of per cent, "
             "thread scaling is only meaningful on an idle machine); ratios are measured in the same run.  ",
             "Configurations: non-overlapping spheres (a = 1) at phi = 0.4 on a jittered lattice, walls at "
             "y = 0 and ly, driving force f^D = 0.0288, stresslet tol 1e-2, support 4 s.", ""]
    rows = bench_solves(sizes, repeats, rng, lines, args.threads)
    bench_grid((0.5, 1 / 3, 0.25) if not args.quick else (0.5, 1 / 3), repeats, rng, lines, args.threads)
    bench_kernels(big, repeats, rng, lines, (1, 2))
    bench_previous(big, 3 if args.quick else args.rounds, lines, (1, 2), ratios=ratios)
    bench_threads(big, repeats, rng, lines)
    bench_tolerance(1000 if not args.quick else 300, rng, lines, args.threads)
    accuracy_hasimoto(lines)
    accuracy_support(lines)
    accuracy_wall((0.5, 1 / 3, 0.25) if not args.quick else (0.5, 1 / 3), lines)
    lines.append(f"Total benchmark time: {time.perf_counter() - t0:.0f} s; load average at the end "
                 f"{os.getloadavg()[0]:.1f}.")
    record(name, ratios=ratios, values={"solves": [dict(n=n, stresslets=st, seconds=t, fft_seconds=f, solves=k)
                                                    for n, st, t, f, k in rows], "lines": lines},
           markdown="\n".join(lines), results=RESULTS, argv=argv, study="fcm_core")
    plot(rows, out.with_suffix(".png"))


if __name__ == "__main__":
    main()
