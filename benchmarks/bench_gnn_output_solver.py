"""Cost of the GNN output-layer solve, QR against Cholesky, beside the cost of one training epoch.

    python benchmarks/bench_gnn_output_solver.py [--widths 160 320 640 1280] [--quadrature 256x128]
        [--threads 1] [--repeat 3]

For each width and problem (mono: 1 species; coupled: 2 species, so 2x the rows and columns)
it times, on the same features and in the same run: one forward-and-backward pass of a basis
network on the training rule (what Adam needs each epoch), the least-squares output layer by
Householder QR of the weighted feature matrix (the default, ``output_solver="qr"``) and by
Cholesky of the normal equations (``"cholesky"``); medians of ``--repeat`` calls after a
warm-up. Writes out/benchmarks/gnn_output_solver.md and gnn_output_solver.json (harness.record);
its ratios, per problem and width: the Cholesky solve's time over the QR solve's (the default's cost
against the cheaper solve; larger is better for the default).
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch

from continuum.manufactured import manufactured_problem
from inverse.forms import RecoveryForms, Trace
from inverse.gnn import BasisNetwork, _solve_lsq, _solve_spd, feature_trace
from inverse.quadrature import parse_shape, tensor_gauss_legendre

from harness import parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import machine, results_dir  # noqa: E402  (benchmarks/machine.py)

OUT = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--widths", "160", "--quadrature", "64x32", "--repeat", "1"]


def median_time(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--widths", type=int, nargs="+", default=[160, 320, 640, 1280])
    ap.add_argument("--quadrature", default="256x128")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = []
    for kind in ("mono", "coupled"):
        problem = manufactured_problem(kind)
        forms = RecoveryForms(problem, tensor_gauss_legendre(problem.window, parse_shape(args.quadrature)))
        defect = forms.defect(None)
        for width in args.widths:
            net = BasisNetwork(width, problem.ns, problem.window).initialise(torch.Generator().manual_seed(0))

            def epoch():
                ft = feature_trace(forms, net)
                q = forms.quotient(None, forms.combine(net.coefficients() + 1e-3, ft))
                net.zero_grad(set_to_none=True)
                (-q).backward()

            ft = feature_trace(forms, net, need_grad=False)
            fd = Trace(ft.interior, ft.boundary)
            t_epoch = median_time(epoch, args.repeat)
            t_qr = median_time(lambda: _solve_lsq(*forms.reduced(fd, defect)), args.repeat)
            t_ch = median_time(lambda: _solve_spd(forms.gram(fd), forms.load(fd, defect)), args.repeat)
            rows.append((kind, width, t_epoch, t_qr, t_ch))
            print(kind, width, f"epoch {t_epoch:.3f} s, QR {t_qr:.3f} s, Cholesky {t_ch:.3f} s", flush=True)
    cmd = "python benchmarks/bench_gnn_output_solver.py " + " ".join(
        f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items())
    lines = ["# GNN output layer: QR against Cholesky", "", f"Command: `{cmd}`", "",
             f"Date: {time.strftime('%Y-%m-%d %H:%M')}; {machine()}; torch {torch.__version__}, "
             f"{args.threads} thread(s), float64, training rule {args.quadrature}. Medians of "
             f"{args.repeat} calls after a warm-up, all in one run. 'epoch' is one forward and backward "
             "pass of the basis network (no output solve).", "",
             "| problem | width | epoch (s) | QR solve (s) | Cholesky solve (s) | QR / Cholesky | "
             "(epoch + QR) / (epoch + Cholesky) |", "|---|---|---|---|---|---|---|"]
    for kind, w, te, tq, tc in rows:
        lines.append(f"| {kind} | {w} | {te:.3f} | {tq:.3f} | {tc:.3f} | {tq / tc:.1f} | "
                     f"{(te + tq) / (te + tc):.2f} |")
    print("\n".join(lines))
    record("gnn_output_solver", ratios={f"{kind}, width {w}: Cholesky time / QR time": tc / tq
                                        for kind, w, te, tq, tc in rows},
           values={"rows": [dict(problem=k, width=w, epoch=te, qr=tq, cholesky=tc) for k, w, te, tq, tc in rows]},
           markdown="\n".join(lines), results=OUT, argv=sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    main()
