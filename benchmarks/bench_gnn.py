"""Work-precision of the Galerkin neural network recovery, and FE versus GNN at equal error.

    python benchmarks/bench_gnn.py            # writes out/benchmarks/gnn.md and gnn.png
    python benchmarks/bench_gnn.py --quick --epochs 5   # smoke run: mono, bases 1-4, FE to 128x64

On the manufactured problems (mono, coupled) it measures, in one run and on one machine:
energy error (on a 96 x 48 validation rule, never the training rule) against training time
for the number of bases, the width of the first basis and the training quadrature; the
least-squares output layer on and off, solved by QR (default) or by Cholesky of the normal
equations; a small first-layer scale; the estimator quality eta_i / ||sigma - sigma_{i-1}||_a;
and the time FE (Q2, scikit-fem) needs to reach the GNN's final error, as a ratio.
CPU, float64, torch threads = 2 unless --threads says otherwise. Also writes gnn.json
(harness.record: the tables as values). No speed ratio: the GNN/FE time ratio at equal error
depends on which FE mesh first reaches the GNN's error (meshes 4x apart in cost), so it jumps.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch

from continuum.manufactured import manufactured_problem
from continuum.recovery import l2_error, recover_fe
from inverse.forms import RecoveryForms, Trace
from inverse.gnn import recover_gnn
from inverse.quadrature import tensor_gauss_legendre

VALID = (96, 48)
from harness import command, parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

OUT = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--quick", "--epochs", "5"]
MESHES = [(4, 2), (8, 4), (16, 8), (32, 16), (64, 32), (128, 64), (256, 128), (512, 256)]


def fe_energy_error(problem, fe, forms):
    q = forms.quadrature
    yb = np.full_like(q.gamma_b, q.y0)
    t = Trace(torch.as_tensor(fe.derivative(q.y, q.gamma)), torch.as_tensor(fe.evaluate(yb, q.gamma_b)))
    return float(forms.energy_error(t))


def gnn_curve(problem, forms_v, **kw):
    """Cumulative time and validation energy error after each basis."""
    t0 = time.perf_counter()
    res = recover_gnn(problem, validation=VALID, **{"tol": 0.0, **kw})
    total = time.perf_counter() - t0
    secs = np.cumsum([r["seconds"] for r in res.report["bases"]])
    return res, total, secs, res.report["errors_validation"][1:]


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="mono only, bases 1-4, FE meshes up to 128x64 (smoke run)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    ep = args.epochs
    rows, est_rows, fe_rows, curves = [], [], [], {}
    for kind in ("mono",) if args.quick else ("mono", "coupled"):
        problem = manufactured_problem(kind)
        forms_v = RecoveryForms(problem, tensor_gauss_legendre(problem.window, VALID))
        zero = float(forms_v.energy_error(None))
        configs = [
            ("bases 1-6, width0 20, 64x32", dict(n_bases=6, quadrature=(64, 32), epochs=ep)),
            ("bases 1-6, 64x32, Cholesky output layer", dict(n_bases=6, quadrature=(64, 32), epochs=ep,
                                                              output_solver="cholesky")),
            ("bases 1-6, 64x32, first-layer std 0.15", dict(n_bases=6, quadrature=(64, 32), epochs=ep,
                                                             first_layer_std=0.15)),
            ("bases 1-4, width0 20, 64x32", dict(n_bases=4, quadrature=(64, 32), epochs=ep)),
            ("bases 1-3, width0 10, 64x32", dict(n_bases=3, width0=10, quadrature=(64, 32), epochs=ep)),
            ("bases 1-3, width0 40, 64x32", dict(n_bases=3, width0=40, quadrature=(64, 32), epochs=ep)),
            ("bases 1-3, width0 20, 32x16", dict(n_bases=3, quadrature=(32, 16), epochs=ep)),
            ("bases 1-3, width0 20, 128x64", dict(n_bases=3, quadrature=(128, 64), epochs=ep)),
            ("bases 1-3, width0 20, 64x32, no LSQ output", dict(n_bases=3, quadrature=(64, 32), epochs=ep,
                                                                 lsq_output=False)),
        ]
        if args.quick:
            configs = [c for c in configs if c[0] == "bases 1-4, width0 20, 64x32"]
        results = {}
        for label, kw in configs:
            res, total, secs, errs = gnn_curve(problem, forms_v, **kw)
            results[label] = (res, total)
            curves[(kind, label)] = (secs, np.asarray(errs) / zero)
            rel = l2_error(problem, lambda y, g: res.evaluate(y, g))[0]
            rows.append((kind, label, " ".join(f"{e / zero:.2e}" for e in errs),
                         " ".join(f"{s:.1f}" for s in secs), f"{rel:.2e}"))
            print(kind, label, rows[-1][2:], flush=True)
            if label.startswith("bases 1-6") or "no LSQ" in label:
                variant = ("off" if "no LSQ" in label else "Cholesky" if "Cholesky" in label
                           else "std 0.15" if "std" in label else "default")
                for r in res.report["bases"]:
                    est_rows.append((kind, variant, r["basis"], r["width"],
                                     r["estimate"], r["error_before"], r["error_before_validation"],
                                     r["estimate"] / r["error_before"]))
        fe_runs = []
        for shape in MESHES[:6] if args.quick else MESHES:
            t0 = time.perf_counter()
            fe = recover_fe(problem, shape=shape, order=2)
            t = time.perf_counter() - t0
            err = fe_energy_error(problem, fe, forms_v)
            fe_rows.append((kind, f"{shape[0]}x{shape[1]}", fe.ndofs, err / zero, t))
            fe_runs.append((shape, err, t))
            print(kind, "FE", shape, err / zero, t, flush=True)
        for label in [k for k in ("bases 1-4, width0 20, 64x32", "bases 1-6, width0 20, 64x32") if k in results]:
            res, gnn_time = results[label]
            target = res.report["errors_validation"][-1]
            hit = next(((sh, e, t) for sh, e, t in fe_runs if e <= target), None)
            if hit:
                (ny, ng), e, t = hit
                fe_txt, ratio = f"FE Q2 {ny}x{ng}: {e / zero:.2e} in {t:.2f} s", f"time ratio GNN/FE = {gnn_time / t:.0f}"
            else:
                (ny, ng), e, t = fe_runs[-1]
                fe_txt = f"FE Q2 does not reach it by {ny}x{ng} ({e / zero:.2e} in {t:.2f} s)"
                ratio = f"GNN/FE time at the FE's best = {gnn_time / t:.1f}"
            rows.append((kind, f"FE-vs-GNN ({label.split(',')[0]})",
                         f"GNN {target / zero:.2e} in {gnn_time:.1f} s", fe_txt, ratio))
    write(rows, est_rows, fe_rows, curves, args, sys.argv[1:] if argv is None else argv)


def write(rows, est_rows, fe_rows, curves, args, argv):
    cmd = command("gnn", argv)
    lines = ["# GNN stress recovery: work-precision", "",
             f"Command: `{cmd.strip()}` (torch threads {args.threads}, float64, CPU: "
             f"{torch.get_num_threads()} threads, {args.epochs} epochs per basis).", "",
             "Energy errors are relative, ||sigma - sigma_i||_a / ||sigma||_a, on a 96 x 48 Gauss rule "
             "that is not the training rule; times are cumulative training seconds after each basis; "
             "rel L2 is the final relative L2 error against the exact solution.", "",
             "| problem | configuration | energy error after each basis | cumulative time (s) | rel L2 |",
             "| --- | --- | --- | --- | --- |"]
    lines += [f"| {' | '.join(map(str, r))} |" for r in rows]
    lines += ["", "## Estimator quality", "",
              "eta_i = max quotient for basis i; e_{i-1} = ||sigma - sigma_{i-1}||_a on the training "
              "rule (the Cauchy-Schwarz bound) and on the validation rule.", "",
              "| problem | output layer / init | basis | width | eta_i | e_{i-1} (train) | e_{i-1} (valid) | eta_i / e_{i-1} |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {k} | {o} | {b} | {w} | {e:.3e} | {t:.3e} | {v:.3e} | {r:.4f} |"
              for k, o, b, w, e, t, v, r in est_rows]
    lines += ["", "## FE sweep (Q2)", "", "| problem | mesh | dofs | relative energy error | time (s) |",
              "| --- | --- | --- | --- | --- |"]
    lines += [f"| {k} | {m} | {n} | {e:.2e} | {t:.3f} |" for k, m, n, e, t in fe_rows]
    record("gnn", values={"rows": rows, "estimator": est_rows, "fe": fe_rows}, markdown="\n".join(lines),
           results=OUT, argv=argv)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
        for ax, kind in zip(axes, ("mono", "coupled")):
            for (k, label), (t, e) in curves.items():
                if k == kind:
                    ax.loglog(t, e, "o-", label=label)
            for k, m, n, e, t in fe_rows:
                if k == kind:
                    ax.loglog([t], [e], "ks")
            ax.set_title(kind)
            ax.set_xlabel("training time (s)")
            ax.grid(True, which="both", alpha=0.3)
        axes[0].set_ylabel("relative energy error")
        axes[1].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(OUT / "gnn.png", dpi=120)
    except Exception as exc:  # the table is the result; the plot is a convenience
        print("plot skipped:", exc)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
