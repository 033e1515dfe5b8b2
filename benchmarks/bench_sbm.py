"""Work-precision of the forward SBM, and its speed against a plain finite-volume BDF solution,
at two accuracy targets (1e-4 and 1e-6).

The paper's monodisperse channel (h = 20a, phi_B = 0.4, Morris-Boulay defaults) to gamma = 400.
Error: max |phi - phi_ref| over y in [0, h] (401 points) and the output strains 0.5 ... 400.
phi_ref: P3, 2048 elements per half gap, tol 1e-10; its own error is estimated by a second
reference (P3, 1024 elements, tol 1e-10) and reported.

1. FE sweep: error against wall time over element order, mesh size n_y and time tolerance.
2. FV sweep: a finite-volume method of lines (cell averages, centred face fluxes, the same
   model) integrated by scipy's BDF (solve_ivp, banded Jacobian sparsity) over cells and rtol,
   fine enough to reach 1e-6 where it can.
3. For each target: the cheapest FE setting and the cheapest FV setting whose error is at most
   the target (the three cheapest of each sweep timed again in the same run, interleaved, best
   of 5 FE and 3 FV runs, the fastest kept); the ratio FV/FE is reported (>= 1: the FE solver
   is at least as fast at equal accuracy).

    .venv/bin/python benchmarks/bench_sbm.py     # writes out/benchmarks/sbm.md and sbm.png (~10 min)
    .venv/bin/python benchmarks/bench_sbm.py --quick   # coarse reference, short sweeps, target 1e-4 only

Also writes sbm.json (harness.record); its ratios, per target: the FV-BDF time over the FE time at
equal accuracy (both timed again, interleaved, in the same run).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp

from continuum import closures
from continuum.sbm import ChannelSBM, SBMNumerics, SBMParams

from harness import parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import machine, results_dir  # noqa: E402  (benchmarks/machine.py)

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--quick"]
STRAINS = np.array([0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 300.0, 400.0])
PARAMS = SBMParams()
Y = np.linspace(0.0, PARAMS.h, 401)
TARGETS = (1e-4, 1e-6)
REFERENCE = dict(order=3, n_y=2048, tol=1e-10)
REFERENCE_CHECK = dict(order=3, n_y=1024, tol=1e-10)
# FE sweep: (order, n_y values, tol values, method); the first blocks aim at 1e-4, the others at 1e-6
FE_SWEEP = [
    (1, (128, 256, 512), (1e-4, 1e-5), "esdirk3"),
    (2, (64, 96, 128, 192), (1e-4, 5e-5, 3e-5, 1e-5), "esdirk3"),
    (3, (32, 48, 64, 96), (1e-4, 5e-5, 3e-5, 1e-5), "esdirk3"),
    (2, (384, 512, 768), (1e-7, 3e-8, 1e-8), "esdirk3"),
    (3, (128, 192, 256), (3e-7, 1e-7, 3e-8), "esdirk3"),
    (3, (128, 192, 256), (3e-7, 1e-7, 3e-8), "esdirk4"),
]
# FV sweep: (cells, rtol values); rtol loops stop once the error no longer improves
FV_SWEEP = [
    (1024, (1e-4, 1e-5, 1e-6)),
    (1448, (1e-4, 1e-5, 1e-6)),
    (2048, (1e-4, 1e-5, 1e-6)),
    (2896, (1e-4, 1e-5, 1e-6)),
    (4096, (1e-6, 1e-7, 1e-8)),
    (8192, (1e-7, 1e-8)),
    (11585, (1e-7, 1e-8)),
    (16384, (1e-7, 1e-8, 1e-9)),
]


def run_fe(repeat=1, **num):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        s = ChannelSBM(PARAMS, SBMNumerics(**num))
        out, _, _ = s.integrate(STRAINS)
        best = min(best, time.perf_counter() - t0)
    P = s.probes(Y)[0]
    return np.array([P @ x for x in out]), best, s.stats


class FiniteVolumeSBM:
    """Plain cell-centred finite volumes for the same half-channel model (independent code)."""

    def __init__(self, p: SBMParams, n):
        self.p, self.n = p, n
        self.dy = p.h / n
        self.yc = (np.arange(n) + 0.5) * self.dy
        self.m = closures.mobility_prefactor(1.0)

    def rhs(self, gamma, phi):
        p, dy = self.p, self.dy
        eta_s = closures.eta_s_morris_boulay(phi, p.phi_m, p.K_s)
        eta_n = closures.eta_n_morris_boulay(phi, p.phi_m, p.K_n)
        gdot = p.f_D * (p.h - self.yc) / eta_s
        U_max = np.sum(gdot) * dy
        gnl = closures.shear_rate_nonlocal(U_max, p.h, 1.0, p.xi)
        sigma = -p.lambda_2 * eta_n * (gdot + gnl)
        f_face = closures.hindrance_richardson_zaki(0.5 * (phi[1:] + phi[:-1]), p.alpha)
        j = np.zeros(self.n + 1)
        j[1:-1] = self.m * f_face * np.diff(sigma) / dy
        u_face = np.concatenate([[0.0], np.cumsum(gdot) * dy])
        u_c = 0.5 * (u_face[1:] + u_face[:-1])
        U_z = np.sum(phi * u_c) / np.sum(phi)
        return -(p.h / U_z) * np.diff(j) / dy

    def solve(self, rtol, atol):
        n = self.n
        pattern = sp.diags([np.ones(n - 1), np.ones(n), np.ones(n - 1)], [-1, 0, 1])
        sol = solve_ivp(self.rhs, (0.0, STRAINS[-1]), np.full(n, self.p.phi_B), method="BDF", t_eval=STRAINS,
                        rtol=rtol, atol=atol, jac_sparsity=pattern)
        if not sol.success:
            raise RuntimeError(sol.message)
        return sol


def run_fv(n, rtol, repeat=1):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fv = FiniteVolumeSBM(PARAMS, n)
        sol = fv.solve(rtol, 1e-2 * rtol)
        best = min(best, time.perf_counter() - t0)
    # cell averages -> point values: linear reconstruction, with the symmetric/no-flux ends held flat
    yc = np.concatenate([[0.0], fv.yc, [PARAMS.h]])
    phi = np.array([np.interp(Y, yc, np.concatenate([[1.5 * s[0] - 0.5 * s[1]], s, [1.5 * s[-1] - 0.5 * s[-2]]]))
                    for s in sol.y.T])
    return phi, best, sol.nfev


def quick():
    """The --quick settings: a coarser reference, the first FE and FV settings, target 1e-4 only."""
    global REFERENCE, REFERENCE_CHECK, FE_SWEEP, FV_SWEEP, TARGETS
    REFERENCE, REFERENCE_CHECK = dict(order=3, n_y=256, tol=1e-8), dict(order=3, n_y=128, tol=1e-8)
    FE_SWEEP = [(2, (64, 96), (1e-4,), "esdirk3"), (3, (32, 64), (1e-4, 5e-5), "esdirk3")]
    FV_SWEEP = [(1024, (1e-4, 1e-5)), (1448, (1e-4,))]
    TARGETS = (1e-4,)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="coarse reference and short sweeps (smoke run)")
    args = ap.parse_args(argv)
    if args.quick:
        quick()
    t_all = time.perf_counter()
    ref, tref, _ = run_fe(**REFERENCE)
    chk, tchk, _ = run_fe(**REFERENCE_CHECK)
    ref_err = float(np.max(np.abs(chk - ref)))
    print(f"reference {REFERENCE}: {tref:.1f} s; check {REFERENCE_CHECK}: {tchk:.1f} s, difference {ref_err:.1e}")
    fe_rows = []
    for order, ns, tols, method in FE_SWEEP:
        for tol in tols:
            for n in ns:
                num = dict(order=order, n_y=n, tol=tol, method=method)
                phi, wall, st = run_fe(repeat=3 if tol >= 1e-5 else 1, **num)
                err = float(np.max(np.abs(phi - ref)))
                fe_rows.append(dict(num, wall=wall, err=err, steps=st.steps, newton=st.newton))
                print(f"{_fe_name(num)}: {wall:7.3f} s  err {err:.2e}  steps {st.steps}", flush=True)
    fv_rows = []
    for n, rtols in FV_SWEEP:
        last = np.inf
        for rtol in rtols:
            phi, wall, nfev = run_fv(n, rtol)
            err = float(np.max(np.abs(phi - ref)))
            fv_rows.append(dict(cells=n, rtol=rtol, wall=wall, err=err, nfev=nfev))
            print(f"FV-BDF n={n:5d} rtol={rtol:.0e}: {wall:7.3f} s  err {err:.2e}  nfev {nfev}", flush=True)
            if err > 0.8 * last:
                break
            last = err
    d = SBMNumerics()
    phi_d, wall_d, st_d = run_fe(repeat=5, order=d.order, n_y=d.n_y, tol=d.tol, method=d.method)
    err_d = float(np.max(np.abs(phi_d - ref)))
    verdicts = []
    for target in TARGETS:
        verdicts.append(compare(target, fe_rows, fv_rows))
        print(_verdict(verdicts[-1]))
    total = time.perf_counter() - t_all
    _write(fe_rows, fv_rows, verdicts, (err_d, wall_d, st_d), ref_err, tref, total, args.quick)


def compare(target, fe_rows, fv_rows, n_candidates=3):
    """Cheapest FE and FV settings with error <= target: the n_candidates cheapest of each sweep are
    timed again, interleaved (FE best of 5, FV best of 3), and the fastest of each is kept."""
    fe_ok = sorted([r for r in fe_rows if r["err"] <= target], key=lambda r: r["wall"])[:n_candidates]
    fv_ok = sorted([r for r in fv_rows if r["err"] <= target], key=lambda r: r["wall"])[:n_candidates]
    v = dict(target=target, fe=None, fv=None, ratio=None)
    if not fv_ok:
        v["fv_best"] = min(fv_rows, key=lambda r: r["err"])
    fe_t = [np.inf] * len(fe_ok)
    fv_t = [np.inf] * len(fv_ok)
    for k in range(5):
        for i, r in enumerate(fe_ok):
            fe_t[i] = min(fe_t[i], run_fe(order=r["order"], n_y=r["n_y"], tol=r["tol"], method=r["method"])[1])
        if k < 3:
            for i, r in enumerate(fv_ok):
                fv_t[i] = min(fv_t[i], run_fv(r["cells"], r["rtol"])[1])
    if fe_ok:
        i = int(np.argmin(fe_t))
        v["fe"] = dict(fe_ok[i], wall=fe_t[i])
    if fv_ok:
        i = int(np.argmin(fv_t))
        v["fv"] = dict(fv_ok[i], wall=fv_t[i])
    if v["fe"] and v["fv"]:
        v["ratio"] = v["fv"]["wall"] / v["fe"]["wall"]
    return v


def _fe_name(r):
    return f"P{r['order']}, n_y = {r['n_y']}, {r['method']}, tol {r['tol']:.0e}"


def _verdict(v):
    t = v["target"]
    if v["fe"] is None:
        return f"target {t:.0e}: no FE setting of the sweep reached it"
    fe = v["fe"]
    s = f"target {t:.0e}: FE {_fe_name(fe)}: error {fe['err']:.2e}, {fe['wall']:.3f} s; "
    if v["fv"] is None:
        b = v["fv_best"]
        return s + (f"no FV-BDF setting of the sweep reached it (best: {b['cells']} cells, rtol {b['rtol']:.0e}, "
                    f"error {b['err']:.2e}, {b['wall']:.1f} s): the FE solver wins by default")
    fv = v["fv"]
    return s + (f"FV-BDF {fv['cells']} cells, rtol {fv['rtol']:.0e}: error {fv['err']:.2e}, {fv['wall']:.3f} s; "
                f"ratio FV/FE = {v['ratio']:.1f}")


def _write(fe_rows, fv_rows, verdicts, default, ref_err, tref, total, quick=False):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err_d, wall_d, st_d = default
    d = SBMNumerics()
    lines = ["# Forward SBM: work-precision and speed against FV-BDF", "",
             "Paper monodisperse channel (h = 20a, phi_B = 0.4, Morris-Boulay defaults, xi = 1) to gamma = 400.",
             "Error = max |phi - phi_ref| over y in [0, h] (401 points) and strains "
             + ", ".join(f"{g:g}" for g in STRAINS) + ".",
             f"Reference: P{REFERENCE['order']}, {REFERENCE['n_y']} elements per half gap, tol {REFERENCE['tol']:.0e} "
             f"({tref:.0f} s); a second reference (P{REFERENCE_CHECK['order']}, {REFERENCE_CHECK['n_y']} elements, tol "
             f"{REFERENCE_CHECK['tol']:.0e}) differs from it by {ref_err:.1e}"
             + (", so the reference error is far below both targets." if ref_err < 1e-7 else
                ": NOT accurate enough for the 1e-6 target."),
             f"Machine: {machine()}. Times are best of 3 (sweep, tol >= 1e-5) or single runs (finer FE, FV); "
             "for the comparison the three cheapest settings of each method under the target are timed again, "
             "interleaved in the same run (best of 5 FE, 3 FV runs), and the fastest of each is kept.",
             f"Command: `.venv/bin/python benchmarks/bench_sbm.py{' --quick' if quick else ''}` "
             f"(whole benchmark {total / 60:.1f} min).", "",
             "## Equal accuracy", "", "| target | FE setting | FE error | FE [s] | FV-BDF setting | FV error | FV [s] "
             "| FV/FE |", "|---|---|---|---|---|---|---|---|"]
    for v in verdicts:
        fe, fv = v["fe"], v["fv"]
        fe_cells = (f"{_fe_name(fe)} | {fe['err']:.2e} | {fe['wall']:.3f}" if fe else "none reached it | | ")
        if fv:
            ratio = f"{v['ratio']:.1f}" if fe else "FV by default"
            fv_cells = f"{fv['cells']} cells, rtol {fv['rtol']:.0e} | {fv['err']:.2e} | {fv['wall']:.3f} | {ratio}"
        else:
            b = v["fv_best"]
            fv_cells = (f"none reached it (best {b['cells']} cells, rtol {b['rtol']:.0e}) | {b['err']:.2e} | "
                        f"{b['wall']:.1f} | " + ("FE by default" if fe else "neither"))
        lines.append(f"| {v['target']:.0e} | {fe_cells} | {fv_cells} |")
    lines += ["", *[f"- {_verdict(v)}" for v in verdicts], "",
              f"**Default settings** (P{d.order}, n_y = {d.n_y} per half gap, {d.method}, tol {d.tol:.0e}): "
              f"error {err_d:.2e}, {wall_d:.3f} s, {st_d.steps} steps, {st_d.newton} Newton iterations.", "",
              "## FE sweep", "", "| order | n_y | method | tol | wall [s] | error | steps | Newton |",
              "|---|---|---|---|---|---|---|---|"]
    for r in fe_rows:
        lines.append(f"| P{r['order']} | {r['n_y']} | {r['method']} | {r['tol']:.0e} | {r['wall']:.3f} | {r['err']:.2e} | "
                     f"{r['steps']} | {r['newton']} |")
    lines += ["", "## Finite-volume method of lines, scipy BDF", "",
              "| cells | rtol | wall [s] | error | rhs evaluations |", "|---|---|---|---|---|"]
    for r in fv_rows:
        lines.append(f"| {r['cells']} | {r['rtol']:.0e} | {r['wall']:.3f} | {r['err']:.2e} | {r['nfev']} |")
    ratios = {f"target {v['target']:.0e}: FV-BDF time / FE time at equal accuracy": v["ratio"]
              for v in verdicts if v["ratio"] is not None}
    record("sbm", ratios=ratios, values={"fe": fe_rows, "fv": fv_rows, "verdicts": verdicts,
                                         "default": {"error": err_d, "wall": wall_d}, "reference_error": ref_err},
           markdown="\n".join(lines), results=RESULTS, argv=["--quick"] if quick else [])

    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    for order, method, mk, c in ((1, "esdirk3", "o", "C0"), (2, "esdirk3", "s", "C1"), (3, "esdirk3", "^", "C2"),
                                 (3, "esdirk4", "v", "C4")):
        rr = [r for r in fe_rows if r["order"] == order and r["method"] == method]
        if rr:
            ax.loglog([r["wall"] for r in rr], [r["err"] for r in rr], marker=mk, color=c, ls="none", ms=4,
                      label=f"FE P{order} {method} (n_y, tol sweep)")
    ax.loglog([r["wall"] for r in fv_rows], [r["err"] for r in fv_rows], marker="x", color="C3", ls="none",
              label="FV-BDF (cells, rtol sweep)")
    for v in verdicts:
        ax.axhline(v["target"], color="0.6", lw=0.8, ls="--")
        if v["fe"]:
            ax.loglog([v["fe"]["wall"]], [v["fe"]["err"]], "k*", ms=12)
        if v["fv"]:
            ax.loglog([v["fv"]["wall"]], [v["fv"]["err"]], "kP", ms=10)
    ax.loglog([wall_d], [err_d], "D", color="k", mfc="none", ms=9, label="FE default")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("max |phi - phi_ref|")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("SBM paper channel to gamma = 400 (stars/plus: cheapest FE/FV at each target)", fontsize=9)
    fig.tight_layout()
    fig.savefig(RESULTS / "sbm.png", dpi=110)
    print(f"wrote {RESULTS / 'sbm.png'}")


if __name__ == "__main__":
    sys.exit(main())
