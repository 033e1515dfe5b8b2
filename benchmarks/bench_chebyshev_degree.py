"""What the Chebyshev preconditioner's degree buys: GMRES iterations against its cost, in the dynamics.

    NUMBA_NUM_THREADS=2 python benchmarks/bench_chebyshev_degree.py [--sizes 300 1000 6875] [--degrees 8 16 24 32]

The lubricated step's coupled GMRES is right-preconditioned by P = (R~ + R_lub)^-1 R~, the inverse
a Chebyshev polynomial of the diagonally scaled near-field matrix (docs/lubrication.md). Its degree
comes from the A-norm error bound on the interval [lo, hi] (Gershgorin and the free-draining
bound, PRECONDITION_ACCURACY = 0.1: degree 53-58 at N = 95-6875), an interval 10-13 times wider
than the spectrum. This study steps the benchmark channel of bench_fcm_dynamics.py (phi_B = 0.4,
walls, contact, stresslets at CG tol 1e-2, dt = 4e-3, from the same random start, two warm-up
steps, then timed steps) with the degree fixed at each of ``--degrees`` and at the bound's ('bound'),
in one run: GMRES iterations per step, the preconditioner's seconds per step, the FCM solves'
seconds per step and particle-steps/s. Writes out/benchmarks/chebyshev_degree.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import bench_fcm_dynamics as B
from machine import machine, results_dir
import particles.lubrication as L

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[300, 1000, 6875])
    ap.add_argument("--degrees", type=int, nargs="*", default=[8, 16, 24, 32])
    ap.add_argument("--out", type=Path, default=RESULTS / "chebyshev_degree.md")
    args = ap.parse_args(argv)
    bound = L.chebyshev_degree
    command = " ".join([f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}", "python",
                        "benchmarks/bench_chebyshev_degree.py"] + sys.argv[1:])
    lines = ["# Chebyshev preconditioner: degree against GMRES iterations", "",
             f"Command: `{command}`; {machine()}; "
             f"{time.strftime('%Y-%m-%d %H:%M')}.", "",
             "The benchmark channel of bench_fcm_dynamics.py (phi_B = 0.4, walls, contact, stresslets at CG tol "
             "1e-2, dt = 4e-3, lubrication with the Chebyshev preconditioner, warm-started inner solves), two "
             "warm-up steps then timed steps, one row per fixed degree ('bound': the A-norm bound's degree at "
             "PRECONDITION_ACCURACY = 0.1). Seconds per step.", "",
             "| N | degree | GMRES it/step | precond. [s] | FCM [s] | particle-steps/s |", "|---|---|---|---|---|---|"]
    for n in args.sizes:
        steps = 5 if n <= 1000 else 1
        for degree in [None] + args.degrees:
            used = []

            def fixed(kappa, accuracy=L.PRECONDITION_ACCURACY, degree=degree):
                k = bound(kappa, accuracy) if degree is None else degree
                used.append(k)
                return k

            L.chebyshev_degree = fixed
            try:
                r = B.measure(n, True, steps, lubrication=True)
            finally:
                L.chebyshev_degree = bound
            label = f"bound ({min(used)}-{max(used)})" if degree is None else str(degree)
            sp = r["split"]
            line = (f"| {r['n']} | {label} | {r['gmres']:.1f} | {sp['lubrication_preconditioner']:.3f} | "
                    f"{sp['fcm']:.3f} | {r['rate']:.1f} |")
            print(line, flush=True)
            lines.append(line)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
