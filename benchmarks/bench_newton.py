"""Work-precision of the IMEX contact Newton step (particles.motion.dynamics.imex_newton).

    python benchmarks/bench_newton.py [--sizes 1000 6875] [--steps 3 60] [--etas 0 1e-3 1e-2 1e-1]

The Newton problems are those of real runs: the channel at phi_B = 0.4 with walls and contacts
(dt = 4e-3, monopoles, the paper's box shape scaled to N, as benchmarks/bench_backends.py), stepped
from its random start with the default scheme; after each of ``--steps`` steps the next step's
SBDF2 problem (alpha d - h M0 F_c(Y + d) = rhs) is taken and solved afresh with each CG forcing
term eta (0: every correction's CG solved to its absolute floor). Reported per problem kind:
Newton iterations, CG iterations, milliseconds per Newton solve (best of 9, the etas interleaved,
after a warm-up) and the largest displacement difference from eta = 0, in units of the Newton tolerance (1e-8 a).
Writes out/benchmarks/newton.md and newton.json (harness.record); its ratios, per problem up to
N = 1000: the milliseconds per solve at eta = 0 over those at the default eta = 1e-2 (what the
inexact CG buys); the larger problems' times are in its values.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bench_backends import geometry, start
from harness import parser, record
from machine import machine, results_dir
from particles.motion.dynamics import SimConfig, State, Stepper, default_mobility, imex_newton

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--sizes", "1000", "--steps", "3", "--etas", "0", "0.01"]
REPEAT = 9  # timed solves per eta, after a warm-up; the best is kept
RATIO_MAX_N = 1000  # larger problems' ratios moved by 40 % between runs under load (benchmarks/README.md)


def problems(n, after):
    """(label, stepper, positions, rhs, alpha) of the SBDF2 Newton problems after ``after`` steps."""
    lx, ly, lz = geometry(n)
    cfg = SimConfig(L_x=lx, H_y=ly, L_z=lz, f_D=0.0288, dt=4e-3, effects=("walls", "contact"), planner="estimate")
    comp, pos = start(n)
    st = Stepper(cfg, comp.radii, default_mobility(cfg, comp.radii))
    state = State(positions=pos.copy(), images=np.zeros(pos.shape, np.int64))
    ev = st.evaluate(state.positions)
    out = []
    done = 0
    for target in sorted(after):
        while done < target:
            ev = st.advance(state, ev)
            done += 1
        h = cfg.dt
        w = h / state.dt_prev
        alpha = (1.0 + 2.0 * w) / (1.0 + w)
        rhs = (w * w / (1.0 + w)) * state.disp_prev + h * ((1.0 + w) * st.explicit_part(ev) - w * state.v_prev)
        st._refresh(state.positions, rhs / alpha)
        out.append((f"N = {comp.n}, after {target} steps ({ev.contacts} contacts, {st.nlist.npairs} listed pairs)",
                    st, state.positions.copy(), rhs, alpha, comp.radii))
    return out


def study(label, st, pos, rhs, alpha, radii, etas, lines, rows):
    tol = st.NEWTON_TOL * radii.min()
    nl = st.nlist
    run = lambda eta: imex_newton(st.force_effects, pos, rhs, alpha, st.config.dt, radii, nl.pairs,  # noqa: E731
                                  nl.npairs, tol, st.NEWTON_MAX, st.CG_MAX, eta)
    sols = {eta: (*run(eta), np.inf) for eta in etas}
    for _ in range(REPEAT):  # the etas interleaved, so that a change of the machine's load hits them alike
        for eta in etas:
            t = time.perf_counter()
            run(eta)
            d, its, cgs, ok, best = sols[eta]
            sols[eta] = (d, its, cgs, ok, min(best, time.perf_counter() - t))
    ref = sols[min(etas)][0]
    for eta in etas:
        d, its, cgs, ok, best = sols[eta]
        lines.append(f"| {label} | {eta:g} | {its} | {cgs} | {cgs / its:.1f} | {best * 1e3:.1f} | "
                     f"{np.abs(d - ref).max() / tol:.1e} | {'yes' if ok else 'no'} |")
        print(lines[-1], flush=True)
        rows.append(dict(problem=label, eta=eta, newton=int(its), cg=int(cgs), ms=best * 1e3,
                         difference=float(np.abs(d - ref).max() / tol), converged=bool(ok)))


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 6875])
    ap.add_argument("--steps", type=int, nargs="+", default=[3, 60], help="steps from the random start")
    ap.add_argument("--etas", type=float, nargs="+", default=[0.0, 1e-3, 1e-2, 1e-1])
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    lines = ["# IMEX contact Newton: work-precision of the CG forcing term", "",
             f"Command: `python benchmarks/bench_newton.py --sizes {' '.join(map(str, args.sizes))} --steps "
             f"{' '.join(map(str, args.steps))} --etas {' '.join(f'{e:g}' for e in args.etas)}`  ",
             f"Date: {time.strftime('%Y-%m-%d %H:%M')}; {machine()}; one thread (the Newton kernels are serial).", "",
             "Channel at phi_B = 0.4, walls, contacts, dt = 4e-3, monopoles, from the random start; the next "
             "step's SBDF2 problem after the given steps, solved afresh for each eta (the CG of each Newton "
             "correction stops at eta times the Newton residual, or at its absolute floor; block-Jacobi "
             "preconditioned). 'difference': the largest |d - d(eta = 0)| over the Newton tolerance 1e-8 a; "
             f"ms: best of {REPEAT} solves after a warm-up, the etas interleaved. The default is eta = 1e-2 "
             "(Stepper.NEWTON_ETA).", "",
             "| problem | eta | Newton its | CG its | CG / Newton | ms per solve | difference / tol | converged |",
             "|---|---|---|---|---|---|---|---|"]
    rows, ratios = [], {}
    for n in args.sizes:
        for label, st, pos, rhs, alpha, radii in problems(n, args.steps):
            study(label, st, pos, rhs, alpha, radii, args.etas, lines, rows)
            ms = {r["eta"]: r["ms"] for r in rows if r["problem"] == label}
            if 0.0 in ms and 1e-2 in ms and n <= RATIO_MAX_N:
                short = f"N = {n}, after {label.split('after ')[1].split(' steps')[0]} steps"
                ratios[f"{short}: ms at eta 0 / eta 1e-2"] = ms[0.0] / ms[1e-2]
    lines += ["", f"Whole run: {time.perf_counter() - t0:.0f} s.", ""]
    record("newton", ratios=ratios, values={"rows": rows}, markdown="\n".join(lines), results=RESULTS,
           argv=argv if argv is not None else None)


if __name__ == "__main__":
    main()
