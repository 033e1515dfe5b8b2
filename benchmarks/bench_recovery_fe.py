"""Work-precision of the finite-element stress recovery, and the Eq. 11 derivative comparison.

    python benchmarks/bench_recovery_fe.py            # full study (meshes 16x8 .. 1024x512)
    python benchmarks/bench_recovery_fe.py --quick    # up to 256x128

Writes out/benchmarks/recovery_fe.md, recovery_fe.png and recovery_fe.json (harness.record); its
ratio: the Eq. 11 derivative's polyfit time over the FE smoothing's (each noise's fastest trial,
summed over noises). The Q1 / Q2 times to the same error are values, not ratios: they moved by
50 % between runs under load (single runs of the large meshes, interpolated).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from continuum import closures  # noqa: E402
from continuum.derivatives import derivative_fe, derivative_polyfit  # noqa: E402
from continuum.manufactured import dsigma_dy, manufactured_problem, sigma_exact  # noqa: E402
from continuum.recovery import l2_error, recover_fe  # noqa: E402

from harness import parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import machine, results_dir  # noqa: E402  (benchmarks/machine.py)

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--quick"]


def work_precision(max_n, kinds=("mono", "coupled")):
    rows = []
    for kind in kinds:
        p = manufactured_problem(kind)
        for order in (1, 2):
            n = 16
            while n <= max_n:
                best = None
                for _ in range(2 if n <= 256 else 1):  # best of two for small meshes
                    t0 = time.perf_counter()
                    sol = recover_fe(p, shape=(n, n // 2), order=order)
                    wall = time.perf_counter() - t0
                    if best is None or wall < best[0]:
                        best = (wall, sol)
                wall, sol = best
                err = l2_error(p, sol.evaluate, n=(160, 80))[0]
                rows.append(dict(kind=kind, order=order, mesh=f"{n}x{n // 2}", dofs=sol.ndofs, err=err,
                                 assemble=sol.timings["assemble"], solve=sol.timings["solve"], wall=wall))
                print(f"{kind:8s} Q{order} {n:5d}x{n // 2:<4d} dofs {sol.ndofs:8d} err {err:.3e} "
                      f"assemble {sol.timings['assemble']:.3f}s solve {sol.timings['solve']:.3f}s", flush=True)
                n *= 2
    return rows


def derivative_study(noises=(0.0, 0.005, 0.01, 0.02, 0.05), trials=5):
    """Flux by Eq. 11 from a noisy sigma22 on the paper's grid (75 points, y in [5, 20], 58 strains)."""
    y = np.linspace(5, 20, 75)
    g = np.linspace(5, 120, 58)
    Y, G = np.meshgrid(y, g, indexing="ij")
    sig = sigma_exact("all", Y, G)
    from continuum.manufactured import phi_exact

    k = closures.mobility_prefactor(1.0) * closures.hindrance_richardson_zaki(phi_exact("all", Y, G))
    j_exact = k * dsigma_dy("all", Y, G)
    rng = np.random.default_rng(0)
    rows = []
    for noise in noises:
        res = {"polyfit": [], "fe": []}
        times = {"polyfit": 0.0, "fe": 0.0}
        best = {"polyfit": np.inf, "fe": np.inf}
        for _ in range(trials):
            data = sig + noise * np.abs(sig).mean() * rng.standard_normal(sig.shape)
            t0 = time.perf_counter()
            _, d = derivative_polyfit(y, data, 20)
            times["polyfit"] += time.perf_counter() - t0
            best["polyfit"] = min(best["polyfit"], time.perf_counter() - t0)
            res["polyfit"].append(np.sqrt(np.mean((k * d - j_exact) ** 2)))
            t0 = time.perf_counter()
            _, d, _ = derivative_fe(y, data)
            times["fe"] += time.perf_counter() - t0
            best["fe"] = min(best["fe"], time.perf_counter() - t0)
            res["fe"].append(np.sqrt(np.mean((k * d - j_exact) ** 2)))
        rows.append(dict(noise=noise, poly=np.mean(res["polyfit"]), poly_sd=np.std(res["polyfit"]),
                         fe=np.mean(res["fe"]), fe_sd=np.std(res["fe"]), t_poly=times["polyfit"] / trials,
                         t_fe=times["fe"] / trials, best_poly=best["polyfit"], best_fe=best["fe"],
                         jscale=np.sqrt(np.mean(j_exact**2))))
        r = rows[-1]
        print(f"noise {noise:.3f}: flux RMSE polyfit {r['poly']:.3e} FE {r['fe']:.3e} "
              f"(time {r['t_poly']:.3f}s vs {r['t_fe']:.3f}s)", flush=True)
    return rows


def write(rows, drows, cmd):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    RESULTS.mkdir(parents=True, exist_ok=True)
    lines = ["# Finite-element stress recovery: work-precision", "",
             f"Command: `{cmd}`  ", f"Date: {time.strftime('%Y-%m-%d %H:%M')}; {machine()}; "
             "best of two runs for meshes up to 256x128.", "",
             "Manufactured problems of `continuum/manufactured.py` (relative L2 error against the closed form, "
             "160x80 Gauss points). Times in seconds; `solve` is SuperLU with a symmetric minimum-degree ordering up to 20000 dofs, above that CG preconditioned by the gamma-lumped banded operator (`continuum.recovery.solve_system`).", "",
             "| problem | element | mesh | dofs | rel. L2 error | assemble | solve | total |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['kind']} | Q{r['order']} | {r['mesh']} | {r['dofs']} | {r['err']:.3e} | "
                     f"{r['assemble']:.3f} | {r['solve']:.3f} | {r['wall']:.3f} |")
    lines += ["", "Cost growth (least-squares fit of log time against log dofs, meshes >= 128x64):", ""]
    for kind in sorted({r["kind"] for r in rows}):
        for order in (1, 2):
            sel = [r for r in rows if r["kind"] == kind and r["order"] == order and r["dofs"] >= 128 * 64]
            if len(sel) >= 2:
                d = np.log([r["dofs"] for r in sel])
                pa = np.polyfit(d, np.log([r["assemble"] for r in sel]), 1)[0]
                ps = np.polyfit(d, np.log([r["solve"] for r in sel]), 1)[0]
                lines.append(f"- {kind} Q{order}: assembly ~ dofs^{pa:.2f}, solve ~ dofs^{ps:.2f}")
    # equal-error comparison Q1 vs Q2
    lines += ["", "Time to reach a given error (interpolated along each curve, mono):", "",
              "| target error | Q1 time (s) | Q2 time (s) | Q1/Q2 |", "|---:|---:|---:|---:|"]
    ratios, q1_over_q2 = {}, {}
    for target in (1e-4, 1e-5, 1e-6):
        ts = []
        for order in (1, 2):
            sel = [r for r in rows if r["kind"] == "mono" and r["order"] == order]
            e = np.log([r["err"] for r in sel])
            t = np.log([r["wall"] for r in sel])
            if np.log(target) < e.min() or np.log(target) > e.max():
                ts.append(np.nan)
            else:
                ts.append(float(np.exp(np.interp(-np.log(target), -e, t))))
        ratio = ts[0] / ts[1] if np.all(np.isfinite(ts)) else float("nan")
        q1_over_q2[f"{target:.0e}"] = ratio if np.isfinite(ratio) else None
        lines.append(f"| {target:.0e} | {ts[0]:.3g} | {ts[1]:.3g} | {ratio:.3g} |")
    lines += ["", "## Eq. 11: flux from a noisy sigma22", "",
              "Paper's grid: 75 points in y in [5, 20], 58 strains in [5, 120]; Gaussian noise of the given fraction "
              "of mean |sigma22|, 5 trials; flux RMSE (Eq. 12) against the exact flux; RMS of the exact flux "
              f"{drows[0]['jscale']:.3e}.", "",
              "| noise | polyfit deg. 20 | FE smoothing (GCV) | FE / polyfit | time polyfit (s) | time FE (s) |",
              "|---:|---:|---:|---:|---:|---:|"]
    for r in drows:
        lines.append(f"| {r['noise']:.3f} | {r['poly']:.3e} +- {r['poly_sd']:.1e} | {r['fe']:.3e} +- {r['fe_sd']:.1e} "
                     f"| {r['fe'] / r['poly']:.3f} | {r['t_poly']:.4f} | {r['t_fe']:.4f} |")
    t_poly, t_fe = sum(r["best_poly"] for r in drows), sum(r["best_fe"] for r in drows)
    ratios["Eq. 11 derivative: polyfit time / FE smoothing time"] = t_poly / t_fe
    record("recovery_fe", ratios=ratios, values={"work_precision": rows, "derivative": drows,
                                                     "q1_over_q2_time_to_error": q1_over_q2},
           markdown="\n".join(lines), results=RESULTS)

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for kind, ls in (("mono", "-"), ("coupled", "--")):
        for order, mk in ((1, "o"), (2, "s")):
            sel = [r for r in rows if r["kind"] == kind and r["order"] == order]
            ax[0].loglog([r["wall"] for r in sel], [r["err"] for r in sel], ls=ls, marker=mk, label=f"{kind} Q{order}")
    ax[0].set_xlabel("wall time (s)")
    ax[0].set_ylabel("relative L2 error")
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    ax[1].loglog([r["noise"] for r in drows[1:]], [r["poly"] for r in drows[1:]], "o-", label="polyfit deg. 20")
    ax[1].loglog([r["noise"] for r in drows[1:]], [r["fe"] for r in drows[1:]], "s-", label="FE smoothing")
    ax[1].set_xlabel("relative noise on sigma22")
    ax[1].set_ylabel("flux RMSE")
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(RESULTS / "recovery_fe.png", dpi=110)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    rows = work_precision(256 if args.quick else 1024)
    drows = derivative_study()
    write(rows, drows, "python benchmarks/bench_recovery_fe.py" + (" --quick" if args.quick else ""))


if __name__ == "__main__":
    main()
