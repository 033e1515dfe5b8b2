"""The paper's GNN settings on the manufactured problems: 7 bases, widths 20 * 2^(i-1), 256 x 128.

    python benchmarks/bench_gnn_paper.py [--kinds mono coupled] [--epochs 200 200 200 200 100 50 25]
        [--device cpu] [--threads 1]

For each problem (monodisperse; bidisperse with coupling eps = (0.3, 0.1)) it runs
``recover_gnn`` with the paper's bases, widths and training quadrature (Gauss-Legendre
256 x 128 in (y, gamma)); errors are measured on the 384 x 192 validation rule. The paper
does not give an epoch budget; the default here spends fewer epochs on the wide bases
(the output layer is re-solved by least squares every epoch, so a basis is useful after
few Adam steps) to fit a CPU: on a GPU pass ``--epochs 400`` and ``--device cuda``.
Reported per basis: width, epochs, seconds, the estimate eta_i, the true energy error of
sigma_{i-1}, their ratio, the energy error after the basis and the relative L2 error
against the exact solution. Writes out/benchmarks/gnn_paper_<kinds>.md and its JSON beside it
(harness.record: the per-basis rows as values; no speed ratio, the accuracy is the result).
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import torch

from continuum.manufactured import manufactured_problem
from inverse.gnn import recover_gnn

from harness import parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

OUT = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--kinds", "mono", "--epochs", "1", "--bases", "3"]
TARGETS = {"mono": 1e-3, "coupled": 3e-3, "bi": 3e-3}


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--kinds", nargs="+", default=["mono", "coupled"], choices=sorted(TARGETS))
    ap.add_argument("--epochs", type=int, nargs="+", default=[200, 200, 200, 200, 100, 50, 25])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bases", type=int, default=7, help="the first N of the paper's 7 bases (smoke runs)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    values = {}
    epochs = args.epochs[:args.bases] if len(args.epochs) > 1 else args.epochs * args.bases
    lines = ["# GNN at the paper's settings", "",
             f"Command: `python benchmarks/bench_gnn_paper.py --kinds {' '.join(args.kinds)} "
             f"--epochs {' '.join(map(str, epochs))} --device {args.device} --threads {args.threads}"
             f"{f' --bases {args.bases}' if args.bases != 7 else ''}`", "",
             f"Machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
             f"{args.threads} thread(s), float64. {args.bases} bases, widths 20 * 2^(i-1), training rule 256 x 128, "
             "validation rule 384 x 192 (errors), seed " + str(args.seed) + ".", ""]
    for kind in args.kinds:
        problem = manufactured_problem(kind)
        t0 = time.perf_counter()

        def show(info):
            print(f"{kind} basis {info['basis']} width {info['width']} epochs {info['epochs']}: "
                  f"{info['seconds']:.0f} s, estimate {info['estimate']:.3e}, error before "
                  f"{info['error_before']:.3e}, ratio {info['ratio']:.3f}, rel L2 {info['rel_l2']:.2e}",
                  flush=True)

        res = recover_gnn(problem, tol=0.0, n_bases=args.bases, quadrature=(256, 128), epochs=epochs,
                          seed=args.seed, device=args.device, progress=show)
        total = time.perf_counter() - t0
        bases = res.report["bases"]
        norm = res.errors[0]
        vnorm = res.report["errors_validation"][0]
        lines += [f"## {kind} (target relative L2 <= {TARGETS[kind]:g})", "",
                  "| basis | width | epochs | seconds | estimate eta_i | error of sigma_{i-1} | ratio | "
                  "rel. energy error after | same, validation rule | rel. L2 after |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for b in bases:
            lines.append(f"| {b['basis']} | {b['width']} | {b['epochs']} | {b['seconds']:.0f} | "
                         f"{b['estimate']:.3e} | {b['error_before']:.3e} | {b['ratio']:.3f} | "
                         f"{b['error_after'] / norm:.2e} | {b['error_after_validation'] / vnorm:.2e} | "
                         f"{b['rel_l2']:.2e} |")
        final = bases[-1]["rel_l2"]
        falls = all(b < a for a, b in zip(res.errors[:-1], res.errors[1:]))
        lower = all(b["estimate"] <= b["error_before"] * (1 + 1e-10) for b in bases)
        lines += ["", f"Total {total:.0f} s. Final relative L2 {final:.2e} "
                  f"({'meets' if final <= TARGETS[kind] else 'misses'} {TARGETS[kind]:g}); "
                  f"energy error falls every basis: {falls}; estimate a lower bound every basis: {lower}; "
                  f"ratios {min(b['ratio'] for b in bases):.3f}-{max(b['ratio'] for b in bases):.3f}.", ""]
        values[kind] = {"bases": bases, "seconds": total, "final_rel_l2": final}
        record(f"gnn_paper_{'_'.join(args.kinds)}", values=values, markdown="\n".join(lines), results=OUT,
               argv=argv, study="gnn_paper")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
