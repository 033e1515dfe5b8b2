"""Work-precision study of the particle truth at the paper's gap (suspflow.truth_study).

    python benchmarks/study_truth.py run    --out DIR [--variants ref,dt8e-3,...] [--members 4]
                                            [--workers 2] [--strain 20] [--nice 19]
    python benchmarks/study_truth.py report --out DIR [--window 5,20] [--record]
    python benchmarks/study_truth.py status --out DIR
    python benchmarks/study_truth.py cost   --out DIR [--variants ...] [--steps 300] [--rounds 2]
    python benchmarks/study_truth.py bookkeeping --out DIR [--variant ref] [--window 5,20] [--width 1]
                                                 [--record]

``run`` writes each variant's scene (cases/gap_mono_fcm.toml with the variant's keys changed) to
DIR/scenes/ and runs it as ``suspflow ensemble DIR/scenes/V.toml -o DIR/V --strain S``, one
variant after another; rerunning the same command resumes every member from its checkpoint
(a run longer than a session is simply started again). ``report`` compares every variant whose
members reached the window with the reference (``ref``): per field the Welch statistic and its
p-value, the verdict, and the cost per strain unit; it prints the table and, with ``--record``,
writes it to benchmarks/results/truth_study.{md,json} (else to DIR/truth_study.{md,json}).
``status`` prints each member's strain. ``cost`` measures each variant's particle-steps/s on one
thread in one process sequence (``suspflow simulate --steps S`` from the variant's random start, the
variants alternating over ``--rounds``; the median), so that the costs compare as ratios measured
in the same run; ``report`` then takes the seconds per strain unit from DIR/costs.json (N x steps
per strain unit / rate, the steps per strain unit h / (U_z dt) from the variant's own members, else
the reference's) instead of the members' own summaries, which depend on the load they ran under.
``bookkeeping`` checks a variant's shear stress balance over the strain window
(suspflow.truth_study.shear_bookkeeping: fluid + particle shear stress against sigma_w (1 - y/h)
more than 2.5a from the walls, as running means over --width a); with ``--record`` it adds the
result to benchmarks/results/truth_bookkeeping.{md,json} (one row per ensemble, window and width).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from continuum.files import atomic_write_text  # noqa: E402
from suspflow import truth_study as ts  # noqa: E402

BASE = REPO / "cases" / "gap_mono_fcm.toml"


def _members(out, name):
    return sorted((out / name).glob("member_*"), key=lambda p: int(p.name.split("_")[1]))


def _checkpoint(member):
    """(step, strain) of a member's checkpoint, (0, 0.0) where it has none."""
    import h5py

    try:
        with h5py.File(member / "checkpoint.h5", "r") as f:
            return int(f.attrs["step"]), float(f.attrs["strain"])
    except (OSError, KeyError):
        return 0, 0.0


def _strain(member):
    return _checkpoint(member)[1]


def _steps_per_strain(out, name):
    """Mean steps per strain unit of a variant's members (h / (U_z dt) as they ran), or None."""
    vals = [st / g for st, g in map(_checkpoint, _members(out, name)) if g > 0]
    return float(np.mean(vals)) if vals else None


def cmd_run(a):
    out = Path(a.out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    base = tomllib.loads(BASE.read_text())
    names = a.variants.split(",")
    for name in names:
        v = ts.variant(name)
        scene = out / "scenes" / f"{name}.toml"
        text = ts.scene_text(base, v.changes, header=f"truth study variant {name}: {v.why}\nmade from {BASE.name}")
        if not scene.exists() or scene.read_text() != text:
            atomic_write_text(scene, text)
        cmd = ["nice", "-n", str(a.nice), sys.executable, "-m", "suspflow.cli", "ensemble", str(scene), "-o",
               str(out / name), "--members", str(a.members), "--workers", str(a.workers), "--threads", "1",
               "--strain", repr(float(a.strain))]
        print(f"== {name}: {' '.join(cmd[3:])}", flush=True)
        rc = subprocess.call(cmd, cwd=REPO)
        if rc:
            print(f"study_truth.py: variant {name} ended with status {rc}", file=sys.stderr)
            return rc
    return 0


def _load_members(out, name, window, bin_width):
    from continuum.profiles import Profiles

    samples, costs, centres, frames = [], [], None, 0
    for m in _members(out, name):
        prof = None
        if (m / "profiles.h5").is_file():
            prof = Profiles.load(m / "profiles.h5")
        if prof is None or prof.gamma.max() < window[1] - 1e-9:
            continue
        res, centres, nf = ts.member_profile(prof, window, bin_width=bin_width)
        samples.append(res)
        frames += nf
        if (m / "member.log").is_file():
            c = ts.member_cost((m / "member.log").read_text())
            if c:
                costs.append(ts.seconds_per_strain(*c))
    return samples, costs, centres, frames


def cmd_report(a):
    out = Path(a.out)
    window = tuple(float(x) for x in a.window.split(","))
    ref_samples, ref_costs, centres, _ = _load_members(out, "ref", window, a.bin)
    if len(ref_samples) < 2:
        print(f"study_truth.py: the reference has {len(ref_samples)} members past strain {window[1]:g}; "
              "allowed: at least 2", file=sys.stderr)
        return 2
    ref = ts.ensemble_profile(ref_samples)
    costs_measured = (json.loads((out / "costs.json").read_text())["variants"] if (out / "costs.json").is_file()
                      else {})
    rows, records = [], []
    for v in ts.VARIANTS:
        samples, costs, _, frames = _load_members(out, v.name, window, a.bin)
        if len(samples) < 2:
            continue
        ens = ts.ensemble_profile(samples)
        cmp = ts.compare(ens, ref) if v.name != "ref" else {}
        verdict = ts.verdict(cmp) if cmp else "reference"
        paired = ts.compare_paired(samples, ref_samples) if v.name != "ref" else {}
        paired_verdict = ts.verdict(paired) if paired else "-"
        cost = float(np.mean(costs)) if costs else float("nan")
        if v.name in costs_measured:
            sps = _steps_per_strain(out, v.name) or _steps_per_strain(out, "ref")
            cost = costs_measured[v.name]["N"] * sps / costs_measured[v.name]["rate"]
        records.append(dict(variant=v.name, why=v.why, members=len(samples), frames=frames, verdict=verdict,
                            paired_verdict=paired_verdict, seconds_per_strain=cost, fields=cmp, paired=paired))
        worst = min(cmp.items(), key=lambda kv: kv[1]["p"]) if cmp else None
        pw = min(paired.items(), key=lambda kv: kv[1]["p"]) if paired else None
        rows.append(f"| {v.name} | {len(samples)} | {cost:.0f} | {verdict} | {paired_verdict}"
                    + (f" ({pw[0]}, p {pw[1]['p']:.1e})" if pw else "") + " | "
                    + (f"{worst[0]} (T {worst[1]['T']:.2f}, p {worst[1]['p']:.1e}, rms diff "
                       f"{worst[1]['rms_diff_over_se']:.1f} se)" if worst else "-") + " |")
    head = [f"Truth study, window gamma in [{window[0]:g}, {window[1]:g}], bins of {a.bin:g} a, folded about "
            "the centreplane; T = mean over bins of the Welch t^2 (E[T] = nu/(nu-2) under the null), p its "
            "Monte Carlo p-value; verdict at 5 % / 0.1 % family-wise (Bonferroni over fields).", "",
            "Cost: seconds per strain unit of one member on one thread"
            + (" (particle-steps/s measured by `study_truth.py cost`, all variants in one run)" if costs_measured
               else " (from the members' own run summaries, under whatever load they ran)") + ".", "",
            "Paired: member k against the reference's member k (the same seed and random start); over a short "
            "span the two are correlated, which the independent test ignores (its p then comes out near 1), "
            "so the paired verdict is the one to read for variants of the same seeds.", "",
            "| variant | members | s per strain (1 thread) | verdict (independent) | verdict (paired) | "
            "least compatible field (independent) |",
            "|---|---|---|---|---|---|"]
    detail = ["", "Per field: rms difference from the reference in reference standard errors (p of T).", "",
              "| variant | " + " | ".join(ts.STUDY_FIELDS) + " |", "|---|" + "---|" * len(ts.STUDY_FIELDS)]
    for rec in records:
        if rec["fields"]:
            detail.append(f"| {rec['variant']} | " + " | ".join(
                f"{rec['fields'][f]['rms_diff_over_se']:.1f} ({rec['fields'][f]['p']:.1g})" if f in rec["fields"]
                else "-" for f in ts.STUDY_FIELDS) + " |")
    import time as _time

    from machine import machine

    prov = ["", f"Made by `python benchmarks/study_truth.py report --out DIR --window {a.window} --bin {a.bin:g}`"
            f"{' --record' if a.record else ''} on {_time.strftime('%Y-%m-%d %H:%M UTC', _time.gmtime())}; "
            f"members ran on {machine()}; the members' data: benchmarks/results/truth_study/ (docs/truth_study.md)."]
    text = "\n".join(head + rows + detail + prov) + "\n"
    print(text)
    dest = HERE / "results" if a.record else out
    dest.mkdir(parents=True, exist_ok=True)
    atomic_write_text(dest / "truth_study.md", text)
    atomic_write_text(dest / "truth_study.json", json.dumps(dict(window=window, bin=a.bin, variants=records), indent=1))
    print(f"wrote {dest / 'truth_study.md'}, {dest / 'truth_study.json'}")
    return 0


def cmd_status(a):
    out = Path(a.out)
    for v in ts.VARIANTS:
        ms = _members(out, v.name)
        if ms:
            print(f"{v.name}: " + ", ".join(f"{m.name} {_strain(m):.2f}" for m in ms))
    return 0


def cmd_bookkeeping(a):
    out = Path(a.out)
    members = _members(out, a.variant)
    if not members:
        print(f"study_truth.py: error: {out / a.variant}: no members; allowed: a variant that ran "
              f"(`status` lists them)", file=sys.stderr)
        return 2
    try:
        g0, g1 = (float(v) for v in a.window.split(","))
        if not (math.isfinite(g0) and math.isfinite(g1) and 0 <= g0 < g1):
            raise ValueError
    except ValueError:
        print(f"study_truth.py: error: --window {a.window}: allowed: two strains G0,G1 with 0 <= G0 < G1",
              file=sys.stderr)
        return 2
    if not (math.isfinite(a.width) and a.width >= 0):
        print(f"study_truth.py: error: --width {a.width:g}: allowed: a running-mean width >= 0 (in a)", file=sys.stderr)
        return 2
    try:
        entries = bookkeeping_entries() if a.record else None   # a damaged record is refused before the work
        r = ts.shear_bookkeeping(members, (g0, g1), width=a.width)
    except ValueError as exc:
        print(f"study_truth.py: error: {exc}", file=sys.stderr)
        return 2
    print(f"{a.variant}: {r['members']} members, strain window [{g0:g}, {g1:g}]: fluid + particle shear stress "
          f"against sigma_w (1 - y/h) = {r['sigma_w']:g} (1 - y/h) more than {r['margin']:g} a from the walls: "
          f"largest deviation {100 * r['max']:.2f} % of sigma_w at y = {r['where']:g} a (members' standard "
          f"error there {100 * r['stderr']:.2f} %), as {a.width:g} a running means; point by point "
          f"{100 * r['raw_max']:.2f} %")
    if a.record:
        path = record_bookkeeping(out, a, (g0, g1), r, entries)
        print(f"wrote {path}, {path.with_suffix('.json')}")
    return 0


BOOKKEEPING_LIMIT = 0.03   # the criterion: within 3 % of sigma_w more than 2.5a from the walls


def bookkeeping_entries():
    """The entries of benchmarks/results/truth_bookkeeping.json ([] when there is none yet)."""
    jpath = HERE / "results" / "truth_bookkeeping.json"
    if not jpath.is_file():
        return []
    try:
        entries = json.loads(jpath.read_text())["entries"]
        for e in entries:
            (e["ensemble"], e["window"], e["width"])
        return entries
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        raise ValueError(f"{jpath}: not a bookkeeping record; allowed: the file `bookkeeping --record` writes "
                         "(remove it to start a new one)") from None


def record_bookkeeping(out, a, window, r, entries):
    """Add (or replace) this variant's entry in benchmarks/results/truth_bookkeeping.{json,md}: one row per
    ensemble folder, window and width, with the command that remakes it."""
    import time as _time

    from machine import machine

    dest = HERE / "results"
    dest.mkdir(parents=True, exist_ok=True)
    jpath = dest / "truth_bookkeeping.json"
    try:
        shown = Path(out).resolve().relative_to(REPO)
    except ValueError:
        shown = Path(out)
    entry = dict(ensemble=str(shown / a.variant), members=int(r["members"]), window=list(window), width=a.width,
                 margin=float(r["margin"]), sigma_w=float(r["sigma_w"]), max=float(r["max"]), where=float(r["where"]),
                 stderr=float(r["stderr"]), raw_max=float(r["raw_max"]),
                 within=bool(r["max"] <= BOOKKEEPING_LIMIT),
                 command=(f"python benchmarks/study_truth.py bookkeeping --out {shown} --variant {a.variant} "
                          f"--window {window[0]:g},{window[1]:g} --width {a.width:g} --record"),
                 date=_time.strftime("%Y-%m-%d %H:%M UTC", _time.gmtime()), machine=machine())
    key = (entry["ensemble"], entry["window"], entry["width"])
    entries = [e for e in entries if (e["ensemble"], e["window"], e["width"]) != key] + [entry]
    entries.sort(key=lambda e: (e["ensemble"], e["window"], e["width"]))
    rows = ["# Shear stress bookkeeping of the FCM truth ensembles", "",
            "Fluid + particle shear stress (suspflow.truth_study.shear_bookkeeping: per member the fluid's mu dU/dy "
            "solved again at each frame with the run's own mobility, plus the written particle shear stress, "
            "stresslet + contact; the part odd about the centreplane, averaged over the frames in the strain window "
            "and over the members) against sigma_w (1 - y/h). 'largest': the largest deviation more than 'margin' a "
            f"from the walls, as running means over 'width' a, in % of sigma_w; the issue's criterion is "
            f"{100 * BOOKKEEPING_LIMIT:g} %. 'se': the members' standard error there; 'point by point': the "
            "largest deviation without the running mean.", "",
            "| ensemble | members | strain window | width [a] | largest [% sigma_w] | at y [a] | se [%] | "
            "point by point [%] | within 3 % | date, machine | command |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        rows.append(f"| {e['ensemble']} | {e['members']} | {e['window'][0]:g}-{e['window'][1]:g} | {e['width']:g} | "
                    f"{100 * e['max']:.2f} | {e['where']:.2f} | {100 * e['stderr']:.2f} | {100 * e['raw_max']:.2f} | "
                    f"{'yes' if e['within'] else 'no'} | {e['date']}, {e['machine']} | `{e['command']}` |")
    atomic_write_text(jpath, json.dumps(dict(entries=entries), indent=1))
    atomic_write_text(dest / "truth_bookkeeping.md", "\n".join(rows) + "\n")
    return dest / "truth_bookkeeping.md"


def cmd_cost(a):
    import statistics
    import tempfile

    out = Path(a.out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    base = tomllib.loads(BASE.read_text())
    names = a.variants.split(",")
    rates = {n: [] for n in names}
    sizes = {}
    env = dict(os.environ, **{k: "1" for k in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")})
    for r in range(a.rounds):
        for name in names:
            v = ts.variant(name)
            scene = out / "scenes" / f"cost_{name}.toml"
            atomic_write_text(scene, ts.scene_text(base, v.changes, header=f"cost of variant {name}"))
            with tempfile.TemporaryDirectory(dir=out) as run:
                proc = subprocess.run([sys.executable, "-m", "suspflow.cli", "simulate", str(scene), "-o",
                                       str(Path(run) / "r"), "--steps", str(a.steps), "-q"], cwd=REPO, env=env,
                                      capture_output=True, text=True)
            c = ts.member_cost(proc.stdout)
            if proc.returncode or c is None:
                print(f"study_truth.py: cost of {name} failed: {(proc.stderr or proc.stdout).strip()[-300:]}",
                      file=sys.stderr)
                return 2
            sizes[name] = c[0]
            rates[name].append(c[1])
            print(f"round {r + 1}: {name}: N = {c[0]}, {c[1]:.0f} particle-steps/s", flush=True)
    res = {n: dict(N=sizes[n], rate=statistics.median(rates[n]), rates=rates[n]) for n in names}
    from machine import machine

    # one file per cost run: the variants' rates compare as ratios measured in the same run
    atomic_write_text(out / "costs.json", json.dumps(dict(machine=machine(), steps=a.steps, rounds=a.rounds,
                                                          variants=res), indent=1))
    print(f"wrote {out / 'costs.json'}")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(prog="study_truth.py", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", required=True)
    r.add_argument("--variants", default=",".join(v.name for v in ts.VARIANTS))
    r.add_argument("--members", type=int, default=4)
    r.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    r.add_argument("--strain", type=float, default=20.0)
    r.add_argument("--nice", type=int, default=19)
    p = sub.add_parser("report")
    p.add_argument("--out", required=True)
    p.add_argument("--window", default="5,20")
    p.add_argument("--bin", type=float, default=1.0)
    p.add_argument("--record", action="store_true")
    s = sub.add_parser("status")
    s.add_argument("--out", required=True)
    c = sub.add_parser("cost")
    c.add_argument("--out", required=True)
    c.add_argument("--variants", default=",".join(v.name for v in ts.VARIANTS))
    c.add_argument("--steps", type=int, default=300)
    c.add_argument("--rounds", type=int, default=2)
    b = sub.add_parser("bookkeeping")
    b.add_argument("--out", required=True)
    b.add_argument("--variant", default="ref")
    b.add_argument("--window", default="5,20")
    b.add_argument("--width", type=float, default=1.0)
    b.add_argument("--record", action="store_true",
                   help="add the result to benchmarks/results/truth_bookkeeping.{md,json}")
    a = ap.parse_args(argv)
    return {"run": cmd_run, "report": cmd_report, "status": cmd_status, "cost": cmd_cost,
            "bookkeeping": cmd_bookkeeping}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
