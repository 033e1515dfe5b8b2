"""The inverse methods on an FCM truth ensemble, in the paper's windows, beside the paper's numbers (issue 29 item 4).

    python benchmarks/bench_truth_inverse.py --ensemble DIR --name NAME [--parts eq11,fe,gnn,mor,calibrate]
        [--mor-seeds 3] [--mor-steps 10000] [--gnn-epochs 200] [--fit alpha,K_n,xi,phi_m] [--workers 2]

DIR is a `suspflow ensemble` folder (profiles.h5: the members' mean and standard error). The data
are averaged with their mirror image about the centreplane (flux and shear stress odd, the rest
even) as the paper does. One table, one row per method and species:

- eq11: the flux from the measured sigma22 by Eq. 11 (degree-20 polyfit of sigma22, the paper's
  way) against the measured flux; y/a in [5, 20], gamma in [5, 120] (the paper: 2.99e-4 +- 4.94e-5).
- fe, gnn: sigma22 recovered by least squares from phi and the flux (FE; the Galerkin network), the
  flux either measured or from phi alone (Eq. 22, the phi route); same window (the paper's GNN,
  monodisperse 0.0423 +- 0.0185; bidisperse large 0.0205 +- 0.0063, small 0.0519 +- 0.0175).
- mor: MOR-Physics trained on the truth's own strain snapshots (the paper's A.3 settings and its
  60/20/20 split of the snapshots into training, validation and test; --mor-seeds seeds, each
  drawing its own split), scored on the test snapshots; y/a in [5, 35], gamma in [20, 200] (the
  paper: 0.0221 +- 0.005 monodisperse; bidisperse beta = 0.5 large 0.022 +- 0.004, small 0.024 +- 0.003).
- noise: how much of the Eq. 11 and FE recovery errors is the truth's sampling noise, from the data: the
  same methods on every subset of the M members, the mean square error over the window of each size
  fitted by a + b / size; sqrt(a) is the rms error the method would have against a noiseless truth
  (infinitely many members), sqrt(b / M) what M members' noise adds.
- hindrance: whether the truth obeys Eq. 11 with the model's hindrance f = (1 - phi)^alpha (alpha = 5):
  the gain of Eq. 11's flux from the measured sigma22 against the smooth flux of the phi route
  (<j11 j_phi> / <j_phi^2> over the Eq. 11 window; noise in j11 does not bias it but scatters it), the
  same for the measured flux, each member's gain (their scatter), and (monodisperse) the alpha at which
  the gain is 1 fitted on one half of the members and the FE recovery with it on the other half (noise
  independent of the fit's), both ways round.
- mor-members: the same, trained on the mean of the first half of the members and scored at its test
  strains against the other half's sigma22: neighbouring strain snapshots share their noise (the
  microstructure decorrelates over a few strain units), so the random split lets the operator learn
  noise that the test strains share; against other members' noise it cannot.
- calibrate: the balance model's closure parameters fitted to the truth's phi (y/a in [5, 20]: one half
  of the mirror-averaged channel, on points 1a apart, with the members' noise as its noise model;
  gamma in [5, 200]; default fit alpha, K_n, xi, phi_m, bidisperse K_n, xi, phi_mono_c); the phi RMSE, each parameter with its standard error, and whether the data
  determine it (relative standard error below 20 % and in no pair the fit cannot tell apart).

Every RMSE is the paper's Eq. 12: over the window's y at each strain, then mean +- std over the
strains (for MOR over the test strains, pooled over the seeds). A window is cut to the strains the
data have; the table gives the window used. Beside each RMSE the truth's sampling noise: the rms
standard error of the compared field over the window, of the mirror-averaged mean (se of the
members' mean / sqrt 2 where the two halves are independent): an RMSE near it is at the noise
floor, since the truth the method is scored against carries that much noise itself.

Writes truth_inverse_<name>.md and .json (harness.record: the RMSEs as values; no speed ratio, the
accuracy is the result) into out/benchmarks/, or benchmarks/results/ with --record.
"""

from __future__ import annotations

import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from harness import command, parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bench_fcm_recovery as rec  # noqa: E402  (benchmarks/bench_fcm_recovery.py)

RESULTS = results_dir()
PARTS = ("eq11", "fe", "gnn", "mor", "mor-members", "calibrate", "noise", "hindrance")
#: the committed truth-study ensemble (h = 20 a, to strain 20): every part, each at its smallest
SMALLEST = ["--ensemble", "benchmarks/results/truth_study/dt8e-3", "--name", "smallest", "--mor-seeds", "1",
            "--mor-steps", "20", "--mor-window", "5,35,5,20", "--gnn-epochs", "5", "--fit", "K_n",
            "--calibrate-window", "5,35,5,20", "--max-runs", "4", "--workers", "1"]
WINDOWS = {"eq11": (5.0, 20.0, 5.0, 120.0), "recovery": (5.0, 20.0, 5.0, 120.0), "mor": (5.0, 35.0, 20.0, 200.0),
           "calibrate": (5.0, 20.0, 5.0, 200.0)}
#: the paper's numbers (mean, std over strains) per method and species; monodisperse "all", bidisperse beta = 0.5
PAPER = {"mono": {"eq11": {"all": (2.99e-4, 4.94e-5)}, "gnn": {"all": (0.0423, 0.0185)},
                  "mor": {"all": (0.0221, 0.005)}},
         "bi": {"gnn": {"large": (0.0205, 0.0063), "small": (0.0519, 0.0175)},
                "mor": {"large": (0.022, 0.004), "small": (0.024, 0.003)}}}
REL_DETERMINED = 0.2  # relative standard error below which a calibrated parameter counts as determined


def parse_window(flag, text):
    """y0,y1,gamma0,gamma1 from a flag's text, or the one-line reason it is not one."""
    try:
        w = tuple(float(v) for v in text.split(","))
    except ValueError:
        w = ()
    if len(w) != 4 or not all(np.isfinite(w)) or not (w[0] < w[1] and w[2] < w[3]):
        return None, f"{flag} {text}: allowed: y0,y1,gamma0,gamma1 with y0 < y1 and gamma0 < gamma1"
    return w, None


def clip(window, prof):
    """The window cut to the data's strains (y is kept: the data span the channel); None when no strain is left."""
    y0, y1, g0, g1 = window
    g0, g1 = max(g0, float(prof.gamma[0])), min(g1, float(prof.gamma[-1]))
    return (y0, y1, g0, g1) if g0 < g1 else None


def mirrored_se(prof, field, species):
    """The standard error of the mirror-averaged mean, (y, gamma): sqrt(P se^2 / 2) with P the mirror
    average (the two halves' means independent), or None when the data carry no <field>_stderr."""
    from continuum.conservation import mirror_operator

    try:
        se = prof.field(field + "_stderr", species)
    except (KeyError, ValueError):
        return None
    P = mirror_operator(prof.y, float(prof.attrs["H_y"]))
    return np.sqrt(np.maximum(P @ (se ** 2), 0.0) / 2.0)


def noise_floor(raw, field, species, window):
    """rms over the window of the mirror-averaged mean's standard error (None without _stderr fields)."""
    se = mirrored_se(raw, field, species)
    if se is None:
        return None
    ym, gm = rec.window_mask(raw, window)
    return float(np.sqrt(np.mean(se[np.ix_(ym, gm)] ** 2)))


def base_params(prof):
    """The balance model of the truth's system (closure defaults): from the scene the members ran."""
    from continuum.sbm import SBMParams

    text = prof.attrs.get("scene")
    if not text:
        raise SystemExit("bench_truth_inverse: the profiles carry no scene (attrs['scene']); allowed: a "
                         "`suspflow ensemble` output")
    scene = tomllib.loads(text)
    ch, su = scene["channel"], scene["suspension"]
    kw = dict(kind=su["kind"], H_y=ch["H_y"], f_D=ch["f_D"], phi_B=su["phi_B"])
    if su["kind"] == "bidisperse":
        kw.update(lam=su["lambda"], beta=su["beta"])
    return SBMParams(**kw)


def m_of(prof):
    return int((prof.attrs.get("ensemble") or {}).get("members", 0) or 0)


def species_of(prof):
    return ("large", "small") if prof.bidisperse() else ("all",)


def mor_job(spec):
    """One MOR-Physics training on the truth (spec: path, window, seed, steps[, test path]); returns the RMSE
    (absolute) per test strain and species. With a test path (profiles of other members, already mirror-averaged,
    the training file then too): trained on the path's snapshots as usual, scored at the same test strains against
    the other members' sigma22, whose noise the operator has not seen."""
    import torch

    from continuum.profiles import Profiles
    from inverse.mor import MORSettings, snapshots_for, split_indices, train

    torch.set_num_threads(1)
    path, window, seed, steps, *other = spec
    other = other[0] if other else None
    prof = Profiles.load(path)
    prof = prof if other else rec.symmetrised(prof)
    kw = dict(window=tuple(window), seed=seed)
    if steps:
        kw["steps"] = steps
    st = MORSettings(**kw)
    snaps = snapshots_for(prof, st, name="truth")
    t0 = time.perf_counter()
    model = train(snaps, st)
    secs = time.perf_counter() - t0
    te = split_indices(snaps.x.shape[0], st.split, st.seed)[2]
    target = snaps
    if other:
        target = snapshots_for(Profiles.load(other), st, name="held-out members")
        if not np.array_equal(target.gamma, snaps.gamma):
            raise SystemExit("bench_truth_inverse: the held-out members' strains differ from the training members'")
    pred = model.predict_snapshots(snaps.x[te], snaps.gamma[te])
    per = np.sqrt(np.mean((pred - target.sigma[te]) ** 2, axis=1))  # (test strains, species)
    return dict(seed=seed, species=list(snaps.species), per_strain=per.tolist(), test_gamma=snaps.gamma[te].tolist(),
                seconds=secs, best_step=model.report["best_step"], n_train=model.report["n_train"],
                test_rmse_over_points=model.report["test_rmse"], held_out=bool(other))


def part_mor(path, window, seeds, steps, workers, specs=None):
    specs = specs or [(str(path), window, s, steps) for s in range(seeds)]
    if workers > 1 and len(specs) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(specs))) as ex:
            runs = list(ex.map(mor_job, specs))
    else:
        runs = [mor_job(s) for s in specs]
    out = {}
    for k, sp in enumerate(runs[0]["species"]):
        per = np.concatenate([np.asarray(r["per_strain"])[:, k] for r in runs])
        seed_means = [float(np.mean(np.asarray(r["per_strain"])[:, k])) for r in runs]
        out[sp] = dict(rmse=float(per.mean()), std=float(per.std()), seed_means=seed_means,
                       seconds=sum(r["seconds"] for r in runs), n_test=int(per.size))
    return out, runs


def part_mor_members(ens, raw, window, seeds, steps, workers, scratch):
    """MOR trained on the mean of the first half of the members, scored against the other half's at the test
    strains: the truth's noise in the score is then independent of what the operator learned."""
    m = m_of(raw)
    half = m // 2
    a, b = scratch / "mor_members_first.h5", scratch / "mor_members_second.h5"
    subset_profiles(ens, list(range(half)), raw).save(a)
    subset_profiles(ens, list(range(half, m)), raw).save(b)
    specs = [(str(a), window, s, steps, str(b)) for s in range(seeds)]
    res, runs = part_mor(None, window, seeds, steps, workers, specs)
    return res, runs, half, m - half


def gamma_correlation(ens, raw, field, sp, window):
    """Exponential correlation length along gamma (strain units) of the members' deviations from their mean
    over the window (mirror-averaged): from the lag-1 correlation, 0 when it is not positive."""
    m = m_of(raw)
    ym, gm = rec.window_mask(raw, window)
    d = np.stack([subset_profiles(ens, [k], raw).field(field, sp)[np.ix_(ym, gm)] for k in range(m)])
    d = d - d.mean(axis=0)
    rho = float(np.sum(d[:, :, 1:] * d[:, :, :-1]) / np.sqrt(np.sum(d[:, :, 1:] ** 2) * np.sum(d[:, :, :-1] ** 2)))
    step = float(np.median(np.diff(raw.gamma[gm])))
    return -step / np.log(rho) if 0 < rho < 1 else 0.0


def part_calibrate(ens, raw, prof, fit, window, max_runs, every=1.0):
    """The balance model fitted to the mirror-averaged truth's phi over the window (one half of the channel: the
    other is its mirror image), on y points ``every`` a apart (the truth's noise is correlated over about a radius
    in y, which the fit's noise model takes as independent), with the noise model of the members: the rms of
    the mirror-averaged mean's standard error and its correlation along gamma from the members' deviations."""
    from continuum.profiles import Profiles
    from continuum.sbm import SBMNumerics, SBMSolveError, solve_forward
    from continuum.smoothing import NoiseModel
    from inverse.calibration import calibrate

    base = base_params(prof)
    step = float(np.median(np.diff(prof.y)))
    thin = max(1, int(round(every / step)))
    iy = np.arange(0, prof.y.size, thin)
    data = Profiles(prof.y[iy], prof.gamma, {sp: {n: a[iy] for n, a in fs.items()} for sp, fs in prof.fields.items()},
                    dict(prof.attrs))
    noise = {}
    if m_of(raw) >= 2:
        for sp in species_of(prof):
            rms = noise_floor(raw, "phi", sp, window)
            if rms:
                noise[("phi", sp)] = NoiseModel(rms, gamma_correlation(ens, raw, "phi", sp, window),
                                                "the members' standard error and their correlation along gamma")
    t0 = time.perf_counter()
    res = calibrate(data, fit, base, window=window, fields=("phi",), noise=noise or None, max_nfev=max_runs)
    secs = time.perf_counter() - t0
    # the fitted model's phi against the truth's, per strain (Eq. 12) over the window, on the data's own y
    ym, gm = rec.window_mask(prof, window)
    try:  # the calibration's own numerics (inverse.calibration: newton_tol 1e-11)
        model = solve_forward(res.params, SBMNumerics(newton_tol=1e-11), y=prof.y[ym], gamma=prof.gamma[gm])
    except SBMSolveError as exc:
        model, failed = None, str(exc)
    out = {}
    degenerate = {n for n in res.names if any(n in w for w in res.warnings)}
    params = []
    for n, v, e in zip(res.names, res.values, res.std_errors):
        rel = float(abs(e) / abs(v)) if v else float("inf")
        params.append(dict(name=n, value=float(v), se=float(e), rel=rel,
                           determined=bool(np.isfinite(e) and e > 0 and rel < REL_DETERMINED and n not in degenerate)))
    for sp in species_of(prof):
        if model is None:  # the fitted model does not run over the data's own grid: the fit's rms over its data
            out[sp] = dict(rmse=float(res.rmse[f"{sp}/phi"]), std=float("nan"), seconds=secs, note=failed)
            continue
        r = np.sqrt(np.mean((model.field("phi", sp) - prof.field("phi", sp)[np.ix_(ym, gm)]) ** 2, axis=0))
        out[sp] = dict(rmse=float(r.mean()), std=float(r.std()), seconds=secs)
    return out, dict(params=params, chi2=float(res.chi2_reduced), warnings=list(res.warnings),
                     misfit=res.misfit_note(), nfev=res.nfev, lines=res.lines(),
                     noise={k[1]: v.describe() for k, v in noise.items()}, y_every=float(step * thin))


def subset_profiles(ens, members, like):
    """The mean of the given members' profiles at the ensemble's nominal strains, mirror-averaged (no _stderr);
    the strain series (U_z) the members' mean too."""
    from suspflow.ensemble import average

    paths = [ens / f"member_{k}" / "profiles.h5" for k in members]
    info = dict(like.attrs.get("ensemble") or {})
    avg = average(paths if len(paths) > 1 else paths * 2, info)  # one member: its own mean (a zero spread)
    keep = (avg.gamma >= like.gamma[0] - 1e-9) & (avg.gamma <= like.gamma[-1] + 1e-9)
    fields = {sp: {n: a[:, keep] for n, a in fs.items() if not n.endswith("_stderr")} for sp, fs in avg.fields.items()}
    attrs = dict(avg.attrs)
    if "bulk_velocity" in attrs:
        attrs["bulk_velocity"] = list(np.asarray(attrs["bulk_velocity"])[keep])
    from continuum.profiles import Profiles

    return rec.symmetrised(Profiles(avg.y, avg.gamma[keep], fields, attrs))


def noise_fit(sizes, e2):
    """(a, b, se of a) of the least-squares fit MSE = a + b / size (se from the fit's residuals; nan with two sizes)."""
    n = np.asarray(sizes, float)
    A = np.stack([np.ones_like(n), 1.0 / n], axis=1)
    e2 = np.asarray(e2, float)
    (a, b), *_ = np.linalg.lstsq(A, e2, rcond=None)
    dof = n.size - 2
    if dof < 1:
        return float(a), float(b), float("nan")
    s2 = float(np.sum((A @ np.array([a, b]) - e2) ** 2) / dof)
    return float(a), float(b), float(np.sqrt(s2 * np.linalg.inv(A.T @ A)[0, 0]))


def part_noise(ens, raw, windows):
    """The mean square error (over the window's y and strains: the square of the Eq. 12 RMSE's rms over the
    strains) of Eq. 11 and the FE recovery on every subset of the members, per subset size, fitted by a + b / size."""
    from itertools import combinations

    m = m_of(raw)
    out = {}
    for size in range(1, m + 1):
        for members in combinations(range(m), size):
            prof = subset_profiles(ens, list(members), raw)
            for sp, (_, _, r, _) in rec.eq11(prof, windows["eq11"], "polyfit").items():
                out.setdefault(("Eq. 11 (polyfit 20)", "-", sp), {}).setdefault(size, []).append(np.mean(r ** 2))
            for route in ("measured", "from phi"):
                given = prof if route == "measured" else rec.phi_flux(prof)
                _, res, _, _ = rec.recover(given, windows["recovery"], "fe", None)
                for sp, r in res.items():
                    out.setdefault(("FE recovery", route, sp), {}).setdefault(size, []).append(np.mean(r["stress"][2] ** 2))
    rows = []
    for (method, route, sp), by in out.items():
        n = np.array(sorted(by))
        e2 = np.array([np.mean(by[k]) for k in n])
        a, b, se_a = noise_fit(n, e2)
        rows.append(dict(method=method, flux=route, species=sp, sizes=n.tolist(), rms=np.sqrt(e2).tolist(),
                         subsets=[len(by[k]) for k in n], intrinsic=float(np.sqrt(max(a, 0.0))),
                         intrinsic_hi=float(np.sqrt(max(a + se_a, 0.0))) if np.isfinite(se_a) else None,
                         noise_at_m=float(np.sqrt(max(b, 0.0) / m)), a=a, b=b, se_a=se_a, members=m))
    return rows


def eq11_gain(prof, phi_prof, window, alpha=None):
    """(gain of Eq. 11's flux, gain of the measured flux) against the phi route's flux over the window."""
    from suspflow.stages.flux import flux_profiles

    ym, gm = rec.window_mask(prof, window)
    out = {}
    for sp in species_of(prof):
        opts = {"source": "sigma22", "method": "polyfit", "degree": 20, "species": [sp]}
        if alpha is not None:
            opts["alpha"] = float(alpha)
        j11 = flux_profiles(prof, opts)[0].field("flux", sp)[np.ix_(ym, gm)]
        jp = phi_prof.field("flux", sp)[np.ix_(ym, gm)]
        jm = prof.field("flux", sp)[np.ix_(ym, gm)]
        out[sp] = (float(np.sum(j11 * jp) / np.sum(jp * jp)), float(np.sum(jm * jp) / np.sum(jp * jp)))
    return out


def alpha_of_unit_gain(prof, phi_prof, window, sp, lo=0.5, hi=10.0):
    """The hindrance exponent at which Eq. 11's flux from the measured sigma22 has gain 1 against the phi
    route's flux (None when no alpha in [lo, hi] does)."""
    from scipy.optimize import brentq

    def f(a):
        return eq11_gain(prof, phi_prof, window, a)[sp][0] - 1.0

    if f(lo) * f(hi) > 0:
        return None
    return float(brentq(f, lo, hi, xtol=1e-3))


def part_hindrance(ens, raw, windows):
    """Eq. 11's gain at the model's hindrance: the ensemble's and each member's against the ensemble's phi-route
    flux (mean +- se over the members); monodisperse also the exponent of gain 1 fitted on one half of the
    members and the FE recovery with it on the other half, both ways round. The bidisperse hindrance (Shauly)
    has no exponent: its gains only."""
    from continuum.closures import ALPHA

    prof = rec.symmetrised(raw)
    phi_prof = rec.phi_flux(prof)
    w = windows["eq11"]
    bi = raw.bidisperse()
    rows = {sp: dict(hindrance="shauly" if bi else f"(1 - phi)^{ALPHA:g}", gain=g, gain_measured=gm)
            for sp, (g, gm) in eq11_gain(prof, phi_prof, w).items()}
    m = m_of(raw)
    if m >= 2:
        per = [eq11_gain(subset_profiles(ens, [k], raw), phi_prof, w) for k in range(m)]
        for sp in rows:
            g = np.array([p[sp][0] for p in per])
            rows[sp].update(member_gains=g.tolist(), gain_mean=float(g.mean()), gain_se=float(g.std(ddof=1) / np.sqrt(m)))
    if bi or m < 4:
        return rows
    halves = (list(range(m // 2)), list(range(m // 2, m)))
    subsets = [subset_profiles(ens, h, raw) for h in halves]
    phis = [rec.phi_flux(p) for p in subsets]
    for sp in rows:
        folds = []
        for fit_i, test_i in ((0, 1), (1, 0)):
            a = alpha_of_unit_gain(subsets[fit_i], phis[fit_i], w, sp)
            fold = dict(fit=halves[fit_i], test=halves[test_i], alpha=a)
            if a is not None:
                fold["gain_test"] = eq11_gain(subsets[test_i], phis[test_i], w, a)[sp][0]
                for route, given in (("measured", subsets[test_i]), ("from phi", phis[test_i])):
                    for label, alpha in (("model", None), ("fitted", a)):
                        res = rec.recover(given, windows["recovery"], "fe", None, {} if alpha is None else {"alpha": alpha})[1]
                        fold[f"fe_{route}_{label}"] = list(res[sp]["stress"][:2])
            folds.append(fold)
        rows[sp]["folds"] = folds
    return rows


def fmt_pm(m, s):
    return f"{m:.3g} +- {s:.2g}"


def main(argv=None):
    from continuum.profiles import Profiles

    ap = parser(__doc__)
    ap.add_argument("--ensemble", required=True, help="a `suspflow ensemble` output folder")
    ap.add_argument("--name", default="truth")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated, from {', '.join(PARTS)}")
    ap.add_argument("--eq11-window", default=",".join(f"{v:g}" for v in WINDOWS["eq11"]))
    ap.add_argument("--recovery-window", default=",".join(f"{v:g}" for v in WINDOWS["recovery"]))
    ap.add_argument("--mor-window", default=",".join(f"{v:g}" for v in WINDOWS["mor"]))
    ap.add_argument("--calibrate-window", default=",".join(f"{v:g}" for v in WINDOWS["calibrate"]))
    ap.add_argument("--mor-seeds", type=int, default=3)
    ap.add_argument("--mor-steps", type=int, default=0, help="MOR training steps (0: the paper's 10000)")
    ap.add_argument("--gnn-bases", type=int, default=4)
    ap.add_argument("--gnn-quadrature", default="64x32")
    ap.add_argument("--gnn-epochs", type=int, default=200)
    ap.add_argument("--gnn-tol", type=float, default=1e-3)
    ap.add_argument("--fit", default="", help="calibrated closure parameters (default alpha,K_n,xi,phi_m; "
                    "bidisperse K_n,xi,phi_mono_c)")
    ap.add_argument("--max-runs", type=int, default=60, help="most model runs of the calibration")
    ap.add_argument("--workers", type=int, default=2, help="processes for the MOR seeds")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad:
        ap.error(f"--parts {args.parts}: {', '.join(bad)}; allowed: {', '.join(PARTS)}")
    try:
        qy, qg = (int(v) for v in args.gnn_quadrature.split("x"))
        if qy < 2 or qg < 2:
            raise ValueError
    except ValueError:
        ap.error(f"--gnn-quadrature {args.gnn_quadrature}: allowed: NYxNG, two whole numbers >= 2 (e.g. 64x32)")
    for flag, v, lo in (("--mor-seeds", args.mor_seeds, 1), ("--mor-steps", args.mor_steps, 0),
                        ("--gnn-bases", args.gnn_bases, 1), ("--gnn-epochs", args.gnn_epochs, 1),
                        ("--max-runs", args.max_runs, 2), ("--workers", args.workers, 1)):
        if v < lo:
            ap.error(f"{flag} {v}: allowed: a whole number >= {lo}")
    given = {}
    for k in ("eq11", "recovery", "mor", "calibrate"):
        given[k], err = parse_window(f"--{k}-window", getattr(args, f"{k}_window"))
        if err:
            ap.error(err)
    ens = Path(args.ensemble)
    path = ens / "profiles.h5"
    if not path.is_file():
        ap.error(f"--ensemble {ens}: no profiles.h5; allowed: a `suspflow ensemble` output folder")
    raw = Profiles.load(path)
    prof = rec.symmetrised(raw)
    kind = "bi" if raw.bidisperse() else "mono"
    fit = [f.strip() for f in (args.fit or ("K_n,xi,phi_mono_c" if kind == "bi" else "alpha,K_n,xi,phi_m")).split(",")
           if f.strip()]
    if "calibrate" in parts:
        from inverse.calibration import fittable

        allowed = fittable(base_params(raw))
        wrong = [f for f in fit if f not in allowed] or sorted({f for f in fit if fit.count(f) > 1})
        if wrong or not fit:
            ap.error(f"--fit {args.fit}: {', '.join(wrong) or 'nothing'}; allowed: distinct names from "
                     f"{', '.join(allowed)}")
    sw = float(raw.attrs.get("sigma_w"))
    info = raw.attrs.get("ensemble", {})
    needs = {"eq11": ("eq11",), "fe": ("recovery",), "gnn": ("recovery",), "mor": ("mor",), "mor-members": ("mor",),
             "calibrate": ("calibrate",), "noise": ("eq11", "recovery"), "hindrance": ("eq11", "recovery")}
    used = {k for p in parts for k in needs[p]}
    win = {k: clip(w, raw) for k, w in given.items()}
    for k, w in win.items():
        if w is None and k in used:
            ap.error(f"--{k}-window {getattr(args, f'{k}_window')}: no strain of the data (gamma {raw.gamma[0]:g}-"
                     f"{raw.gamma[-1]:g}) in it; allowed: a window that overlaps the data")
    gnn = {"bases": args.gnn_bases, "quadrature": (qy, qg), "epochs": args.gnn_epochs, "tol": args.gnn_tol}
    rows, values = [], {"rows": [], "calibration": None, "mor_runs": None}

    def add(key, method, flux, sp, field, window, m, s, secs, scale=1.0):
        """One row; scale: the scored truth's noise over the ensemble's (sqrt(M / size) for a subset of members)."""
        floor = noise_floor(raw, field, sp, window)
        floor = None if floor is None else floor * scale
        paper = PAPER[kind].get(key, {}).get(sp) if flux != "from phi" else None
        rows.append(f"| {method} | {flux} | {sp} | {field} | y {window[0]:g}-{window[1]:g}, gamma {window[2]:g}-"
                    f"{window[3]:g} | {fmt_pm(m, s)} | {f'{m / sw:.3g}' if field == 'sigma22' else '-'} | {'-' if floor is None else f'{floor:.3g}'} | "
                    f"{'-' if floor is None else f'{m / floor:.2g}'} | {fmt_pm(*paper) if paper else '-'} | "
                    f"{secs:.0f} |")
        values["rows"].append(dict(key=key, method=method, flux=flux, species=sp, field=field, window=list(window), rmse=m,
                                   std=s, over_sigma_w=m / sw, noise_floor=floor, paper=paper, seconds=secs))
        print(rows[-1], flush=True)

    if "eq11" in parts:
        t0 = time.perf_counter()
        res = rec.eq11(prof, win["eq11"], "polyfit")
        for sp, (m, s, _, _ref) in res.items():
            add("eq11", "Eq. 11 (polyfit 20)", "-", sp, "flux", win["eq11"], m, s, time.perf_counter() - t0)
    methods = [m for m in ("fe", "gnn") if m in parts]
    for route in ("measured", "from phi"):
        if not methods:
            break
        given = prof if route == "measured" else rec.phi_flux(prof)
        for method in methods:
            _, res, secs, report = rec.recover(given, win["recovery"], method, gnn)
            label = "FE recovery" if method == "fe" else f"GNN recovery ({report.get('n_bases')} bases)"
            for sp, r in res.items():
                m, s, _ = r["stress"]
                add(method, label, route, sp, "sigma22", win["recovery"], m, s, secs)
    if "mor" in parts:
        res, runs = part_mor(path, win["mor"], args.mor_seeds, args.mor_steps, args.workers)
        values["mor_runs"] = runs
        for sp, r in res.items():
            add("mor", f"MOR-Physics ({args.mor_seeds} seed{'s' if args.mor_seeds > 1 else ''}, {r['n_test']} test strains)",
                "-", sp, "sigma22", win["mor"], r["rmse"], r["std"], r["seconds"])
            values["rows"][-1]["seed_means"] = r["seed_means"]
    if "mor-members" in parts:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            res, runs, na, nb = part_mor_members(ens, raw, win["mor"], args.mor_seeds, args.mor_steps, args.workers,
                                                 Path(tmp))
        values["mor_members_runs"] = runs
        for sp, r in res.items():
            add("mor-members", f"MOR-Physics trained on {na} members, scored on the other {nb} ({args.mor_seeds} "
                f"seed{'s' if args.mor_seeds > 1 else ''}, {r['n_test']} test strains)", "-", sp, "sigma22",
                win["mor"], r["rmse"], r["std"], r["seconds"], scale=np.sqrt(m_of(raw) / nb))
            values["rows"][-1]["seed_means"] = r["seed_means"]
    cal = None
    if "calibrate" in parts:
        res, cal = part_calibrate(ens, raw, prof, fit, win["calibrate"], args.max_runs)
        values["calibration"] = {k: v for k, v in cal.items() if k != "lines"}
        for sp, r in res.items():
            add("calibrate", f"calibration of {','.join(fit)}", "-", sp, "phi", win["calibrate"], r["rmse"], r["std"], r["seconds"])

    noise_rows = None
    if "noise" in parts:
        noise_rows = part_noise(ens, raw, win)
        values["noise"] = noise_rows

    hind = None
    if "hindrance" in parts:
        hind = part_hindrance(ens, raw, win)
        values["hindrance"] = hind

    cmd = command("truth_inverse", argv)
    lines = [f"# The inverse methods on the FCM truth: {args.name}", "",
             f"Command: `{cmd}`; machine: x86_64 CPU, 2 cores (shared container), one thread per solver; "
             f"{time.strftime('%Y-%m-%d %H:%M')}.", "",
             f"Data: {ens} - {info.get('members', '?')} members ({info.get('kind', '?')}, seeds {info.get('seeds', '?')}), "
             f"strains {raw.gamma[0]:g}-{raw.gamma[-1]:g}, H_y = {raw.attrs.get('H_y')}, sigma_w = {sw:g}. "
             + rec.dynamics_text(raw) + "Averaged with their mirror image about the centreplane before use.", "",
             "RMSE as the paper's Eq. 12 (over y at each strain, then mean +- std over the strains; MOR: over its "
             "test strains, all seeds pooled). 'truth se': rms standard error of the compared field of the "
             "mirror-averaged truth over the window; 'RMSE / se' near 1 or below means the method is at the "
             "truth's noise floor. The paper's numbers are for its h = 20a channel (bidisperse: beta = 0.5).", "",
             "| method | flux given | species | field | window | RMSE mean +- std | / sigma_w | truth se | RMSE / se | "
             "paper | seconds |", "|---|---|---|---|---|---|---|---|---|---|---|"] + rows + [""]
    if noise_rows:
        m = noise_rows[0]["members"]
        lines += ["## How much of the error is the truth's noise", "",
                  f"The same method on every subset of the {m} members (sizes 1 to {m}; "
                  + ", ".join(str(c) for c in noise_rows[0]["subsets"]) + " subsets), its mean square error over the "
                  "window (the square of the per-strain RMSEs' rms) averaged per size and fitted by MSE = a + b / size: "
                  f"sqrt(a) is what the method would reach against a noiseless truth (+ one standard error of a from "
                  f"the fit's residuals), sqrt(b / {m}) what the noise of {m} members adds; the two add in quadrature "
                  "to the rms column at the largest size. With four members a is poorly determined: read it as a "
                  "bound.", "",
                  "| method | flux given | species | rms error at sizes " + ", ".join(str(k) for k in noise_rows[0]["sizes"])
                  + f" | noiseless sqrt(a) (sqrt(a + se)) | noise of {m} sqrt(b / {m}) |", "|---|---|---|---|---|---|"]
        for r in noise_rows:
            hi = f" ({r['intrinsic_hi']:.3g})" if r.get("intrinsic_hi") is not None else ""
            lines.append(f"| {r['method']} | {r['flux']} | {r['species']} | {', '.join(f'{v:.3g}' for v in r['rms'])} | "
                         f"{r['intrinsic']:.3g}{' (a < 0)' if r['a'] < 0 else ''}{hi} | {r['noise_at_m']:.3g} |")
        lines += [""]
    if hind:
        w = win["eq11"]
        lines += ["## Does the truth obey Eq. 11 with the model's hindrance?", "",
                  f"Over y {w[0]:g}-{w[1]:g}, gamma {w[2]:g}-{w[3]:g}: the gain of a flux against the phi route's smooth "
                  "flux of the whole ensemble, <j j_phi> / <j_phi^2> (1: the same flux; noise in j does not bias it, "
                  "but scatters it: the members' gains, mean +- standard error, show how much).", "",
                  "| species | hindrance | gain of Eq. 11, ensemble | each member's (mean +- se) | gain of the measured "
                  "flux |", "|---|---|---|---|---|"]
        for sp, r in hind.items():
            each = (f"{', '.join(f'{g:.2f}' for g in r['member_gains'])} ({r['gain_mean']:.2f} +- {r['gain_se']:.2f})"
                    if "member_gains" in r else "-")
            lines.append(f"| {sp} | {r['hindrance']} | {r['gain']:.3g} | {each} | {r['gain_measured']:.3g} |")
        folds = [(sp, f) for sp, r in hind.items() for f in r.get("folds", [])]
        if folds:
            lines += ["", "The exponent alpha of gain 1 fitted on one half of the members and tried on the other "
                      "(its gain there, and the FE recovery RMSE of sigma22 there with the model's alpha and with the "
                      "fitted one):", "",
                      "| species | fitted on | alpha | tried on | gain there | FE, measured flux: model / fitted | "
                      "FE, flux from phi: model / fitted |", "|---|---|---|---|---|---|---|"]
            for sp, f in folds:
                if f["alpha"] is None:
                    lines.append(f"| {sp} | {f['fit']} | none in [0.5, 10] | {f['test']} | - | - | - |")
                    continue
                lines.append(f"| {sp} | {f['fit']} | {f['alpha']:.3g} | {f['test']} | {f['gain_test']:.3g} | "
                             f"{fmt_pm(*f['fe_measured_model'])} / {fmt_pm(*f['fe_measured_fitted'])} | "
                             f"{fmt_pm(*f['fe_from phi_model'])} / {fmt_pm(*f['fe_from phi_fitted'])} |")
        lines += [""]
    if cal is not None:
        lines += ["## Calibration (which parameters the data determine)", "",
                  f"Fitted on y points {cal['y_every']:g} a apart (the fit's own rms, 'rmse' below, is over these); the "
                  "table's RMSE is the fitted model against every y point of the window, so it also counts the truth's "
                  "structure finer than the fit's spacing (the layering of the spheres). Noise model: "
                  + ("; ".join(f"{k}: {v}" for k, v in cal["noise"].items()) or "estimated from the data's roughness")
                  + f". Determined: relative standard error below {REL_DETERMINED:g} and in no pair the fit cannot "
                  "tell apart.", "", "| parameter | fitted | standard error | relative | determined |", "|---|---|---|---|---|"]
        lines += [f"| {p['name']} | {p['value']:.4g} | {p['se']:.2g} | {p['rel']:.2g} | "
                  f"{'yes' if p['determined'] else 'no'} |" for p in cal["params"]]
        lines += ["", "```", *cal["lines"], "```", ""]
    text = "\n".join(lines) + "\n"
    record(f"truth_inverse_{args.name}", values=values, markdown=text, results=RESULTS, argv=argv,
           study="truth_inverse")
    print(text)
    return values


if __name__ == "__main__":
    main()
