"""Work-precision of the forward SBM, and its speed against a plain finite-volume BDF solution.

The paper's monodisperse channel (h = 20a, phi_B = 0.4, Morris-Boulay defaults) to gamma = 400.
Error: max |phi - phi_ref| over y in [0, h] and the output strains 0.5 ... 400, phi_ref from
P2, 512 elements per half gap, tol 1e-9.

1. Error against wall time over mesh size n_y, element order (P1, P2) and time tolerance.
2. The default settings against a finite-volume method of lines (cell averages, centred
   face fluxes, the same model) integrated by scipy's BDF (solve_ivp, banded Jacobian
   sparsity), at equal accuracy: the cheapest FV (cells, rtol) whose error is at most
   the default's, timed in the same run; the ratio is reported.

    /work/venv/bin/python benchmarks/bench_sbm.py            # writes benchmarks/results/sbm.md and sbm.png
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

RESULTS = Path(__file__).resolve().parent / "results"
STRAINS = np.array([0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 300.0, 400.0])
PARAMS = SBMParams()
Y = np.linspace(0.0, PARAMS.h, 401)


def run_fe(n_y, order, tol, repeat=1):
    best, phi = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        s = ChannelSBM(PARAMS, SBMNumerics(n_y=n_y, order=order, tol=tol))
        out, _, _ = s.integrate(STRAINS)
        best = min(best, time.perf_counter() - t0)
    P = s.probes(Y)[0]
    phi = np.array([P @ x for x in out])
    return phi, best, s.stats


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

    def on(self, y, phi):
        return np.interp(y, self.yc, phi, left=None, right=None)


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


def main():
    RESULTS.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ref, tref, _ = run_fe(512, 2, 1e-9)
    print(f"reference P2 n_y=512 tol=1e-9: {tref:.1f} s")
    rows = []
    for order in (1, 2):
        for tol in (1e-3, 1e-4, 1e-5, 1e-6):
            for n in (16, 32, 64, 128, 256):
                phi, wall, st = run_fe(n, order, tol, repeat=2)
                err = float(np.max(np.abs(phi - ref)))
                rows.append(("FE", order, n, tol, wall, err, st.steps))
                print(f"P{order} n_y={n:4d} tol={tol:.0e}: {wall:7.3f} s  err {err:.2e}  steps {st.steps}")
    d = SBMNumerics()
    phi_d, wall_d, st_d = run_fe(d.n_y, d.order, d.tol, repeat=5)
    err_d = float(np.max(np.abs(phi_d - ref)))
    fv_rows = []
    for n in (256, 512, 1024, 2048):
        for rtol in (1e-4, 1e-5, 1e-6, 1e-7):
            phi, wall, nfev = run_fv(n, rtol, repeat=1)
            err = float(np.max(np.abs(phi - ref)))
            fv_rows.append((n, rtol, wall, err, nfev))
            print(f"FV-BDF n={n:5d} rtol={rtol:.0e}: {wall:7.3f} s  err {err:.2e}  nfev {nfev}")
    ok = [r for r in fv_rows if r[3] <= err_d]
    if ok:
        n_fv, rtol_fv = min(ok, key=lambda r: r[2])[:2]
        _, wall_fv, nfev_fv = run_fv(n_fv, rtol_fv, repeat=3)
        err_fv = [r for r in fv_rows if r[0] == n_fv and r[1] == rtol_fv][0][3]
        phi_d, wall_d, st_d = run_fe(d.n_y, d.order, d.tol, repeat=5)
        ratio = wall_fv / wall_d
        verdict = (f"FV-BDF at equal accuracy: {n_fv} cells, rtol {rtol_fv:.0e}, error {err_fv:.2e}, "
                   f"{wall_fv:.3f} s, {nfev_fv} right-hand sides; default FE: {wall_d:.3f} s, error {err_d:.2e}; "
                   f"ratio FV/FE = {ratio:.1f}")
    else:
        verdict = f"no FV-BDF setting of the sweep reached the default's error {err_d:.2e}"
    print(verdict)
    total = time.perf_counter() - t0
    _write(rows, fv_rows, err_d, wall_d, st_d, verdict, tref, total)


def _write(rows, fv_rows, err_d, wall_d, st_d, verdict, tref, total):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["# Forward SBM: work-precision and speed", "",
             "Paper monodisperse channel (h = 20a, phi_B = 0.4, Morris-Boulay defaults, xi = 1) to gamma = 400.",
             "Error = max |phi - phi_ref| over y in [0, h] and strains " + ", ".join(f"{g:g}" for g in STRAINS)
             + f"; reference P2, 512 elements per half gap, tol 1e-9 ({tref:.1f} s).",
             f"Machine: shared 2-core container; times are best of 2 (sweep) or best of 3-5 (comparison).",
             "Command: `/work/venv/bin/python benchmarks/bench_sbm.py` "
             f"(whole benchmark {total:.0f} s).", "",
             f"**Default settings** (P2, n_y = 128 per half gap, ESDIRK3, tol 1e-4): error {err_d:.2e}, "
             f"{wall_d:.3f} s, {st_d.steps} steps.", "", f"**{verdict}**", "",
             "## FE sweep", "", "| order | n_y | tol | wall [s] | error | steps |", "|---|---|---|---|---|---|"]
    for _, order, n, tol, wall, err, steps in rows:
        lines.append(f"| P{order} | {n} | {tol:.0e} | {wall:.3f} | {err:.2e} | {steps} |")
    lines += ["", "## Finite-volume method of lines, scipy BDF", "",
              "| cells | rtol | wall [s] | error | rhs evaluations |", "|---|---|---|---|---|"]
    for n, rtol, wall, err, nfev in fv_rows:
        lines.append(f"| {n} | {rtol:.0e} | {wall:.3f} | {err:.2e} | {nfev} |")
    (RESULTS / "sbm.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for order, mk in ((1, "o"), (2, "s")):
        for tol, c in zip((1e-3, 1e-4, 1e-5, 1e-6), ("C0", "C1", "C2", "C3")):
            rr = [r for r in rows if r[1] == order and r[3] == tol]
            ax.loglog([r[4] for r in rr], [r[5] for r in rr], marker=mk, color=c, ls="-" if order == 2 else ":",
                      label=f"P{order} tol {tol:.0e}")
    for rtol, c in zip((1e-4, 1e-5, 1e-6, 1e-7), ("C4", "C5", "C6", "C7")):
        rr = [r for r in fv_rows if r[1] == rtol]
        ax.loglog([r[2] for r in rr], [r[3] for r in rr], marker="x", color=c, ls="--", label=f"FV-BDF rtol {rtol:.0e}")
    ax.loglog([wall_d], [err_d], "k*", ms=14, label="default")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("max |phi - phi_ref|")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6, ncol=2)
    ax.set_title("SBM paper channel to gamma = 400: work-precision")
    fig.tight_layout()
    fig.savefig(RESULTS / "sbm.png", dpi=110)
    print(f"wrote {RESULTS / 'sbm.md'} and {RESULTS / 'sbm.png'}")


if __name__ == "__main__":
    sys.exit(main())
