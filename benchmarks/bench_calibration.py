"""Calibration of the balance model from volume fraction: accuracy, honesty of the error bars, cost.

    python benchmarks/bench_calibration.py       # writes out/benchmarks/calibration.md (~10 min)
    python benchmarks/bench_calibration.py --seeds 1   # one noise seed per case (smoke run, ~1 min)
    (and calibration.json, harness.record: fits, walls and coverage as values; no speed ratio)

Data: the forward model of the paper's channel on the paper's 256 x 128 Gauss-Legendre grid of
y in (5a, 35a), gamma in (1, 200) (truth: P3, 256 elements per half gap, tol 1e-7), phi only.

1. Noise free, truth alpha = 4.5, K_n = 0.9, xi = 0.6, phi_m = 0.66, fit of all four from the
   defaults (5, 0.75, 1, 0.68): relative errors and wall time (the item "four parameters in at
   most 30 s on 2 cores").
2. Ten noise seeds, white, rms 0.009, truth = closure defaults: fits of (K_n, xi, phi_m) and of
   (alpha, K_n, xi, phi_m); per parameter the z-score (fit - truth) / reported standard error;
   coverage = share of |z| < 2 (0.95 expected), std(z) (1 expected).
3. The same with noise correlated along gamma over 5 strain units, the noise model estimated
   (whitened residuals) and, for comparison, assumed white: the white assumption reports
   standard errors that are too small (std(z) >> 1).
4. Degenerate pairs: K_n with lambda_2 (only their product enters) and the correlations found.
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

from continuum.profiles import Profiles
from continuum.sbm import SBMParams
from continuum.smoothing import NoiseModel
from continuum.synthetic import sampling_noise, sbm_measurement
from inverse.calibration import calibrate

from harness import command, parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

OUT = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--seeds", "1"]
OFF = dict(alpha=4.5, K_n=0.9, xi=0.6, phi_m=0.66)
DEFAULT = dict(alpha=5.0, K_n=0.75, xi=1.0, phi_m=0.68)


def noisy(truth, rms, seed, ell=0.0):
    return Profiles(truth.y, truth.gamma, {"all": {"phi": truth.field("phi") + sampling_noise(
        truth.shape, truth.gamma, rms, ell, seed)}}, dict(truth.attrs))


def coverage_rows(truth, names, ell, noise_model, lines, label, seeds=10):
    z = {n: [] for n in names}
    walls = []
    warn = set()
    for seed in range(200, 200 + seeds):
        res = calibrate(noisy(truth, 0.009, seed, ell), names, SBMParams(K_n=0.6, xi=1.4, phi_m=0.7, alpha=5.4)
                        if "alpha" in names else SBMParams(K_n=0.6, xi=1.4, phi_m=0.7), noise=noise_model)
        walls.append(res.wall)
        for n, v, e in zip(res.names, res.values, res.std_errors):
            z[n].append((v - DEFAULT[n]) / e)
        warn.update(w.split(" (")[0] for w in res.warnings)
        lines.append(f"| {label} | {seed} | " + " | ".join(f"{v:.4g} +- {e:.2g}" for v, e in zip(res.values, res.std_errors))
                     + f" | {res.chi2_reduced:.3f} | {res.wall:.1f} |")
        print(lines[-1], flush=True)
    allz = np.concatenate([np.asarray(v) for v in z.values()])
    summary = (f"{label}: |z| < 2 for {int(np.sum(np.abs(allz) < 2))} of {allz.size} fitted values "
               f"({np.mean(np.abs(allz) < 2):.2f}); std(z) " + ", ".join(f"{n} {np.std(v):.2f}" for n, v in z.items())
               + f"; max |z| {np.abs(allz).max():.2f}; wall {np.mean(walls):.1f} s mean, {np.max(walls):.1f} s max"
               + (f"; warnings: {'; '.join(sorted(warn))}" if warn else ""))
    return summary


def linearised_coverage(truth, names=("K_n", "xi", "phi_m"), seeds=range(200, 400)):
    """Ten seeds judge the error bars only roughly (std(z) of 10 draws scatters by ~25%); the linearised
    estimator delta = (J^T J)^-1 J^T e with the model's own Jacobian at the truth, over 200 seeds of the same
    noise, checks them properly."""
    from continuum.sbm import SBMNumerics
    from inverse.calibration import _Model

    model = _Model(SBMParams(), list(names), SBMNumerics(newton_tol=1e-11), truth.y, truth.gamma, ("all",), ("phi",))
    theta = np.array([DEFAULT[n] for n in names])
    scale = [("linear", None) if n in ("phi_m",) else ("log", None) for n in names]
    _, cols = model.jacobian(theta, scale)
    J = np.column_stack([c[("phi", "all")].ravel() for c in cols]) / 0.009
    C = np.linalg.inv(J.T @ J)
    jac = np.array([t if k == "log" else 1.0 for t, (k, _) in zip(theta, scale)])
    predicted = np.sqrt(np.diag(C)) * jac
    est = np.array([C @ (J.T @ (sampling_noise(truth.shape, truth.gamma, 0.009, 0.0, s).ravel() / 0.009))
                    for s in seeds]) * jac
    z = est / predicted
    batches = [np.std(est[k:k + 10, 0]) / predicted[0] for k in range(0, len(est), 10)]
    return ["## Error bars checked on 200 seeds (linearised estimator)", "",
            "| parameter | reported standard error | std over 200 seeds | share |z| < 2 |", "|---|---|---|---|"] + [
        f"| {n} | {p:.4g} | {np.std(est[:, i]):.4g} | {np.mean(np.abs(z[:, i]) < 2):.3f} |"
        for i, (n, p) in enumerate(zip(names, predicted))] + [
        "", f"std of K_n over batches of ten seeds, relative to the reported error: min {min(batches):.2f}, "
            f"max {max(batches):.2f} (seeds 200-209, the batch of the tables above: {batches[0]:.2f}).", ""]


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--seeds", type=int, default=10, help="noise seeds per coverage case (200, 201, ...)")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    t_all = time.perf_counter()
    lines = ["# Calibration of the balance model from phi", "",
             f"Command: `{command('calibration', argv)}`; machine: {platform.machine()} CPU, 2 cores (shared "
             "container), one process.", "", __doc__.split("\n\n", 2)[2].strip(), ""]
    off = sbm_measurement(SBMParams(**OFF))
    res = calibrate(off, list(OFF), SBMParams(), noise=NoiseModel(0.009))
    lines += ["## 1. Noise free, four parameters", "", "| parameter | truth | start | fitted | relative error |",
              "|---|---|---|---|---|"]
    for n, v in zip(res.names, res.values):
        lines.append(f"| {n} | {OFF[n]:g} | {DEFAULT[n]:g} | {v:.5g} | {v / OFF[n] - 1:+.2e} |")
    lines += ["", f"Wall time {res.wall:.1f} s ({res.nfev} model runs, {res.njev} Jacobians, {res.solves} forward "
              f"solves); rmse of phi {res.rmse['all/phi']:.2g}; correlations " + "; ".join(
                  f"{a}-{b} {res.correlation[i, j]:+.3f}" for i, a in enumerate(res.names)
                  for j, b in enumerate(res.names) if j > i), ""]
    print("\n".join(lines[-8:]), flush=True)
    truth = sbm_measurement()
    summaries = []
    for names, ell, nm, label in ((["K_n", "xi", "phi_m"], 0.0, None, "3 par., white"),
                                  (["alpha", "K_n", "xi", "phi_m"], 0.0, None, "4 par., white"),
                                  (["K_n", "xi", "phi_m"], 5.0, None, "3 par., corr. 5, estimated"),
                                  (["K_n", "xi", "phi_m"], 5.0, NoiseModel(0.009, 0.0), "3 par., corr. 5, assumed white")):
        lines += [f"## {label}", "", "| case | seed | " + " | ".join(names) + " | reduced chi^2 | wall [s] |",
                  "|---|---|" + "---|" * len(names) + "---|---|"]
        summaries.append(coverage_rows(truth, names, ell, nm, lines, label, args.seeds))
        lines += ["", summaries[-1], ""]
    lines += linearised_coverage(truth)
    deg = calibrate(truth, ["K_n", "lambda_2"], SBMParams(), noise=NoiseModel(0.009))
    lines += ["## Degenerate pairs", "", f"K_n, lambda_2 (noise free): correlation {deg.correlation[0, 1]:+.5f}; "
              f"product K_n lambda_2 = {deg.values[0] * deg.values[1]:.5f} (truth 0.6); warnings: "
              + "; ".join(deg.warnings), "", "## Summary", ""] + [f"- {s}" for s in summaries]
    lines += ["", f"Total {time.perf_counter() - t_all:.0f} s."]
    values = {"four_parameters": {"names": list(res.names), "values": list(res.values), "truth": OFF,
                                  "wall": res.wall, "forward_solves": res.solves},
              "coverage": summaries, "degenerate_correlation": float(deg.correlation[0, 1]),
              "seconds": time.perf_counter() - t_all}
    record("calibration", values=values, markdown="\n".join(lines), results=OUT, argv=argv)
    print("\n".join(lines[-8:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
