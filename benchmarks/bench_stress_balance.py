"""Stress bookkeeping of the FCM truth (issue 12 item 2): total shear stress, dilute viscosity,
normal stresses.

    python benchmarks/bench_stress_balance.py [--out out/stress_balance] [--parts shear,dilute,lubrication,normal]
        [--develop 20] [--measure 32] [--seeds 6] [--extra RUN ...]

shear:  cases/small_mono_fcm.toml (h = 5 a, phi_B = 0.4) developed with monopoles to strain
        --develop, then reseeded (jiggle of the paper's rms, particles.motion.reseed) into the same
        channel with stresslets and run --measure strain units; frames after the first strain
        unit of the stresslet part are averaged. Total shear stress mu dU/dy (the solver's fluid
        field, solved again at each frame) + Sigma^p_yz (the written stresslet + contact stress)
        against sigma_w (1 - y/h). The monopole part is judged the same way (its particle stress
        is the contact stress alone).
dilute: phi_B = 0.05, h = 10 a, 20 a x 20 a periodic, stresslets, --seeds random starts, 0.5
        strain each: relative viscosity Q_0 / Q against 1 + 2.5 phi + 5.2 phi^2, and against the
        same law applied to the measured phi(y) (its particle-free wall layers).
lubrication: the total shear stress of a short run with and without the lubrication effect.
normal: bulk (more than 2 a from the walls) particle stresses of the stresslet part: Pi, sigma22,
        N1, N2; and of each --extra run folder (e.g. the medium bidisperse ensemble members).
Writes out/benchmarks/stress_balance.md, stress_balance.png and stress_balance.json (harness.record:
the tables' lines as values; no speed ratio, the bookkeeping is the result).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from harness import command, parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import machine, results_dir  # noqa: E402  (benchmarks/machine.py)

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--parts", "dilute", "--seeds", "1", "--out", "out/benchmarks/stress_balance_smallest"]


def shear_runs(out, develop, measure):
    from particles.motion.dynamics import simulate
    from particles.motion.reseed import PAPER_RMS, write_reseeded_run
    from suspflow.scenes import load_scene
    from suspflow.stages.particles import config_from_scene

    scene = load_scene("cases/small_mono_fcm.toml")
    mono = config_from_scene(scene)
    dev = out / "develop"
    t0 = time.perf_counter()
    simulate(mono, dev, strain=develop, progress=False)
    t_dev = time.perf_counter() - t0
    import dataclasses

    cfg = dataclasses.replace(mono, effects=tuple(mono.effects) + ("stresslets",))
    meas = out / "stresslets"
    if not (meas / "checkpoint.h5").exists():
        write_reseeded_run(dev, meas, cfg, develop, PAPER_RMS, 1000)
    t0 = time.perf_counter()
    simulate(cfg, meas, strain=develop + measure, progress=False)
    return dev, meas, t_dev, time.perf_counter() - t0


def frames_between(traj, lo, hi):
    from particles.trajectory.h5md import read_trajectory

    g = read_trajectory(traj)["strain"]
    return np.flatnonzero((g >= lo - 1e-9) & (g <= hi + 1e-9))


def shear_part(out, develop, measure, lines, figs):
    from particles.trajectory import stress_balance as sb

    dev, meas, t_dev, t_meas = shear_runs(out, develop, measure)
    lines += ["## Total shear stress in a developed channel", "",
              f"cases/small_mono_fcm.toml (N = 95, h = 5 a, phi_B = 0.4, 10 a x 10 a): monopoles to strain "
              f"{develop:g} ({t_dev:.0f} s this invocation), then reseeded with stresslets to strain "
              f"{develop + measure:g} ({t_meas:.0f} s). tau_f = mu dU/dy of the plane-averaged fluid velocity "
              "(the solver's field, solved again at each frame's positions), Sigma^p_yz = the written stresslet "
              "+ contact stress (phasic average, cross sections). Error = max |total - sigma_w (1 - y/h)| / "
              "sigma_w over the points more than 1 a from both walls: 'odd part' of the total about the "
              "centreline, and the raw total (whose finite average keeps a constant offset, the channel mean "
              "of Sigma^p_yz, which moves the wall stress by the same amount).", "",
              "| run | strain window | frames | error (odd part), > 1 a from the walls | at y / a | "
              "error (odd part), > 2.5 a | error (raw total), > 1 a | offset / sigma_w | "
              "wall stress / sigma_w | particle share of the stress at y = 2.5 a |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    cases = [("monopoles (contact stress only)", dev / "trajectory.h5", develop / 2, develop),
             ("stresslets", meas / "trajectory.h5", develop + 1.0, develop + measure)]
    result = {}
    for name, traj, lo, hi in cases:
        fr = frames_between(traj, lo, hi)
        bal = sb.shear_balance(traj, frames=fr)
        e_odd, e_raw = sb.balance_error(bal), sb.balance_error(bal, part="total")
        e_far = sb.balance_error(bal, margin=2.5)
        y, h = bal["y"], bal["h"]
        sel = (y > 1.0) & (y < 2 * h - 1.0)
        worst = y[sel][int(np.argmax(np.abs(bal["antisymmetric"][sel] - bal["expected"][sel])))]
        worst = min(worst, 2 * h - worst)
        k = int(np.argmin(np.abs(bal["y"] - 2.5)))
        share = bal["particle"][k] / bal["total"][k]
        lines.append(f"| {name} | {lo:g}-{hi:g} | {fr.size} | {e_odd:.4f} | {worst:.2f} | {e_far:.4f} | {e_raw:.4f} | "
                     f"{bal['offset'] / bal['sigma_w']:+.4f} | {bal['wall_stress'] / bal['sigma_w']:.4f} | {share:.3f} |")
        result[name] = (bal, fr)
    lines += ["", "The particle stress is spread over y by the spheres' cross sections (the phasic average of "
              "Eqs. 2-3); FCM spreads it by its narrower Gaussian envelopes. Where the wall layering makes phi "
              "change by a factor 2 within a radius (y < 2.5 a here: the layers at 1.1 a and 2.6 a, the gap "
              "between them at 2.1 a) the two spreadings differ, and the sum misses the line there by more "
              "than in the bulk.", "", "Profiles (stresslet run, lower half; stresses / sigma_w):", "",
              "| y / a | phi | tau_f | Sigma^p_yz | total | odd part | 1 - y/h |", "|---|---|---|---|---|---|---|"]
    bal = result["stresslets"][0]
    sw = bal["sigma_w"]
    for i in range(0, bal["y"].size // 2, 2):
        lines.append(f"| {bal['y'][i]:.3f} | {bal['phi'][i]:.3f} | {bal['fluid'][i] / sw:.4f} | "
                     f"{bal['particle'][i] / sw:.4f} | {bal['total'][i] / sw:.4f} | "
                     f"{bal['antisymmetric'][i] / sw:.4f} | {bal['expected'][i] / sw:.4f} |")
    lines.append("")
    figs["shear"] = result
    return meas, result["stresslets"][1], develop + 1.0, develop + measure


def dilute_part(out, seeds, lines):
    from particles.trajectory import stress_balance as sb
    from particles.motion.dynamics import SimConfig, simulate
    from particles.trajectory.h5md import read_trajectory

    lines += ["## Relative viscosity of a dilute channel", "",
              "phi_B = 0.05, H_y = 20 a (h = 10 a), 20 a x 20 a periodic (N = 95), f_D h = 0.576, walls, contact, "
              "stresslets (CG tol 1e-2), dt = 4e-3, 0.5 strain units from each random start, frames every 0.05. "
              "mu_r = Q_0 / Q, Q the flow rate of the solver's plane-averaged velocity, Q_0 = f_D H^3 / 12 mu. "
              "'profile law': 1 + 2.5 phi + 5.2 phi^2 applied to the run's own phi(y) (time-averaged, "
              "symmetrised), which has particle-free layers at the walls where the shear stress is largest.", "",
              "| seed | N | phi | mu_r (mean of frames) | 1 + 2.5 phi + 5.2 phi^2 | difference | profile law | "
              "difference | seconds |", "|---|---|---|---|---|---|---|---|---|"]
    mus, preds, phis = [], [], []
    for seed in range(seeds):
        cfg = SimConfig(L_x=20.0, H_y=20.0, L_z=20.0, f_D=0.0576, kind="monodisperse", phi_B=0.05,
                        effects=("walls", "contact", "stresslets"), dt=4e-3, strain=0.5, output_every=0.05,
                        checkpoint_every=1.0, inflation_steps=200, seed=seed, planner="estimate")
        run = out / f"dilute_{seed}"
        t0 = time.perf_counter()
        simulate(cfg, run, progress=False)
        fl = sb.fluid_profiles(run / "trajectory.h5")
        m, _, _ = sb.relative_viscosity(fl)
        t = read_trajectory(run / "trajectory.h5")
        n = t["radius"].size
        phi = n * 4.0 / 3.0 * np.pi / (20.0 ** 3)
        bal = sb.shear_balance(run / "trajectory.h5", fluid=fl)
        pred = sb.viscosity_from_profile(bal["y"], bal["phi"], cfg.f_D, cfg.H_y)
        eb = sb.einstein_batchelor(phi)
        lines.append(f"| {seed} | {n} | {phi:.4f} | {m:.4f} | {eb:.4f} | {m / eb - 1:+.2%} | {pred:.4f} | "
                     f"{m / pred - 1:+.2%} | {time.perf_counter() - t0:.0f} |")
        mus.append(m)
        preds.append(pred)
        phis.append(phi)
    mus, preds = np.array(mus), np.array(preds)
    eb = sb.einstein_batchelor(float(np.mean(phis)))
    se = float(np.std(mus, ddof=1) / np.sqrt(mus.size)) if mus.size > 1 else float("nan")
    lines += ["", f"Mean over {mus.size} starts: mu_r = {mus.mean():.4f} +- {se:.4f} (standard error); "
              f"1 + 2.5 phi + 5.2 phi^2 = {eb:.4f}: difference {mus.mean() / eb - 1:+.2%}; profile law "
              f"{preds.mean():.4f}: difference {mus.mean() / preds.mean() - 1:+.2%}. Without stresslets "
              "(monopoles, force- and torque-free spheres) FCM leaves the flow rate unchanged (mu_r = 1 up to "
              "the rare contact forces): the viscosity is the stresslets'.", ""]


def lubrication_part(out, lines):
    """The same balance with the lubrication effect: a short run from a random start (a step costs
    22-25 times one without), with and without lubrication."""
    from particles.trajectory import stress_balance as sb
    from particles.motion.dynamics import SimConfig, simulate

    lines += ["## Total shear stress with lubrication", "",
              "phi_B = 0.3, H_y = 10 a, 10 a x 10 a, walls, contact, stresslets, with and without the lubrication "
              "effect, 0.06 strain units from the same random start (frames every 0.01). With lubrication the "
              "written stress includes the lubrication stress (pair and wall forces' virials, docs/lubrication.md) "
              "and the fluid is solved with the lubrication forces. Errors as above (odd part, / sigma_w).", "",
              "| effects | frames | error > 1 a | error > 2.5 a | resolved wall stress / sigma_w | seconds |",
              "|---|---|---|---|---|---|"]
    for eff in (("walls", "contact", "stresslets"), ("walls", "contact", "stresslets", "lubrication")):
        cfg = SimConfig(L_x=10.0, H_y=10.0, L_z=10.0, f_D=0.1152, kind="monodisperse", phi_B=0.3, effects=eff,
                        dt=4e-3, strain=0.06, output_every=0.01, checkpoint_every=1.0, inflation_steps=50,
                        planner="estimate")
        run = out / ("lubrication" if "lubrication" in eff else "no_lubrication")
        t0 = time.perf_counter()
        simulate(cfg, run, progress=False)
        bal = sb.shear_balance(run / "trajectory.h5")
        lines.append(f"| {', '.join(eff)} | {bal['frames'].size} | {sb.balance_error(bal):.4f} | "
                     f"{sb.balance_error(bal, margin=2.5):.4f} | {bal['wall_stress'] / bal['sigma_w']:.4f} | "
                     f"{time.perf_counter() - t0:.0f} |")
    lines += ["", "With lubrication the fluid's resolved wall stress is well below sigma_w: the wall-particle "
              "lubrication forces carry the rest (the stress of the unresolved gap). Their virial is spread over "
              "the sphere by the phasic average, not over the gap between wall and sphere, so the balance misses "
              "within the first 2.5 a and holds beyond.", ""]


def normal_part(runs, lines):
    from particles.trajectory import stress_balance as sb

    lines += ["## Normal stresses in the bulk (phi_B = 0.4)", "",
              "Time-averaged particle stresses (all species) more than 2 a from the walls, in units of sigma_w; "
              "indices 1 = vorticity (x), 2 = gradient (y), 3 = flow (z) as in the paper; N1 = sigma33 - sigma22, "
              "N2 = sigma22 - sigma11; Pi = contact pressure (Eq. 4); p = -tr(Sigma^p)/3; +- the standard error of "
              "the frames' bulk values (frames are correlated, so a lower bound).", "",
              "| run | strain window | frames | Pi | p | sigma11 | sigma22 | sigma33 | N1 | N2 | Pi > 0, sigma22 < 0, N2 < 0 |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, traj, fr, lo, hi in runs:
        r = sb.normal_stresses(traj, frames=fr)
        sw = r["sigma_w"]
        ok = r["pressure"] > 0 and r["sigma22"] < 0 and r["N2"] < 0
        lines.append(f"| {name} | {lo:g}-{hi:g} | {len(fr)} | {r['pressure'] / sw:.4f} | "
                     f"{r['particle_pressure'] / sw:.4f} | {r['sigma11'] / sw:.4f} | {r['sigma22'] / sw:.4f} | "
                     f"{r['sigma33'] / sw:.4f} | {r['N1'] / sw:+.4f} +- {r['N1_stderr'] / sw:.4f} | "
                     f"{r['N2'] / sw:+.4f} +- {r['N2_stderr'] / sw:.4f} | {'yes' if ok else 'NO'} |")
    lines.append("")


def plot(figs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = figs.get("shear")
    if not res:
        return
    fig, axes = plt.subplots(1, len(res), figsize=(5.5 * len(res), 4), squeeze=False)
    for ax, (name, (bal, _)) in zip(axes[0], res.items()):
        sw, y = bal["sigma_w"], bal["y"]
        ax.plot(y, bal["fluid"] / sw, label=r"fluid $\mu\,dU/dy$")
        ax.plot(y, bal["particle"] / sw, label=r"particle $\Sigma^p_{yz}$")
        ax.plot(y, bal["total"] / sw, "k", label="total")
        ax.plot(y, bal["expected"] / sw, "r--", label=r"$\sigma_w(1-y/h)$")
        ax.set_xlabel("y / a")
        ax.set_ylabel(r"stress / $\sigma_w$")
        ax.set_title(name)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--out", default="out/stress_balance")
    ap.add_argument("--parts", default="shear,dilute,lubrication,normal")
    ap.add_argument("--develop", type=float, default=20.0)
    ap.add_argument("--measure", type=float, default=32.0)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--extra", nargs="*", default=[], help="run folders whose bulk normal stresses to add")
    ap.add_argument("--extra-from", type=float, default=10.0, help="first strain of the --extra frames")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    parts = set(args.parts.split(","))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cmd = command("stress_balance", argv)
    lines = ["# Stress bookkeeping of the FCM truth", "",
             f"Command: `{cmd.strip()}`; machine: {machine()}, "
             f"{time.strftime('%Y-%m-%d %H:%M')}.", ""]
    figs = {}
    normal_runs = []
    if "shear" in parts or "normal" in parts:
        meas, fr, lo, hi = shear_part(out, args.develop, args.measure, lines, figs)
        normal_runs.append(("small mono, stresslets", meas / "trajectory.h5", fr, lo, hi))
    if "dilute" in parts:
        dilute_part(out, args.seeds, lines)
    if "lubrication" in parts:
        lubrication_part(out, lines)
    if "normal" in parts:
        for run in args.extra:
            traj = Path(run) / "trajectory.h5"
            fr = frames_between(traj, args.extra_from, 1e9)
            from particles.trajectory.h5md import read_trajectory

            g = read_trajectory(traj)["strain"]
            normal_runs.append((f"{run} (monopoles: contact stress)", traj, fr, args.extra_from, float(g[-1])))
        normal_part(normal_runs, lines)
    text = "\n".join(lines) + "\n"
    print(text)
    target = RESULTS / "stress_balance.md"
    values = {"parts": sorted(parts), "lines": lines}
    if parts >= {"shear", "dilute", "lubrication", "normal"} or not target.is_file():
        record("stress_balance", values=values, markdown=text, results=RESULTS, argv=argv)
        plot(figs, RESULTS / "stress_balance.png")
    else:
        # a partial run replaces its own sections of the record and says when and how it was made
        record("stress_balance", values=values, markdown=merge_sections(target.read_text(), lines[4:], lines[2]),
               results=RESULTS, argv=argv)


def merge_sections(old, new_lines, command):
    """``old`` (markdown) with each "## " section of ``new_lines`` replaced (or appended), each
    replaced section starting with ``command`` (the partial run's command line)."""
    def split(lines):
        head, sections, name = [], {}, None
        for line in lines:
            if line.startswith("## "):
                name = line
                sections[name] = [line]
            elif name is None:
                head.append(line)
            else:
                sections[name].append(line)
        return head, sections

    head, sections = split(old.rstrip("\n").split("\n"))
    _, fresh = split(new_lines)
    for name, body in fresh.items():
        while body and not body[-1].strip():
            body.pop()
        sections[name] = [body[0], "", "Re-run of this section alone. " + command, *body[1:], ""]
    return "\n".join(head + [line for body in sections.values() for line in body]).rstrip("\n") + "\n"


if __name__ == "__main__":
    main()
