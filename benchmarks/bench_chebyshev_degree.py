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
seconds per step and particle-steps/s. Writes out/benchmarks/chebyshev_degree.md and
chebyshev_degree.json (harness.record: the rows as values; no speed ratio, the degrees' costs are
the result, not a regression check).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import bench_fcm_dynamics as B
from harness import parser, record
from machine import machine, results_dir
import particles.near_field.lubrication as L

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--sizes", "300", "--degrees", "8"]


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--sizes", type=int, nargs="*", default=[300, 1000, 6875])
    ap.add_argument("--degrees", type=int, nargs="*", default=[8, 16, 24, 32])
    ap.add_argument("--out", type=Path, default=RESULTS / "chebyshev_degree.md",
                    help="the table (its JSON beside it)")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    bound = L.chebyshev_degree
    command = " ".join([f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}", "python",
                        "benchmarks/bench_chebyshev_degree.py"] + argv)
    lines = ["# Chebyshev preconditioner: degree against GMRES iterations", "",
             f"Command: `{command}`; {machine()}; "
             f"{time.strftime('%Y-%m-%d %H:%M')}.", "",
             "The benchmark channel of bench_fcm_dynamics.py (phi_B = 0.4, walls, contact, stresslets at CG tol "
             "1e-2, dt = 4e-3, lubrication with the Chebyshev preconditioner, warm-started inner solves), two "
             "warm-up steps then timed steps, one row per fixed degree ('bound': the A-norm bound's degree at "
             "PRECONDITION_ACCURACY = 0.1). Seconds per step.", "",
             "| N | degree | GMRES it/step | precond. [s] | FCM [s] | particle-steps/s |", "|---|---|---|---|---|---|"]
    rows = []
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
            rows.append(dict(n=r["n"], degree=label, gmres=r["gmres"], split=sp, rate=r["rate"]))
    record(args.out.stem, values={"rows": rows}, markdown="\n".join(lines), results=args.out.parent,
           argv=argv, study="chebyshev_degree")


if __name__ == "__main__":
    main()
