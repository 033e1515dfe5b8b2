"""FCM -> stress recovery on an ensemble (issue 12 item 4; the paper's Secs. 4-5, Figs. 13-14, 17-18).

    python benchmarks/bench_fcm_recovery.py --ensemble DIR [--window Y0,Y1,G0,G1] [--name NAME]
        [--gnn-bases 5] [--gnn-quadrature 128x64] [--gnn-epochs 400] [--no-gnn]

DIR is a `suspflow ensemble` folder (profiles.h5 = the members' average, member_k/profiles.h5
each member's). For the ensemble average and, as the contrast, for member 0 alone:

- Eq. 11 (forward): j = 2 a^2 f(phi) / (9 mu) d sigma22/dy from the measured sigma22 (the paper's
  degree-20 polyfit, and the project's FE derivative) against the measured flux; RMSE (Eq. 12) per
  strain over the window's y, then mean +- std over its strains (the paper: 2.99e-4 +- 4.94e-5).
- Recovery (inverse): sigma22 from phi and the measured flux by least squares, FE and GNN (the
  boundary stress the data's sigma22 at y0), against the measured sigma22: RMSE per strain, mean
  +- std (the paper: GNN 0.0423 +- 0.0185, monodisperse), also / sigma_w; and the flux the
  recovered stress implies against the measured flux.

Writes out/benchmarks/fcm_recovery_<name>.md and the Fig. 17 / Fig. 18 analogues
fcm_recovery_<name>_fig17.png, fcm_recovery_<name>_fig18.png, and fcm_recovery_<name>.json
(harness.record: the RMSEs as values; no speed ratio, the accuracy is the result).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from harness import command, parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
# the committed truth-study ensemble (h = 20 a, to strain 20), read only; FE only
SMALLEST = ["--ensemble", "benchmarks/results/truth_study/no_stresslets", "--window", "5,20,5,20",
            "--name", "smallest", "--no-gnn"]
PAPER = {"flux11": (2.99e-4, 4.94e-5), "gnn_stress": (0.0423, 0.0185), "gnn_flux": (1.6e-4, 1.4e-4)}


def per_strain_rmse(a, b):
    """RMSE over y (axis 0) for each strain: (mean, std) over the strains, and the values."""
    r = np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2, axis=0))
    return float(r.mean()), float(r.std()), r


def window_mask(prof, window):
    y0, y1, g0, g1 = window
    eps = 1e-9
    return ((prof.y >= y0 - eps) & (prof.y <= y1 + eps)), ((prof.gamma >= g0 - eps) & (prof.gamma <= g1 + eps))


sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from suspflow.truth_study import PARITY  # noqa: E402

#: Fields odd about the centreline y = h (the rest are even): one parity table for the project.
ODD = tuple(n for n, s in PARITY.items() if s < 0)


def symmetrised(prof):
    """The profiles averaged with their mirror image about y = h (flux and shear stresses odd), which
    halves the noise variance of a symmetric channel; the _stderr fields are dropped."""
    from continuum.conservation import mirror_operator

    mirror = mirror_operator(prof.y, float(prof.attrs["H_y"]))  # P a = (a + its mirror image) / 2
    out = prof
    for sp in prof.species:
        new = {}
        for n in prof.fields[sp]:
            if n.endswith("_stderr"):
                continue
            a = prof.field(n, sp)
            new[n] = a - mirror @ a if n in ODD else mirror @ a
        out = out.with_fields(sp, new)
    return out


def truth_noise(prof, window):
    """{"se": {(field, species): rms of the ensemble's standard error over the window}, "M": members}
    for sigma22 and the flux (no _stderr fields: an empty "se")."""
    ym, gm = window_mask(prof, window)
    members = int((prof.attrs.get("ensemble") or {}).get("members", 0) or 0)
    out = {}
    for field in ("sigma22", "flux"):
        for sp in prof.species:
            try:
                se = prof.field(field + "_stderr", sp)
            except (KeyError, ValueError):
                continue
            out[(field, sp)] = float(np.sqrt(np.mean(se[np.ix_(ym, gm)] ** 2)))
    return {"se": out, "M": members}


def noise_of(noise, data_name, field, species):
    """The truth's noise beside an RMSE: the ensemble's se, or se sqrt(M) for a single member."""
    v = noise["se"].get((field, species))
    if v is None:
        return "-"
    if data_name == "ensemble":
        return f"{v:.3g}"
    return f"{v * np.sqrt(noise['M']):.3g}" if noise["M"] > 0 else "-"


def run_effects(prof):
    """The FCM effects of the members' runs (from the profiles' history), or None when not recorded."""
    for entry in prof.attrs.get("history") or []:
        cfg = entry.get("config") if isinstance(entry, dict) else None
        if cfg and "effects" in cfg:
            return tuple(cfg["effects"])
    return None


def dynamics_text(prof):
    """What the members' particle stress is, from the effects their runs had."""
    effects = run_effects(prof)
    if effects is None:
        return "The members' FCM effects are not recorded in the data. "
    names = ", ".join(effects)
    if "stresslets" in effects:
        return (f"The members are FCM with stresslets ({names}): the measured particle stress is the stresslet "
                "+ contact stress" + (" + the lubrication stresslet" if "lubrication" in effects else "")
                + " (the paper's definition), the flux the particles' wall-normal velocity flux. ")
    return (f"The members are monopole FCM ({names}): the measured particle stress is the contact stress (no "
            "stresslets in these dynamics), the flux the particles' wall-normal velocity flux. ")


def channel_text(prof):
    """How this channel compares with the paper's h = 20 a."""
    h = 0.5 * float(prof.attrs.get("H_y"))
    if abs(h - 20.0) < 1e-9:
        return "this channel is the paper's gap, h = 20 a: the absolute columns compare directly."
    return (f"this channel is h = {h:g} a, so its stress gradients and fluxes are about {20.0 / h:.2g} times "
            "those of the paper's at the same sigma_w: compare the relative columns.")


def phi_flux(prof):
    """The flux from phi alone (Eq. 22, the project's phi route) with the data's U_z(gamma)."""
    from suspflow.stages.flux import flux_profiles

    fp, _ = flux_profiles(prof, {"source": "phi", "smoother": "fe", "anchor": "auto", "symmetric": True,
                                 "bulk_velocity": "data"})
    return fp


def eq11(prof, window, method):
    from suspflow.stages.flux import flux_profiles

    species = ["large", "small"] if prof.bidisperse() else ["all"]
    out, _ = flux_profiles(prof, {"source": "sigma22", "method": method, "degree": 20, "species": species})
    ym, gm = window_mask(prof, window)
    res = {}
    for sp in species:
        j11 = out.field("flux", sp)[np.ix_(ym, gm)]
        meas = prof.field("flux", sp)[np.ix_(ym, gm)]
        res[sp] = per_strain_rmse(j11, meas) + (float(np.sqrt(np.mean(meas ** 2))),)
    return res


def recover(prof, window, method, gnn, extra=None):
    """recover_profiles with ``method`` in ``window`` (extra: further [recover] options, e.g. alpha)."""
    from suspflow.stages.recover import recover_profiles

    opts = {"method": method, "window": list(window), **(extra or {})}
    if method == "gnn":
        opts.update(n_bases=gnn["bases"], quadrature=gnn["quadrature"], epochs=gnn["epochs"], tol=gnn["tol"])
    t0 = time.perf_counter()
    out, report, _ = recover_profiles(prof, opts)
    secs = time.perf_counter() - t0
    res = {}
    for sp in report["species"]:
        s_rec, s_meas = out.field("sigma22_recovered", sp), out.field("sigma22", sp)
        j_rec, j_meas = out.field("flux_recovered", sp), out.field("flux", sp)
        res[sp] = {"stress": per_strain_rmse(s_rec, s_meas), "flux": per_strain_rmse(j_rec, j_meas),
                   "stress_all": report[f"rmse_sigma22_{sp}"], "rel": report[f"rel_rms_sigma22_{sp}"],
                   "sign": report.get(f"sign_errors_{sp}", 0)}
    return out, res, secs, report


def fig17(outs, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(outs.values()))
    species = [s for s in first.species if s != "all"] or ["all"]
    g = first.gamma
    picks = [g[int(round(i))] for i in np.linspace(0, g.size - 1, 4)]
    fig, axes = plt.subplots(len(species), 4, figsize=(14, 3.2 * len(species)), squeeze=False)
    sw = float(first.attrs.get("sigma_w") or 1.0)
    for r, sp in enumerate(species):
        for c, gam in enumerate(picks):
            ax = axes[r][c]
            k = int(np.argmin(np.abs(g - gam)))
            ax.plot(first.y, first.field("sigma22", sp)[:, k] / sw, "k.", label="FCM (measured)")
            for name, out in outs.items():
                ax.plot(out.y, out.field("sigma22_recovered", sp)[:, k] / sw, label=f"recovered ({name})")
            ax.set_title(f"{sp}, gamma = {g[k]:.1f}")
            ax.set_xlabel("y / a_L")
            if c == 0:
                ax.set_ylabel(r"$\sigma_{22} / \sigma_w$")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig18(outs, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(outs.values()))
    species = [s for s in first.species if s != "all"] or ["all"]
    sw = float(first.attrs.get("sigma_w") or 1.0)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    for name, out in outs.items():
        for sp in species:
            axes[0].plot(out.field("flux", sp).ravel(), out.field("flux_recovered", sp).ravel(), ".", ms=2,
                         label=f"{name}, {sp}")
            axes[1].plot(out.field("sigma22", sp).ravel() / sw, out.field("sigma22_recovered", sp).ravel() / sw,
                         ".", ms=2, label=f"{name}, {sp}")
    for ax, lab in zip(axes, ("flux", r"$\sigma_{22}/\sigma_w$")):
        lo, hi = ax.get_xlim()
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel(f"{lab}, FCM")
        ax.set_ylabel(f"{lab}, recovered")
        ax.legend(fontsize=7, markerscale=4)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    from continuum.profiles import Profiles

    ap = parser(__doc__)
    ap.add_argument("--ensemble", required=True, help="a `suspflow ensemble` output folder")
    ap.add_argument("--window", default="1,5,5,25", help="y0,y1,gamma0,gamma1 (default 1,5,5,25: the lower "
                    "half channel of the symmetrised data, 1 a off the wall)")
    ap.add_argument("--no-symmetrise", action="store_true", help="use the data as they are (both halves)")
    ap.add_argument("--name", default="medium_bi")
    ap.add_argument("--gnn-bases", type=int, default=4)
    ap.add_argument("--gnn-quadrature", default="64x32")
    ap.add_argument("--gnn-epochs", type=int, default=200)
    ap.add_argument("--gnn-tol", type=float, default=1e-3)
    ap.add_argument("--no-gnn", action="store_true")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    ens = Path(args.ensemble)
    window = tuple(float(v) for v in args.window.split(","))
    qy, qg = (int(v) for v in args.gnn_quadrature.split("x"))
    gnn = {"bases": args.gnn_bases, "quadrature": (qy, qg), "epochs": args.gnn_epochs, "tol": args.gnn_tol}
    data = {"ensemble": Profiles.load(ens / "profiles.h5"), "member 0": Profiles.load(ens / "member_0" / "profiles.h5")}
    noise = truth_noise(data["ensemble"], window)
    if not args.no_symmetrise:
        data = {k: symmetrised(v) for k, v in data.items()}
    avg = data["ensemble"]
    info = avg.attrs.get("ensemble", {})
    sw = float(avg.attrs.get("sigma_w"))
    cmd = command("fcm_recovery", argv)
    values = {"eq11": [], "recovery": []}
    lines = [f"# FCM -> stress recovery: {args.name}", "",
             f"Command: `{cmd}`; machine: x86_64 CPU, 2 cores (shared container), one thread per solver; "
             f"{time.strftime('%Y-%m-%d %H:%M')}.", "",
             f"Data: {ens} - {info.get('members', '?')} members ({info.get('kind', '?')}, seeds "
             f"{info.get('seeds', '?')}), averaged at the nominal strains (mean and standard error per point); "
             f"H_y = {avg.attrs.get('H_y')}, sigma_w = {sw:g}; window y in [{window[0]:g}, {window[1]:g}], "
             f"gamma in [{window[2]:g}, {window[3]:g}] ({int(window_mask(avg, window)[1].sum())} strains). "
             + dynamics_text(avg)
             + ("Both are averaged with their mirror image about the centreline (flux odd, stress even) before "
                "use." if not args.no_symmetrise else "Used as they are (not symmetrised)."), "",
             "RMSE as the paper's Eq. 12: over the window's y points at each strain, then mean +- std over the "
             "strains; stresses also / sigma_w. The paper's numbers are for its h = 20 a monodisperse "
             f"channel (flux Eq. 11: {PAPER['flux11'][0]:.3g} +- {PAPER['flux11'][1]:.3g}; GNN recovery: stress "
             f"{PAPER['gnn_stress'][0]} +- {PAPER['gnn_stress'][1]}, flux {PAPER['gnn_flux'][0]:.2g} +- "
             f"{PAPER['gnn_flux'][1]:.2g}); " + channel_text(avg), ""]
    lines += ["## Sampling noise of the truth", "",
              "The ensemble's standard error (the members' scatter / sqrt(M)), rms over the window's points, "
              "before the mirror average (which lowers it by up to sqrt 2); one member's noise is about sqrt(M) "
              "times it. An RMSE near these is at the truth's noise floor.", "",
              "| field | species | ensemble se | one member (se sqrt M) |", "|---|---|---|---|"]
    for (field, sp), v in noise["se"].items():
        member = v * np.sqrt(noise["M"]) if noise["M"] > 0 else float("nan")
        values.setdefault("noise", []).append(dict(field=field, species=sp, se=v, member=member))
        lines.append(f"| {field} | {sp} | {v:.3g} | {member:.3g} |" if noise["M"] > 0 else f"| {field} | {sp} | {v:.3g} | - |")
    lines += [""]
    lines += ["## Eq. 11: flux from the measured stress", "",
              "| data | species | derivative | flux RMSE mean +- std | / rms measured flux | truth's flux se | paper |",
              "|---|---|---|---|---|---|---|"]
    for dname, prof in data.items():
        for method in ("polyfit", "fe"):
            for sp, (m, s, _, ref) in eq11(prof, window, method).items():
                values["eq11"].append(dict(data=dname, species=sp, method=method, rmse=m, std=s, rms_flux=ref))
                lines.append(f"| {dname} | {sp} | {method}{' (degree 20)' if method == 'polyfit' else ''} | "
                             f"{m:.3g} +- {s:.2g} | {m / ref:.3f} | {noise_of(noise, dname, 'flux', sp)} | "
                             f"{PAPER['flux11'][0]:.3g} +- {PAPER['flux11'][1]:.2g} |")
    lines += ["", "## Recovery of sigma22 from phi and the flux", "",
              "Flux 'measured': the particles' flux as the data have it (the paper's input); 'from phi': Eq. 22 "
              "(the phi route: conservation with the project's smoother and the data's U_z(gamma)), which "
              "needs phi only. The implied-flux RMSE compares the flux of the recovered stress with the flux "
              "the recovery was given.", "",
              "| data | flux | method | species | sigma22 RMSE mean +- std | / sigma_w | rel. L2 | sign errors | "
              "implied flux RMSE | truth's sigma22 se | seconds |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    methods = ["fe"] + ([] if args.no_gnn else ["gnn"])
    figs = {}
    for dname, prof in data.items():
        for route in ("measured", "from phi"):
            given = prof if route == "measured" else phi_flux(prof)
            for method in methods:
                out, res, secs, report = recover(given, window, method, gnn)
                if dname == "ensemble":
                    figs[f"{method.upper()}, flux {route}"] = out
                note = f" ({report.get('n_bases')} bases)" if method == "gnn" else ""
                for sp, r in res.items():
                    m, s, _ = r["stress"]
                    values["recovery"].append(dict(data=dname, flux=route, method=method, species=sp, rmse=m, std=s,
                                                   rel=r["rel"], sign=r["sign"], flux_rmse=r["flux"][:2], seconds=secs))
                    lines.append(f"| {dname} | {route} | {method}{note} | {sp} | {m:.4g} +- {s:.2g} | "
                                 f"{m / sw:.4f} +- {s / sw:.3f} | {r['rel']:.3f} | {r['sign']} | "
                                 f"{r['flux'][0]:.3g} +- {r['flux'][1]:.2g} | {noise_of(noise, dname, 'sigma22', sp)} | "
                                 f"{secs:.0f} |")
                print("\n".join(lines[-len(res):]), flush=True)
    lines += ["", f"Paper (monodisperse, h = 20 a, GNN): sigma22 RMSE {PAPER['gnn_stress'][0]} +- "
              f"{PAPER['gnn_stress'][1]} (/ its sigma_w = 0.576: {PAPER['gnn_stress'][0] / 0.576:.3f}); flux "
              f"{PAPER['gnn_flux'][0]:.2g} +- {PAPER['gnn_flux'][1]:.2g}.", ""]
    stem = f"fcm_recovery_{args.name}"
    title = f"{args.name}: {info.get('members', '?')}-member ensemble, recovered vs FCM"
    fig17(figs, RESULTS / f"{stem}_fig17.png", title + " (Fig. 17 analogue)")
    fig18(figs, RESULTS / f"{stem}_fig18.png", title + " (Fig. 18 analogue)")
    lines += [f"![Fig. 17 analogue]({stem}_fig17.png)", "", f"![Fig. 18 analogue]({stem}_fig18.png)", ""]
    text = "\n".join(lines) + "\n"
    record(stem, values=values, markdown=text, results=RESULTS, argv=argv, study="fcm_recovery")
    print(text)


if __name__ == "__main__":
    main()
