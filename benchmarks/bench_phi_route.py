"""Particle stress from volume fraction alone: accuracy against noise, grid and cost, per smoother.

    python benchmarks/bench_phi_route.py                 # all parts (~30 min on 2 cores)
    python benchmarks/bench_phi_route.py --parts sweep   # one part: sweep, seeds, bi, gnn
    python benchmarks/bench_phi_route.py --parts sweep --quick   # the 64 x 32 grid, noise 0 and 0.009 only

Truth: the forward balance model of the paper's channel (h = 20a, phi_B = 0.4, closure
defaults; P3, 256 elements per half gap, tol 1e-7) sampled on Gauss-Legendre grids of the
paper's window y in (5a, 35a), gamma in (1, 200). A measurement keeps phi only, with
sampling noise of rms 0, 0.003, 0.009, 0.02 (white, or correlated along gamma over 5
strain units), and U_z(gamma) (the measured flow). Every route: Eq. 22 flux ->
least-squares recovery of sigma22 on (5a, 35a) x (20, 200) with the truth's hindrance
(Richardson-Zaki, alpha = 5) and the boundary stress of the closure on the smoothed phi;
error = relative L2 of sigma22 against the truth on the data points of the recovery
window, "sign" = points recovered >= 0 where the truth is below -0.05 sigma_w.

Smoothers (continuum.conservation, inverse.phi_fit):
  fe      y-integral first, penalised spline in ln(1 + gamma/5), noise-aware GCV (data-driven)
  prior   fe on the residual from a calibrated model (K_n, xi, phi_m fitted): model-regularised
  rows    scipy's smoothing spline per row phi(y_i, .) in gamma, GCV (the plain baseline)
  gnn     the paper's phi^GNN (bases added to the noise level), differentiated by autograd

Parts: ``sweep`` (error against noise level and grid for fe, prior, rows), ``seeds`` (five
seeds, white and correlated noise, both routes, FE and GNN recovery), ``bi`` (Howard
bidisperse, beta = 0.5, both routes), ``gnn`` (phi^GNN against fe at two grids).
Times: wall seconds of the smoother (and of the calibration for prior) on this machine.
Beside phi_route.md, phi_route.json (harness.record: the sweep's rows as values; no speed ratio,
the accuracy is the result).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from continuum.conservation import flux_from_phi
from continuum.momentum import closure_flow, closure_stress
from continuum.profiles import Profiles
from continuum.recovery import RecoveryProblem, recover_fe
from continuum.sbm import ChannelSBM, SBMNumerics, SBMParams, to_profiles
from continuum.synthetic import sampling_noise, sbm_measurement
from inverse.calibration import calibrate

from harness import parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

OUT = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--parts", "sweep", "--quick"]
WINDOW = (5.0, 35.0, 20.0, 200.0)
GRIDS = ((64, 32), (128, 64), (256, 128))
NOISES = (0.0, 0.003, 0.009, 0.02)


def model_on_grid(params, prof):
    solver = ChannelSBM(params, SBMNumerics())
    states, times, _ = solver.integrate(prof.gamma)
    return to_profiles(solver, states, times, prof.y, prof.gamma)


def recover(truth, phis, fluxes, params, method="fe"):
    """Recovered sigma22 per species against the truth: {species: (rel L2, sign errors)}, seconds."""
    species = list(fluxes)
    msp = list(params.species)
    P = np.stack([phis[s] for s in msp])
    flow = closure_flow(params, truth.y, P)
    from scipy.interpolate import CubicSpline

    y0 = WINDOW[0]
    at = CubicSpline(truth.y, P, axis=1)(np.array([y0]))
    g0 = closure_stress(params, [y0], at, flow["gdot_nl"])[:, 0, :]
    prof = Profiles(truth.y, truth.gamma, {s: {"phi": phis[s], "flux": fluxes[s]} for s in species}, dict(truth.attrs))
    hind = "richardson-zaki" if len(species) == 1 else "shauly"
    prob = RecoveryProblem.from_profiles(prof, window=WINDOW, hindrance=hind, boundary_stress=g0)
    t0 = time.perf_counter()
    if method == "fe":
        sol = recover_fe(prob, (64, 32), 2)
    else:
        import torch

        from inverse.gnn import recover_gnn

        torch.set_num_threads(1)
        sol = recover_gnn(prob, tol=0.0, n_bases=3, quadrature=(64, 32), epochs=200, validation=None)
    sec = time.perf_counter() - t0
    m = (truth.gamma >= WINDOW[2]) & (truth.gamma <= WINDOW[3])
    Y, G = np.meshgrid(truth.y, truth.gamma[m], indexing="ij")
    S = sol.evaluate(Y, G)
    sw = truth.attrs["sigma_w"]
    out = {}
    for i, s in enumerate(species):
        T = truth.field("sigma22", s)[:, m]
        out[s] = (float(np.linalg.norm(S[i] - T) / np.linalg.norm(T)), int(np.sum((S[i] >= 0) & (T < -0.05 * sw))))
    return out, sec


def flux_error(truth, fluxes):
    m = (truth.gamma >= WINDOW[2]) & (truth.gamma <= WINDOW[3])
    return {s: float(np.linalg.norm((j - truth.field("flux", s))[:, m]) / np.linalg.norm(truth.field("flux", s)[:, m]))
            for s, j in fluxes.items()}


def measure(truth, rms, ell, seed):
    species = ["large", "small"] if truth.bidisperse() else ["all"]
    return {s: truth.field("phi", s) + (sampling_noise(truth.shape, truth.gamma, rms, ell, seed + 7 * i) if rms else 0.0)
            for i, s in enumerate(species)}


def route(truth, data, smoother, params, fit_names=("K_n", "xi", "phi_m")):
    """(phis, fluxes, seconds, note) of one route on the measurement ``data`` (dict species -> phi)."""
    U = np.asarray(truth.attrs["bulk_velocity"])
    t0 = time.perf_counter()
    prior, note = {}, ""
    if smoother == "prior":
        meas = Profiles(truth.y, truth.gamma, {s: {"phi": v} for s, v in data.items()}, dict(truth.attrs))
        fit = calibrate(meas, list(fit_names), params)
        model = model_on_grid(fit.params, truth)
        prior = {s: (model.field("phi", s), model.field("flux", s)) for s in data}
        note = ", ".join(f"{n} {v:.4g}+-{e:.2g}" for n, v, e in zip(fit.names, fit.values, fit.std_errors))
    phis, fluxes = {}, {}
    for s, phi in data.items():
        if smoother == "gnn":
            import torch

            from inverse.phi_fit import flux_from_phi_gnn

            torch.set_num_threads(1)
            r = flux_from_phi_gnn(truth.y, truth.gamma, phi, H_y=40.0, bulk_velocity=U, epochs=200, max_bases=5)
            note = f"{r.info['n_bases']} bases ({r.info['stopped']})"
        else:
            r = flux_from_phi(truth.y, truth.gamma, phi, H_y=40.0, bulk_velocity=U,
                              smoother="fe" if smoother == "prior" else smoother, prior=prior.get(s))
        phis[s], fluxes[s] = r.phi, r.flux
    return phis, fluxes, time.perf_counter() - t0, note


def part_sweep(lines, rows_out):
    lines += ["## Error against noise level and grid (one seed per cell, white noise)", "",
              "| grid | noise rms | smoother | sigma22 rel. L2 | sign errors | flux rel. L2 | smoother [s] | note |",
              "|---|---|---|---|---|---|---|---|"]
    params = SBMParams()
    for shape in GRIDS:
        truth = sbm_measurement(shape=shape)
        for rms in NOISES:
            data = measure(truth, rms, 0.0, seed=1)
            for sm in ("fe", "prior", "rows"):
                phis, fluxes, sec, note = route(truth, data, sm, params)
                err, _ = recover(truth, phis, fluxes, params)
                e, sign = err["all"]
                fe_ = flux_error(truth, fluxes)["all"]
                rows_out.append((shape, rms, sm, e, sec))
                lines.append(f"| {shape[0]} x {shape[1]} | {rms:g} | {sm} | {e:.3g} | {sign} | {fe_:.3g} | {sec:.2f} | {note} |")
                print(lines[-1], flush=True)
    lines.append("")


def part_seeds(lines):
    lines += ["## Five noise seeds, rms 0.009, 256 x 128, per route, FE and GNN recovery", "",
              "GNN recovery: 3 bases, 64 x 32 Gauss-Legendre points, 200 epochs per basis (CPU budget).", "",
              "| noise | route | seed | FE sigma22 rel. L2 | FE sign | GNN sigma22 rel. L2 | GNN sign | flux rel. L2 | route [s] | GNN [s] |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    params = SBMParams()
    truth = sbm_measurement()
    summary = {}
    for ell in (0.0, 5.0):
        for sm, label in (("fe", "data-driven"), ("prior", "model-regularised")):
            for seed in range(11, 16):
                data = measure(truth, 0.009, ell, seed)
                phis, fluxes, sec, _ = route(truth, data, sm, params)
                efe, _ = recover(truth, phis, fluxes, params, "fe")
                egn, tg = recover(truth, phis, fluxes, params, "gnn")
                summary.setdefault((ell, label), []).append((efe["all"][0], egn["all"][0]))
                lines.append(f"| {'white' if not ell else 'corr. 5'} | {label} | {seed} | {efe['all'][0]:.3g} | "
                             f"{efe['all'][1]} | {egn['all'][0]:.3g} | {egn['all'][1]} | "
                             f"{flux_error(truth, fluxes)['all']:.3g} | {sec:.1f} | {tg:.1f} |")
                print(lines[-1], flush=True)
    lines += ["", "| noise | route | FE mean +- std (max) | GNN mean +- std (max) |", "|---|---|---|---|"]
    for (ell, label), v in summary.items():
        v = np.array(v)
        lines.append(f"| {'white' if not ell else 'corr. 5'} | {label} | {v[:, 0].mean():.3g} +- {v[:, 0].std():.2g} "
                     f"({v[:, 0].max():.3g}) | {v[:, 1].mean():.3g} +- {v[:, 1].std():.2g} ({v[:, 1].max():.3g}) |")
    lines.append("")


def part_bi(lines):
    lines += ["## Bidisperse (Howard, lambda = 0.6, beta = 0.5), rms 0.009 on each species, 256 x 128", "",
              "Model-regularised route: K_n, xi, phi_mono_c fitted to phi_L and phi_S together; recovery with the "
              "Shauly hindrance and the closure's g per species.", "",
              "| route | seed | large rel. L2 | small rel. L2 | sign (L, S) | flux rel. L2 (L, S) | route [s] | note |",
              "|---|---|---|---|---|---|---|---|"]
    params = SBMParams(kind="bidisperse", lam=0.6, beta=0.5)
    truth = sbm_measurement(params)
    for sm, label in (("fe", "data-driven"), ("prior", "model-regularised")):
        for seed in (11, 12, 13):
            data = measure(truth, 0.009, 0.0, seed)
            phis, fluxes, sec, note = route(truth, data, sm, params, fit_names=("K_n", "xi", "phi_mono_c"))
            err, _ = recover(truth, phis, fluxes, params)
            fl = flux_error(truth, fluxes)
            lines.append(f"| {label} | {seed} | {err['large'][0]:.3g} | {err['small'][0]:.3g} | "
                         f"{err['large'][1]}, {err['small'][1]} | {fl['large']:.3g}, {fl['small']:.3g} | {sec:.1f} | {note} |")
            print(lines[-1], flush=True)
    lines.append("")


def part_gnn(lines):
    lines += ["## The paper's route: phi^GNN (autograd strain derivative) against the spline smoother", "",
              "phi^GNN: L2 Galerkin network in (y, ln(1 + gamma/5)), widths 20, 40, 80, ..., 200 epochs per basis, "
              "bases added until the residual meets the estimated noise level (at most 5); one torch thread.", "",
              "| grid | noise rms | smoother | sigma22 rel. L2 | sign | flux rel. L2 | smoother [s] | note |",
              "|---|---|---|---|---|---|---|---|"]
    params = SBMParams()
    for shape, noises in (((128, 64), (0.003, 0.009, 0.02)), ((256, 128), (0.009,))):
        truth = sbm_measurement(shape=shape)
        for rms in noises:
            data = measure(truth, rms, 0.0, seed=1)
            for sm in ("gnn", "fe"):
                phis, fluxes, sec, note = route(truth, data, sm, params)
                err, _ = recover(truth, phis, fluxes, params)
                lines.append(f"| {shape[0]} x {shape[1]} | {rms:g} | {sm} | {err['all'][0]:.3g} | {err['all'][1]} | "
                             f"{flux_error(truth, fluxes)['all']:.3g} | {sec:.1f} | {note} |")
                print(lines[-1], flush=True)
    lines.append("")


def plot(rows_out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = {"fe": "-o", "prior": "-s", "rows": ":x"}
    for (shape, color) in zip(GRIDS, ("C0", "C1", "C2")):
        for sm, st in styles.items():
            rr = [r for r in rows_out if r[0] == shape and r[2] == sm]
            if not rr:
                continue
            x = [max(r[1], 1e-3) for r in rr]
            axes[0].loglog(x, [r[3] for r in rr], st, color=color, label=f"{sm} {shape[0]}x{shape[1]}")
            axes[1].loglog([r[4] for r in rr], [r[3] for r in rr], st, color=color)
    axes[0].set_xlabel("noise rms on phi (0 drawn at 1e-3)")
    axes[0].set_ylabel("sigma22 relative L2 error")
    axes[1].set_xlabel("smoother wall time [s]")
    axes[0].legend(fontsize=6, ncol=3)
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    fig.suptitle("phi-only route: recovered sigma22 against noise, grid and cost")
    fig.tight_layout()
    fig.savefig(OUT / "phi_route.png", dpi=110)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--parts", default="sweep,seeds,bi,gnn")
    ap.add_argument("--quick", action="store_true", help="sweep: the 64 x 32 grid and noise 0, 0.009 only")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    if args.quick:
        global GRIDS, NOISES
        GRIDS, NOISES = GRIDS[:1], (0.0, 0.009)
    parts = [p.strip() for p in args.parts.split(",")]
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    import os
    import platform

    lines = ["# Stress from volume fraction alone (Eq. 22): work-precision", "",
             f"Command: `python benchmarks/bench_phi_route.py --parts {args.parts}{' --quick' if args.quick else ''}`; machine: {platform.machine()} CPU, "
             f"{os.cpu_count()} cores (shared container), one thread per solver.", "",
             " ".join(__doc__.split("\n\n")[2].split()), ""]
    rows_out = []
    for p in parts:
        {"sweep": lambda: part_sweep(lines, rows_out), "seeds": lambda: part_seeds(lines),
         "bi": lambda: part_bi(lines), "gnn": lambda: part_gnn(lines)}[p]()
    lines.append(f"Total {time.perf_counter() - t0:.0f} s.")
    name = "phi_route" if parts == ["sweep", "seeds", "bi", "gnn"] else "phi_route_" + "_".join(parts)
    values = {"sweep": [dict(grid=list(shape), noise=rms, smoother=sm, rel_l2=e, seconds=sec)
                        for shape, rms, sm, e, sec in rows_out], "seconds": time.perf_counter() - t0}
    record(name, values=values, markdown="\n".join(lines), results=OUT, argv=argv, study="phi_route")
    if rows_out:
        plot(rows_out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
