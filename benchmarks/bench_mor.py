"""MOR-Physics operator learning: accuracy over seeds, generalisation, accuracy against cost, FCM data.

    python benchmarks/bench_mor.py                          # seeds, generalise, cost (~4 h on 2 cores)
    python benchmarks/bench_mor.py --parts seeds --seeds 2 --workers 1    # fewer seeds, one process
    python benchmarks/bench_mor.py --parts seeds --first-seed 2 --seeds 3   # seeds 2, 3, 4 only
    python benchmarks/bench_mor.py --parts fcm --fcm out/medium_bi/profiles.h5 --fcm-window 1,9,10,80
    python benchmarks/bench_mor.py --parts seeds --seeds 1 --workers 1 --steps 20   # smoke run

Data: the forward balance model (continuum.sbm, closure defaults) of the paper's channel
(h = 20a, phi_B = 0.4) on 201 points across the gap and 181 strains in [20, 200]: monodisperse,
and Howard bidisperse (lambda = 0.6) with beta = 0.25, 0.5, 0.75; for generalisation also
phi_B = 0.35, 0.45 (mono). The operator sees y in [5a, 35a], gamma in [20, 200] (the paper's
window). RMSE: root mean square of sigma22 over all points of a set, divided by sigma_w.

Parts:
  seeds       item 1: the default settings (A.3: width 64, depth 32, ELU, Adam 1e-3, 10000 steps;
              inputs u_z and phi, batch 4, 32 points), five seeds per data set (the seed draws the
              60/20/20 split, the initialisation and the batches); mean +- std of the test RMSE.
  generalise  item 2: trained on beta = 0.25 and 0.75, tested on 0.5 (all of it held out); trained on
              phi_B = 0.35 and 0.45, tested on 0.4; three seeds; and with inputs u_z only (Eq. 19 as
              printed) for contrast.
  cost        item 4 (monodisperse): test RMSE and training time against width, depth, steps and the
              number of strain snapshots, residual against plain stacks.
  fcm         item 3: the project's own FCM profiles (a [particles] run's profiles.h5), default settings
              (the window of that channel with --fcm-window).
Runs go --workers at a time in separate processes (one torch thread each). A default training
(10000 steps) takes 6-9 min on one core of this machine; the file is rewritten after each part, and
each finished training is appended to <name>.jsonl in the results folder, from which a rerun of the same command
takes it instead of training again (delete the .jsonl to start afresh). Beside <name>.md,
<name>.json (harness.record: the trainings as values; no speed ratio, the accuracy is the result).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from harness import parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

OUT = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
SMALLEST = ["--parts", "seeds", "--seeds", "1", "--workers", "1", "--steps", "20"]
STEPS = 0  # --steps: the training steps of every training (0: each its own)
PAPER = {"mono": "0.0221 +- 0.005", "bi025": "L 0.027 +- 0.005, S 0.017 +- 0.002",
         "bi050": "L 0.022 +- 0.004, S 0.024 +- 0.003", "bi075": "L 0.015 +- 0.002, S 0.024 +- 0.003"}


def dataset(name, n_strains=181):
    from continuum.sbm import SBMParams, solve_forward

    params = {"mono": SBMParams(), "bi025": SBMParams(kind="bidisperse", lam=0.6, beta=0.25),
              "bi050": SBMParams(kind="bidisperse", lam=0.6, beta=0.5),
              "bi075": SBMParams(kind="bidisperse", lam=0.6, beta=0.75),
              "phi035": SBMParams(phi_B=0.35), "phi040": SBMParams(phi_B=0.4),
              "phi045": SBMParams(phi_B=0.45)}[name]
    return solve_forward(params, y=np.linspace(0, 40, 201), gamma=np.linspace(20, 200, n_strains))


def job(spec):
    """One training: spec = (label, train names, held-out names or (), settings dict, n_strains, fcm path)."""
    import torch

    from inverse.mor import MORSettings, concatenate, snapshots_for, train

    torch.set_num_threads(1)
    label, names, held, kw, n_strains, fcm = spec
    st = MORSettings(**kw)
    if fcm:
        from continuum.profiles import Profiles

        profs = [Profiles.load(fcm)]
    else:
        profs = [dataset(n, n_strains) for n in names]
    snaps = concatenate([snapshots_for(p, st, name=n) for p, n in zip(profs, names or ["fcm"])])
    test = concatenate([snapshots_for(dataset(n, n_strains), st, name=n) for n in held]) if held else None
    t0 = time.perf_counter()
    m = train(snaps, st, test=test)
    r = m.report
    return dict(label=label, names=names, held=held, kw=kw, n_strains=n_strains, train=r["train_rmse"],
                validation=r["validation_rmse"], test=r["test_rmse"], heldout=r.get("heldout_rmse"),
                best=r["best_step"], seconds=time.perf_counter() - t0, n_train=r["n_train"], species=r["species"])


def fmt(v):
    return "-" if v is None else " / ".join(f"{x:.2e}" for x in v)


REUSED = 0  # trainings taken from the journal instead of run
TRAININGS = []  # every training's result, in the order of the tables (harness.record)
JOURNAL = None  # set by main: one JSON line per finished training, so a killed run resumes where it stopped


def run_jobs(specs, workers):
    if STEPS:
        specs = [(f"{label} ({STEPS} steps)", names, held, dict(kw, steps=STEPS), n, fcm)
                 for label, names, held, kw, n, fcm in specs]
    done = {}
    if JOURNAL is not None and JOURNAL.is_file():
        for line in JOURNAL.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[r["label"]] = r
    todo = [s for s in specs if s[0] not in done]
    global REUSED
    REUSED += len(specs) - len(todo)
    if done:
        print(f"{len(specs) - len(todo)} of {len(specs)} trainings already in {JOURNAL}", flush=True)
    with ProcessPoolExecutor(max_workers=workers) as ex:
        for res in ex.map(job, todo):
            print(f"{res['label']}: test {fmt(res['test'])} held out {fmt(res['heldout'])} "
                  f"({res['seconds']:.0f} s)", flush=True)
            if JOURNAL is not None:
                with JOURNAL.open("a") as f:
                    f.write(json.dumps(res, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)) + "\n")
            done[res["label"]] = res
    for s in specs:
        TRAININGS.append(done[s[0]])
        yield done[s[0]]


def part_seeds(lines, workers, seeds=5, first=0):
    specs = [(f"{d} seed {s}", [d], (), dict(seed=s), 181, None) for s in range(first, first + seeds)
             for d in ("mono", "bi025", "bi050", "bi075")]
    rows = list(run_jobs(specs, workers))
    lines += [f"## Item 1: default settings, {seeds} seed(s) per data set (forward-SBM data)", "",
              "| data | seed | species | train RMSE | validation RMSE | test RMSE | best step | training [s] |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['names'][0]} | {r['kw']['seed']} | {', '.join(r['species'])} | {fmt(r['train'])} | "
                     f"{fmt(r['validation'])} | {fmt(r['test'])} | {r['best']} | {r['seconds']:.0f} |")
    lines += ["", f"| data | test RMSE / sigma_w, mean +- std over {seeds} seed(s) (per species) | max | paper (FCM data) |",
              "|---|---|---|---|"]
    for d in ("mono", "bi025", "bi050", "bi075"):
        t = np.array([r["test"] for r in rows if r["names"][0] == d])
        lines.append(f"| {d} | " + ", ".join(f"{m:.2e} +- {s:.1e}" for m, s in zip(t.mean(0), t.std(0)))
                     + f" | {t.max():.2e} | {PAPER[d]} |")
    lines.append("")


def part_generalise(lines, workers, seeds=3, contrast=True):
    specs = []
    for s in range(seeds):
        specs.append((f"beta seed {s}", ["bi025", "bi075"], ["bi050"], dict(seed=s), 181, None))
        specs.append((f"phi_B seed {s}", ["phi035", "phi045"], ["phi040"], dict(seed=s), 181, None))
    if contrast:
        specs.append(("beta, inputs u", ["bi025", "bi075"], ["bi050"], dict(seed=0, inputs=("u",)), 181, None))
        specs.append(("phi_B, inputs u", ["phi035", "phi045"], ["phi040"], dict(seed=0, inputs=("u",)), 181, None))
    rows = list(run_jobs(specs, workers))
    lines += ["## Item 2: generalisation to an unseen suspension (default settings)", "",
              "| case | trained on | tested on (held out) | inputs | seed | test RMSE (split) | held-out RMSE | "
              "training [s] |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['label'].split(' ')[0]} | {', '.join(r['names'])} | {', '.join(r['held'])} | "
                     f"{', '.join(r['kw'].get('inputs', ('u', 'phi')))} | {r['kw']['seed']} | {fmt(r['test'])} | "
                     f"{fmt(r['heldout'])} | {r['seconds']:.0f} |")
    lines.append("")


def part_cost(lines, workers, steps=2000):
    base = dict(seed=0, steps=steps)
    specs = [(f"width {w}", ["mono"], (), dict(base, width=w), 181, None) for w in (16, 32, 64, 128)]
    specs += [(f"depth {d}", ["mono"], (), dict(base, depth=d), 181, None) for d in (2, 8, 16)]
    specs += [(f"steps {n}", ["mono"], (), dict(seed=0, steps=n), 181, None) for n in (300, 1000, 5000)]
    specs += [(f"strains {n}", ["mono"], (), dict(base), n, None) for n in (16, 46, 91)]
    specs += [("plain depth 32", ["mono"], (), dict(base, residual=False), 181, None),
              ("batch 16", ["mono"], (), dict(base, batch=16), 181, None),
              ("float64", ["mono"], (), dict(base, dtype="float64"), 181, None)]
    rows = list(run_jobs(specs, workers))
    lines += [f"## Item 4: accuracy against cost (monodisperse; width 64, depth 32, {steps} steps unless the row "
              "says otherwise; the 10000-step default is in item 1)", "",
              "| variant | training snapshots | test RMSE / sigma_w | best step | training [s] |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['label']} | {r['n_train']} | {fmt(r['test'])} | {r['best']} | {r['seconds']:.0f} |")
    lines.append("")


def part_fcm(lines, workers, path, seeds=3, window=None):
    if not path or not Path(path).is_file():
        lines += ["## Item 3: FCM profiles", "", f"not run: no FCM profiles file given ({path!r})", ""]
        return
    kw = dict(window=tuple(window)) if window else {}
    specs = [(f"fcm seed {s}", [], (), dict(kw, seed=s), 0, path) for s in range(seeds)]
    rows = list(run_jobs(specs, workers))
    lines += [f"## Item 3: the project's FCM profiles ({path}), default settings"
              + (f" but window y, gamma = {list(window)}" if window else ""), "",
              "| seed | species | train RMSE | validation RMSE | test RMSE | training [s] |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['kw']['seed']} | {', '.join(r['species'])} | {fmt(r['train'])} | {fmt(r['validation'])} | "
                     f"{fmt(r['test'])} | {r['seconds']:.0f} |")
    lines += ["", "Paper (its FCM runs, h = 20a): " + "; ".join(f"{k} {v}" for k, v in PAPER.items()), ""]


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--parts", default="seeds,generalise,cost")
    ap.add_argument("--fcm", default="", help="FCM profiles file for the fcm part")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=0, help="seeds per case (default: 5 seeds, 3 generalise, 3 fcm)")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds part: first seed (seeds first .. first+n-1)")
    ap.add_argument("--fcm-window", default="", help="y0,y1,gamma0,gamma1 for the fcm part (its channel's own)")
    ap.add_argument("--cost-steps", type=int, default=2000, help="training steps of the cost variants")
    ap.add_argument("--no-contrast", action="store_true", help="generalise: skip the u-only contrast runs")
    ap.add_argument("--steps", type=int, default=0, help="training steps of every training (smoke runs; 0: each its own)")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    global STEPS
    STEPS = args.steps
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    parts = [p.strip() for p in args.parts.split(",")]
    lines = ["# MOR-Physics operator learning: accuracy, generalisation, cost", "",
             f"Command: `python benchmarks/bench_mor.py {' '.join(argv)}`; "
             f"machine: {platform.machine()} CPU, {os.cpu_count()} cores (shared container), {args.workers} "
             "run(s) at a time, one torch thread each; no GPU was available.", "",
             " ".join(next(p for p in __doc__.split("\n\n") if p.startswith("Data:")).split()), ""]
    name = "mor" if parts == ["seeds", "generalise", "cost"] else "mor_" + "_".join(parts)
    global JOURNAL
    JOURNAL = OUT / f"{name}.jsonl"
    n = {"seeds": 5, "generalise": 3, "fcm": 3}
    for p in parts:
        k = dict(seeds=args.seeds or n[p]) if p in n else {}
        if p == "seeds":
            k["first"] = args.first_seed
        if p == "generalise":
            k["contrast"] = not args.no_contrast
        if p == "cost":
            k["steps"] = args.cost_steps
        if p == "fcm":
            win = [float(v) for v in args.fcm_window.split(",")] if args.fcm_window else None
            part_fcm(lines, args.workers, args.fcm, window=win, **k)
        else:
            {"seeds": part_seeds, "generalise": part_generalise, "cost": part_cost}[p](lines, args.workers, **k)
        record(name, values={"parts": parts[:parts.index(p) + 1], "trainings": TRAININGS}, results=OUT, argv=argv,
               markdown="\n".join(lines + [f"(after part {p}, {time.perf_counter() - t0:.0f} s)"]), study="mor")
    lines.append(f"Total {time.perf_counter() - t0:.0f} s.")
    if REUSED:
        lines.append(f"{REUSED} training(s) were taken from the journal {JOURNAL.relative_to(OUT.parent.parent)} "
                     "(written by earlier runs of this script, e.g. with --first-seed; a default training is "
                     "deterministic on one machine and thread count); their times are those of the runs that made them.")
    record(name, values={"parts": parts, "trainings": TRAININGS, "seconds": time.perf_counter() - t0}, results=OUT,
           argv=argv, markdown="\n".join(lines), study="mor")
    return 0


if __name__ == "__main__":
    sys.exit(main())
