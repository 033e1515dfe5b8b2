"""Throughput of the FCM dynamics at phi_B = 0.4 with walls, with and without stresslets.

    python benchmarks/bench_fcm_dynamics.py [--sizes 300 1000 3000 6875] [--compare-n 300]

For each N a channel with H_y = 20a and L_x = L_z chosen for phi_B = 0.4 (the
paper's 30a x 40a x 60a for N = 6875) starts from the random state and takes a few
steps after two warm-up steps (Numba compiled, FFTW planned). Reported: particle-
steps per second, mobility solves per step, CG iterations per solve and the cost
split per step (spreading = envelope weights + spreading, transforms = FFTs,
y-solve = the y boundary-value problems and wall correction, interpolation, CG
vector work and the rest of the solve (total minus the four phases), contacts =
neighbour list + Eq. 1 + guard). The projected wall time of
the paper's monodisperse run (600 strains, U_z = 1.28, h = 20a) is

    T = 600 (h / U_z) / dt  x  (solves per step in steady flow)  x  (seconds per solve at N = 6875),

with the steady solves-per-step factor measured on a developed dense state: a
channel of --compare-n spheres is first run for 2 strain units (IMEX), then each
contact scheme (explicit AB2 with the stiffness rule, IMEX SBDF2) continues from
that same state for 0.5 strain units; reported are solves per strain, seconds per
strain and their ratio, the Newton and CG work of the IMEX step and the closest
approaches. Writes out/benchmarks/fcm_dynamics.md.

    python benchmarks/bench_fcm_dynamics.py --lubrication 95 300 1000

measures particle-steps/s with and without the "lubrication" effect (stresslets on) from the
same start, with the GMRES plain and preconditioned, and the GMRES iterations per step; it
replaces the section "## Lubrication".

    python benchmarks/bench_fcm_dynamics.py --previous 6875

times the same steps with the FCM core of commit PREVIOUS (read with git,
benchmarks/baseline.py) and today's, alternating, and replaces the section
"## Against the previous FCM core, NUMBA_NUM_THREADS=..." of its thread count.

    python benchmarks/bench_fcm_dynamics.py --fused 300 1000 6875

times stresslet steps with the stresslet CG's warm start fused into the force solve (the default)
and unfused, alternating, with and without lubrication (N <= 1000); it replaces the section
"## Fused warm starts".

    python benchmarks/bench_fcm_dynamics.py --developed 300 1000 6875

times monopole, stresslet and lubricated stresslet steps after 200 untimed steps from the random
start (its overlaps resolved, a warm stresslet solve at few CG iterations, as in a long run), with the
paper run's projected wall time from them at N = 6875; it replaces the section "## After the start-up
transient".

    python benchmarks/bench_fcm_dynamics.py --velocity-start 300 1000 6875

times lubricated stresslet steps with the coupled solve started from the previous step's answer (the
default lubrication_velocity_start) and from M f, alternating, and at N = 300 each one's velocity error
against a reference solve at 1e-7; it replaces the section "## The coupled solve started from the
previous answer".

    python benchmarks/bench_fcm_dynamics.py --planners 95 300 1000 3000 6875 --planners-only

compares the FFTW planners of the [particles] key ``planner`` in one run
(``compare_planners``): for each N (95: the small_mono_fcm box, 10a x 10a x 10a) and
with and without stresslets, one mobility with FFTW_ESTIMATE plans (planner
"estimate", deterministic without a wisdom file) and one with FFTW_MEASURE plans
(planners "measure" and "wisdom": the same plans, measured once, or imported from the
machine's wisdom file), the two steppers stepping from the same random start, timed in
alternating rounds (best round per planner); also the planning times (ESTIMATE,
MEASURE from scratch, MEASURE from imported wisdom) and the bare FFTs of one Stokes
solve. It replaces the section "## FFTW planners" of the results file and keeps the
rest; the full benchmark keeps that section too.

Each run also writes its JSON (harness.record): fcm_dynamics.json for the full benchmark (its ratio:
explicit over IMEX seconds per strain on the developed state), fcm_dynamics_<option>.json for a
section option (--fused: fused over unfused particle-steps/s per N; --velocity-start: from the
previous answer over from M f; the others' numbers as values), all beside fcm_dynamics.md.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from harness import parser, record
from machine import machine, results_dir
from particles import Box
from particles.motion.dynamics import SimConfig, State, Stepper, default_mobility
from particles.motion.initial import composition, random_start
from particles.fcm.planning import FFTW_FLAGS, isolated_wisdom, roundoff_provenance

RESULTS = results_dir()  # out/benchmarks/, or benchmarks/results/ with --record (machine.py)
PLANNER_SECTION = "## FFTW planners"
SMALLEST = ["--fused", "300"]
RATIOS = {}  # the speed ratios a section measured (harness.record)
PHASES = {"spreading": ("weights", "spread"), "transforms": ("fft",),
          "y-solve": ("green", "wall_correction"), "interpolation": ("interpolate",)}


def geometry(n):
    if n == 6875:
        return 30.0, 40.0, 60.0
    if n == 95:                       # cases/small_mono_fcm.toml
        return 10.0, 10.0, 10.0
    ly = 20.0
    side = math.sqrt(n * 4.0 / 3.0 * math.pi / (0.4 * ly))
    return side, ly, side


def measure(n, stresslets, steps, scheme="imex", lubrication=False, mobility=default_mobility,
            preconditioner="chebyshev", warm_inner=True, develop=2, velocity_start=True, record=None):
    """``steps`` timed steps from the random start after ``develop`` untimed ones; 'stokes': the
    Stokes solves of the timed steps."""
    run = prepare(n, stresslets, scheme, lubrication, mobility, preconditioner, warm_inner, develop,
                  velocity_start, record)
    timed_steps(run, steps)
    return metrics(run)


def prepare(n, stresslets, scheme="imex", lubrication=False, mobility=default_mobility,
            preconditioner="chebyshev", warm_inner=True, develop=2, velocity_start=True, record=None):
    """A stepper at phi_B = 0.4 from the random start after ``develop`` untimed steps, its counters
    zeroed: what :func:`timed_steps` advances (in one go or in chunks alternating with others) and
    :func:`metrics` reports."""
    lx, ly, lz = geometry(n)
    eff = ("walls", "contact", "stresslets") if stresslets else ("walls", "contact")
    if lubrication:
        eff = eff + ("lubrication",)
    cfg = SimConfig(L_x=lx, H_y=ly, L_z=lz, f_D=0.0288, dt=4e-3, effects=eff, contact_scheme=scheme)
    comp = composition(lx, ly, lz, 0.4)
    pos = random_start(comp, cfg.lengths, True, seed=0)
    stepper = Stepper(cfg, comp.radii, mobility(cfg, comp.radii))
    if hasattr(stepper.mobility, "lubrication_preconditioner"):
        stepper.mobility.lubrication_preconditioner = preconditioner
        stepper.mobility.lubrication_warm_start = warm_inner
        stepper.mobility.lubrication_velocity_start = velocity_start
    stokes = [0]
    solve = stepper.mobility.solve

    def counted(*args, **kwargs):             # the Stokes solves of each mobility solve
        res = solve(*args, **kwargs)
        stokes[0] += getattr(res, "solves", 0)
        if record is not None:                # (positions, forces, velocities) of each solve
            record.append((np.array(args[0]), np.array(args[1]), np.array(res.velocities)))
        return res

    stepper.mobility.solve = counted
    state = State(positions=pos, images=np.zeros(pos.shape, np.int64))
    ev = stepper.evaluate(state.positions)
    for _ in range(develop):
        ev = stepper.advance(state, ev)
    stepper.mobility_timings.clear()
    for key in stepper.timers:
        stepper.timers[key] = 0.0
    return dict(comp=comp, stresslets=stresslets, stepper=stepper, state=state, ev=ev, stokes=stokes,
                start=(stepper.solves, stepper.cg_iterations, state.substeps, stokes[0],
                       stepper.lubrication_iterations), wall=0.0, steps=0)


def timed_steps(run, steps):
    """Advance a :func:`prepare`d run by ``steps`` timed steps."""
    stepper, state, ev = run["stepper"], run["state"], run["ev"]
    t0 = time.perf_counter()
    for _ in range(steps):
        ev = stepper.advance(state, ev)
    run["wall"] += time.perf_counter() - t0
    run["steps"] += steps
    run["ev"] = ev


def metrics(run):
    """Throughput, counts and cost split of a run's timed steps."""
    stepper, state, comp, steps, wall = run["stepper"], run["state"], run["comp"], run["steps"], run["wall"]
    solves0, cg0, sub0, stokes0, lub0 = run["start"]
    solves = stepper.solves - solves0
    split = {k: sum(stepper.mobility_timings.get(p, 0.0) for p in ps) / steps for k, ps in PHASES.items()}
    split["cg"] = stepper.mobility_timings.get("total", 0.0) / steps - sum(split.values())
    split["contacts"] = (stepper.timers["contacts"] + stepper.timers["guard"]) / steps
    for key in ("lubrication_setup", "lubrication_preconditioner"):
        split[key] = stepper.mobility_timings.get(key, 0.0) / steps
    split["fcm"] = stepper.mobility_timings.get("total", 0.0) / steps
    return dict(n=comp.n, stresslets=run["stresslets"], wall=wall, steps=steps, solves=solves,
                stokes=run["stokes"][0] - stokes0,
                rate=comp.n * steps / wall, per_solve=wall / solves,
                cg=(stepper.cg_iterations - cg0) / solves, split=split,
                grid=(stepper.mobility.grid.nx, stepper.mobility.grid.ny, stepper.mobility.grid.nz),
                substeps=state.substeps - sub0, gmres=(stepper.lubrication_iterations - lub0) / solves)


def command_line(argv, load0):
    """The results' line naming the command, when, the machine and the load average at the start."""
    threads = os.environ.get("NUMBA_NUM_THREADS", "default")
    return (f"Command: `NUMBA_NUM_THREADS={threads} python benchmarks/bench_fcm_dynamics.py {' '.join(argv)}` "
            f"({time.strftime('%Y-%m-%d %H:%M')}, {machine()}, load average {load0:.1f} at the start).")


def compare_schemes(n, develop=2.0, span=0.5):
    """Explicit AB2 vs IMEX from the same developed state (monopoles, dt = 4e-3)."""
    import dataclasses

    lx, ly, lz = geometry(n)
    cfg = SimConfig(L_x=lx, H_y=ly, L_z=lz, f_D=0.0288, dt=4e-3, effects=("walls", "contact"))
    comp = composition(lx, ly, lz, 0.4)
    mob = default_mobility(cfg, comp.radii)
    stepper = Stepper(cfg, comp.radii, mob)
    state = State(positions=random_start(comp, cfg.lengths, True, seed=0),
                  images=np.zeros((comp.n, 3), np.int64))
    ev = stepper.evaluate(state.positions)
    while state.strain < develop:
        ev = stepper.advance(state, ev)
    start = state.positions.copy()
    out = {}
    for scheme in ("explicit", "imex"):
        st = Stepper(dataclasses.replace(cfg, contact_scheme=scheme), comp.radii, mob)
        s = State(positions=start.copy(), images=np.zeros((comp.n, 3), np.int64))
        e = st.evaluate(s.positions)
        t0 = time.perf_counter()
        while s.strain < span:
            e = st.advance(s, e)
        wall = time.perf_counter() - t0
        out[scheme] = dict(steps=s.step, substeps=s.substeps, strain=s.strain, wall=wall,
                           solves_per_step=(st.solves - 1) / s.step,
                           solves_per_strain=(st.solves - 1) / s.strain, s_per_strain=wall / s.strain,
                           newton=st.newton_iterations / max(s.substeps, 1),
                           cg=st.newton_cg_iterations / max(st.newton_iterations, 1),
                           contacts=e.contacts, min_pair=st.min_pair, min_wall=st.min_wall,
                           timers={k: v / s.step for k, v in st.timers.items()})
    return comp.n, out


def compare_planners(n, stresslets, steps, rounds=9, fft_reps=5):
    """FFTW_ESTIMATE against FFTW_MEASURE plans on the same state, in alternating rounds."""
    lx, ly, lz = geometry(n)
    eff = ("walls", "contact", "stresslets") if stresslets else ("walls", "contact")
    cfg = SimConfig(L_x=lx, H_y=ly, L_z=lz, f_D=0.0288, dt=4e-3, effects=eff)
    comp = composition(lx, ly, lz, 0.4)
    pos = random_start(comp, cfg.lengths, True, seed=0)
    mobs, plan_time = {}, {}
    mobs["estimate"] = default_mobility(cfg, comp.radii, "FFTW_ESTIMATE")
    plan_time["estimate"] = mobs["estimate"].stokes.planning_time
    with isolated_wisdom(None) as w:
        mobs["measure"] = default_mobility(cfg, comp.radii, "FFTW_MEASURE")
    plan_time["measure"] = mobs["measure"].stokes.planning_time
    with isolated_wisdom(w["wisdom"]):
        reused = default_mobility(cfg, comp.radii, "FFTW_MEASURE")
    plan_time["wisdom"] = reused.stokes.planning_time
    del reused
    runs = {}
    for name, mob in mobs.items():
        stepper = Stepper(cfg, comp.radii, mob)
        state = State(positions=pos.copy(), images=np.zeros(pos.shape, np.int64))
        ev = stepper.evaluate(state.positions)
        for _ in range(2):                     # warm-up: Numba loaded, first steps taken
            ev = stepper.advance(state, ev)
        runs[name] = [stepper, state, ev]
    samples = {name: [] for name in mobs}
    fft = {name: math.inf for name in mobs}
    for r in range(rounds):
        for name in (("estimate", "measure") if r % 2 == 0 else ("measure", "estimate")):
            stepper, state, ev = runs[name]
            t0 = time.perf_counter()
            for _ in range(steps):
                ev = stepper.advance(state, ev)
            samples[name].append((time.perf_counter() - t0) / steps)
            runs[name][2] = ev
        for _ in range(fft_reps):             # bare transforms, alternating single calls
            for name in mobs:
                t0 = time.perf_counter()
                mobs[name].stokes.transforms_only()
                fft[name] = min(fft[name], time.perf_counter() - t0)
    best = {name: min(v) for name, v in samples.items()}
    paired = float(np.median(np.array(samples["estimate"]) / np.array(samples["measure"])))
    g = mobs["estimate"].grid
    return dict(n=comp.n, stresslets=stresslets, grid=(g.nx, g.nyp, g.nz), plan=plan_time, step=best,
                paired=paired, fft=fft, steps=steps, rounds=rounds,
                threads=roundoff_provenance(mobs["measure"])["threads"])


def planner_section(rows, command):
    import datetime
    import platform

    from particles.fcm.planning import _cpu_model

    t = rows[0]["threads"] if rows else {}
    lines = [PLANNER_SECTION, "",
             f"Command: `{command}` ({datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}, "
             f"{platform.node()}, {_cpu_model()}, {os.cpu_count()} cores shared with other jobs, "
             f"Numba threads {t.get('numba')}, FFTW threads {t.get('fftw')}).", "",
             "Both planners step from the same random start in one process, in alternating rounds "
             "(9 rounds; phi_B = 0.4, walls, contact, IMEX, dt = 4e-3, grid a/3); the FFTs of the two are "
             "timed alternately, best of 45 calls each. "
             "ESTIMATE = planner \"estimate\" (deterministic without a wisdom file); MEASURE = planners "
             "\"measure\" and \"wisdom\" (the same plans; \"wisdom\" measures a transform once per "
             "machine and imports it after). Plan times: ESTIMATE / MEASURE from scratch / MEASURE from "
             "imported wisdom. FFTs: the bare transforms of one Stokes solve. With other jobs on the machine the "
             "best-round step ratio is noisy; the median of the paired rounds (E and M timed one after the "
             "other) is the better estimate, the FFT ratio the steadiest.", "",
             "| N | stresslets | grid (nx x nyp x nz) | plan E / M / wisdom [s] | FFTs E / M [ms] | FFT ratio E/M "
             "| s/step E / M (best) | step ratio E/M: best, median of paired rounds |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p, f, s = r["plan"], r["fft"], r["step"]
        lines.append(f"| {r['n']} | {'yes' if r['stresslets'] else 'no'} | {'x'.join(map(str, r['grid']))} | "
                     f"{p['estimate']:.2f} / {p['measure']:.2f} / {p['wisdom']:.3f} | "
                     f"{f['estimate'] * 1e3:.2f} / {f['measure'] * 1e3:.2f} | {f['estimate'] / f['measure']:.2f} | "
                     f"{s['estimate']:.4f} / {s['measure']:.4f} | {s['estimate'] / s['measure']:.2f}, "
                     f"{r['paired']:.2f} |")
    return lines


def replace_section(text, heading, block):
    """``text`` with the section starting at ``heading`` (to the next '## ' or the end)
    replaced by ``block`` (appended if absent)."""
    lines = text.rstrip("\n").split("\n") if text else []
    if heading in lines:
        a = lines.index(heading)
        b = next((i for i in range(a + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        lines = lines[:a] + block + ([""] + lines[b:] if b < len(lines) else [])
    else:
        lines = lines + [""] + block
    return "\n".join(lines) + "\n"


def existing_section(path, heading):
    if not path.exists():
        return None
    lines = path.read_text().rstrip("\n").split("\n")
    if heading not in lines:
        return None
    a = lines.index(heading)
    b = next((i for i in range(a + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return lines[a:b]


PREVIOUS = "e40f95a"
PREVIOUS_SECTION = "## Against the previous FCM core"


def previous_heading():
    """Section heading of :func:`run_previous` for this process's NUMBA_NUM_THREADS."""
    return f"{PREVIOUS_SECTION}, NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}"


class _PreviousMobility:
    """A Mobility of the earlier commit in the Stepper (its solve has no ``rotations`` keyword:
    it always interpolates V and grad V)."""

    def __init__(self, mob):
        self.mob = mob
        self.grid = mob.grid

    def solve(self, *args, rotations=True, **kwargs):
        return self.mob.solve(*args, **kwargs)


def run_previous(sizes, argv, rounds=3, rev=PREVIOUS):
    """Cost split per step of the FCM core at ``rev`` and today's, same starts, alternating."""
    load0 = os.getloadavg()[0]
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from baseline import previous_fcm

    old = previous_fcm(rev)
    if old is None:
        return [previous_heading(), "", f"(skipped: commit {rev} not readable with git)"]

    def previous(cfg, radii):
        box = Box(cfg.L_x, cfg.H_y, cfg.L_z, walls=cfg.walls)
        return _PreviousMobility(old.Mobility(box, radii, grid_spacing=cfg.grid_spacing,
                                              stresslets="stresslets" in cfg.effects, tol=cfg.tol,
                                              planner=FFTW_FLAGS[cfg.planner]))

    lines = [previous_heading(), "", command_line(argv, load0),
             "",
             f"The same steps as the table above (random start, two warm-up steps, then timed steps) with the FCM "
             f"core of {rev} (particles/{{fcm_kernels,stokes,mobility}}.py read with git, benchmarks/baseline.py; "
             "its solve interpolates V and grad V) and with today's (the dynamics asks for rotations=False), "
             f"in alternating order, {rounds} rounds each; best round per core. Seconds per step; "
             "us/particle = (spreading + interpolation) / N.", "",
             "| N | stresslets | core | spreading | transforms | y-solve | interpolation | spreading + interpolation "
             "[us/particle] | s/solve | now / previous (s/solve) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for n in sizes:
        for st in (False, True):
            steps = 10 if n <= 1000 else 2
            best = {}
            for r in range(rounds):
                for name, factory in ((rev, previous), ("now", default_mobility))[::1 if r % 2 == 0 else -1]:
                    m = measure(n, st, steps, mobility=factory)
                    if name not in best or m["per_solve"] < best[name]["per_solve"]:
                        best[name] = m
            for name in (rev, "now"):
                m, sp = best[name], best[name]["split"]
                us = (sp["spreading"] + sp["interpolation"]) / m["n"] * 1e6
                lines.append(f"| {m['n']} | {'yes' if st else 'no'} | {name} | " +
                             " | ".join(f"{sp[k]:.4f}" for k in ("spreading", "transforms", "y-solve", "interpolation"))
                             + f" | {us:.1f} | {m['per_solve']:.3f} | "
                             f"{m['per_solve'] / best[rev]['per_solve']:.2f} |")
                print(lines[-1], flush=True)
    return lines


LUBRICATION_SECTION = "## Lubrication"


def run_lubrication(sizes, argv):
    """Particle-steps/s with and without the lubrication effect (stresslets on), same start, for
    each preconditioner of the coupled solve, with the lubricated step's cost split."""
    rows = []
    kinds = {"none": ("none", True), "multigrid": ("multigrid", True), "chebyshev": ("chebyshev", True),
             "chebyshev, cold inner CG": ("chebyshev", False)}
    for n in sizes:
        steps = 5 if n <= 1000 else 1
        a = measure(n, True, steps)
        lub = {k: measure(n, True, steps, lubrication=True, preconditioner=pc, warm_inner=warm)
               for k, (pc, warm) in kinds.items()}
        rows.append((a, lub))
        print(f"N={a['n']:5d} without {a['rate']:9.1f} " + " ".join(
            f"{k} {r['rate']:9.1f} (GMRES {r['gmres']:.1f}, setup {r['split']['lubrication_setup']:.3f} s, "
            f"preconditioner {r['split']['lubrication_preconditioner']:.3f} s, FCM {r['split']['fcm']:.3f} s "
            f"per step)" for k, r in lub.items()), flush=True)
    threads = os.environ.get("NUMBA_NUM_THREADS", "default")
    lines = [LUBRICATION_SECTION, "",
             f"Command: `NUMBA_NUM_THREADS={threads} python benchmarks/bench_fcm_dynamics.py {' '.join(argv)}`. "
             "phi_B = 0.4, walls, contact, stresslets (CG tol 1e-2), dt = 4e-3, IMEX; all from the same random "
             "start (after inflation, so many pairs are inside the lubrication range 1 a), steps timed after two "
             "warm-up steps, in one run. With lubrication (squeeze, wall normal, tangential pair and wall modes) "
             "every mobility solve is a GMRES on (I - M L) x = M f, x = (U, W), whose iterations are force-torque "
             "FCM solves (asked to the stresslet CG's tolerance), right-preconditioned by the near-field model "
             "(free draining plus FCM's own tabulated resistance of each lubricated pair and wall in the corrected "
             "modes) inverted by eight multigrid V-cycles ('multigrid') or by the Chebyshev polynomial "
             "('chebyshev', the default), or not preconditioned ('none'). The coupled solve's first stresslet CG starts "
             "from the previous step's first, and each GMRES iteration's from the same iteration's stresslets of "
             "the previous step, stopping at 0.1 x its tolerance (the default lubrication_warm_start), except in "
             "the 'cold inner CG' row (the first from the previous answer, the others from zero at the tolerance, "
             "the code before 2026-12-24). Seconds per step: 'setup' builds the "
             "lubrication operator and the preconditioner, 'precond.' applies it, 'FCM' is the mobility solves "
             f"(stresslet CGs). {time.strftime('%Y-%m-%d %H:%M')}, {machine()}.", "",
             "| N | grid | preconditioner | particle-steps/s | GMRES it/step | setup [s] | precond. [s] | FCM [s] "
             "| cost / without lubrication |",
             "|---|---|---|---|---|---|---|---|---|"]
    for a, lub in rows:
        lines.append(f"| {a['n']} | {'x'.join(map(str, a['grid']))} | (without lubrication) | {a['rate']:.1f} "
                     f"| - | - | - | {a['split']['fcm']:.3f} | 1.0 |")
        for k, r in lub.items():
            sp = r["split"]
            lines.append(f"| {a['n']} | | {k} | {r['rate']:.1f} | {r['gmres']:.1f} | {sp['lubrication_setup']:.3f} "
                         f"| {sp['lubrication_preconditioner']:.3f} | {sp['fcm']:.3f} | {a['rate'] / r['rate']:.1f} |")
    return lines


FUSED_SECTION = "## Fused warm starts"


def run_fused(sizes, argv, rounds=2):
    """Stresslet steps with the warm start fused into the force solve (FUSED_START_AGE, the default)
    against unfused (FUSED_START_AGE = 0, the code before 2026-12-24), same start, alternating."""
    load0 = os.getloadavg()[0]
    import particles.fcm.fcm_mobility as M

    default_age = M.FUSED_START_AGE
    rows = []
    for n in sizes:
        for lub in (False, True) if n <= 1000 else (False,):
            steps = (2 * default_age + 2 if n <= 1000 else default_age + 1) if not lub else 4
            best = {}
            for r in range(rounds):
                for age in (default_age, 0)[::1 if r % 2 == 0 else -1]:
                    M.FUSED_START_AGE = age
                    m = measure(n, True, steps, lubrication=lub)
                    if age not in best or m["wall"] < best[age]["wall"]:
                        best[age] = m
            M.FUSED_START_AGE = default_age
            rows.append((n, lub, steps, best))
            f, u = best[default_age], best[0]
            print(f"N={n:5d} lubrication={lub!s:5} fused {f['rate']:9.1f} unfused {u['rate']:9.1f} particle-steps/s "
                  f"ratio {f['rate'] / u['rate']:.2f}", flush=True)
            RATIOS[f"N = {f['n']}, lubrication {'yes' if lub else 'no'}: fused / unfused particle-steps/s"] = (
                f["rate"] / u["rate"])
    lines = [FUSED_SECTION, "", command_line(argv, load0),
             "",
             "phi_B = 0.4, walls, contact, stresslets (CG tol 1e-2), dt = 4e-3, IMEX, from the same random start, "
             "steps timed after two warm-up steps. 'fused': a stresslet CG started from the stresslets the "
             "previous solve returned takes the forces and the start in one Stokes solve and estimates ||e0|| "
             f"from the previous solve's A s0, recomputed after {default_age} estimates in a row "
             f"(particles.fcm.fcm_mobility.FUSED_START_AGE = {default_age}, the default); 'unfused': FUSED_START_AGE = 0, "
             "a separate Stokes solve applies the start (the code before 2026-12-24). The two alternate, "
             f"{rounds} rounds each, best round each; the Stokes solves (stokes/step) and CG iterations are those "
             "of the best round's timed steps. Random-start steps take more CG iterations than later steps (section "
             "'After the start-up transient').", "",
             "| N | lubrication | steps | start | particle-steps/s | Stokes solves/step | CG it/solve | GMRES it/step "
             "| fused / unfused |",
             "|---|---|---|---|---|---|---|---|---|"]
    for n, lub, steps, best in rows:
        for age, name in ((0, "unfused"), (default_age, "fused")):
            m = best[age]
            lines.append(f"| {m['n']} | {'yes' if lub else 'no'} | {steps} | {name} | {m['rate']:.1f} | "
                         f"{m['stokes'] / steps:.2f} | {m['cg']:.2f} | {m['gmres'] if lub else '-'} | "
                         f"{m['rate'] / best[0]['rate']:.2f} |")
    return lines


VELOCITY_START_SECTION = "## The coupled solve started from the previous answer"


def run_velocity_start(sizes, argv, rounds=2, accuracy_n=300):
    """Lubricated stresslet steps with the coupled solve started from the previous step's answer
    (lubrication_velocity_start, the default) against from M f (the code before), same random start,
    alternating; at ``accuracy_n`` also each variant's velocity error against a reference solve at
    1e-7 at the same positions."""
    load0 = os.getloadavg()[0]
    from particles import Box, Mobility

    rows, accuracy = [], {}
    for n in sizes:
        steps = 10 if n <= 1000 else 4
        best = {}
        for r in range(rounds):
            for vs in (True, False)[::1 if r % 2 == 0 else -1]:
                rec = [] if n == accuracy_n and r == 0 else None
                m = measure(n, True, steps, lubrication=True, velocity_start=vs, record=rec)
                if vs not in best or m["wall"] < best[vs]["wall"]:
                    best[vs] = m
                if rec is not None:
                    accuracy[vs] = rec
        rows.append((n, steps, best))
        print(f"N={n:5d} from the previous answer {best[True]['rate']:9.1f}, from M f {best[False]['rate']:9.1f} "
              f"particle-steps/s, ratio {best[True]['rate'] / best[False]['rate']:.2f}", flush=True)
        RATIOS[f"N = {best[True]['n']}: started from the previous answer / from M f particle-steps/s"] = (
            best[True]["rate"] / best[False]["rate"])
    errors = {}
    if accuracy:
        lx, ly, lz = geometry(accuracy_n)
        radii = np.ones(len(accuracy[True][0][0]))
        ref = Mobility(Box(lx, ly, lz, walls=True), radii, tol=1e-7, lubrication=True, lubrication_tol=1e-7,
                       lubrication_warm_start=False, lubrication_velocity_start=False)
        for vs, rec in accuracy.items():
            errors[vs] = []
            for pos, forces, v in rec[3::2]:               # the timed steps' solves
                vr = ref.solve(pos, forces, body_force=(0.0, 0.0, 0.0288), rotations=False).velocities
                errors[vs].append(float(np.abs(v - vr).max() / np.abs(vr).max()))
    lines = [VELOCITY_START_SECTION, "", command_line(argv, load0),
             "",
             "phi_B = 0.4, walls, contact, stresslets (CG tol 1e-2), lubrication (GMRES to 1e-2, Chebyshev, warm inner "
             "solves), dt = 4e-3, IMEX, numba, from the same random start, steps timed after two warm-up steps. "
             "'previous answer': each coupled solve first tries the previous step's x = (U, W) in one FCM solve with "
             "its lubrication forces and keeps it when the coupled residual is within the tolerance times ||x||, "
             "else GMRES solves for the correction (particles.fcm.mobility.LUBRICATION_START_USEFUL, the default "
             "lubrication_velocity_start); 'M f': every coupled solve from the velocities without lubrication "
             f"(the code before). The two alternate, {rounds} rounds each, best round each; Stokes solves and GMRES "
             "iterations (matrix-vector products, each one FCM solve) of the best round's timed steps.", "",
             "| N | steps | start | particle-steps/s | s/step | Stokes solves/step | GMRES it/step | previous / M f |",
             "|---|---|---|---|---|---|---|---|"]
    for n, steps, best in rows:
        for vs, name in ((False, "M f"), (True, "previous answer")):
            m = best[vs]
            lines.append(f"| {m['n']} | {steps} | {name} | {m['rate']:.1f} | {m['wall'] / steps:.4f} | "
                         f"{m['stokes'] / steps:.2f} | {m['gmres']:.2f} | {m['rate'] / best[False]['rate']:.2f} |")
    if errors:
        lines += ["", f"Accuracy at N = {accuracy_n} (first round): max |V - V_ref| / max |V_ref| of every second "
                  "timed step's velocities, V_ref from a cold coupled solve at 1e-7 (CG and GMRES) at the same "
                  "positions:", ""]
        for vs, name in ((False, "M f"), (True, "previous answer")):
            e = errors[vs]
            lines.append(f"- {name}: " + ", ".join(f"{x:.2e}" for x in e) + f" (max {max(e):.2e})")
    return lines


DEVELOPED_SECTION = "## After the start-up transient"
PAPER_STEPS = 600 * 20 / 1.28 / 4e-3     # the paper's monodisperse run: 600 strains, h / U_z = 20 / 1.28, dt = 4e-3


def run_developed(sizes, argv, develop=200, steps=50, chunks=5):
    """Monopole and stresslet steps timed after ``develop`` untimed steps from the random start, when
    the contacts of the random start are resolved and a warm stresslet CG takes few iterations; with
    the projected wall time of the paper's run at N = 6875."""
    load0 = os.getloadavg()[0]
    rows = []
    variants = ((False, False), (True, False), (True, True))
    for n in sizes:
        runs = [prepare(n, st, develop=develop, lubrication=lub) for st, lub in variants]
        for c in range(chunks):            # the three alternate, so that a change of machine speed hits all
            for k in (range(3) if c % 2 == 0 else range(2, -1, -1)):
                timed_steps(runs[k], steps // chunks)
        for (st, lub), run in zip(variants, runs):
            m = metrics(run)
            m["lubrication"] = lub
            rows.append(m)
            print(f"N={m['n']:5d} stresslets={st!s:5} lubrication={lub!s:5} {m['rate']:9.1f} particle-steps/s "
                  f"{m['wall'] / m['steps']:.4f} s/step stokes/step {m['stokes'] / m['steps']:.2f} cg/solve "
                  f"{m['cg']:.2f}", flush=True)
        del runs
    lines = [DEVELOPED_SECTION, "", command_line(argv, load0),
             "",
             f"phi_B = 0.4, walls, contact, CG tol 1e-2 warm-started (fused starts), dt = 4e-3, IMEX, numba; {steps} "
             f"steps timed (in {chunks} chunks, the three kinds of step alternating) after {develop} untimed steps "
             f"from the random start (strain about {develop * 2.3e-4:.2f}: "
             "the start's overlaps are resolved and a warm stresslet solve takes few CG iterations, as in a long run). "
             "The section 'Fused warm starts' times the steps right after the random start instead. Lubricated "
             "steps: squeeze, wall normal, tangential pair and wall modes, GMRES to 1e-2 (Chebyshev), the coupled "
             "solve started from the previous answer (lubrication_velocity_start); 'GMRES it/step' counts its "
             "matrix-vector products (0 when the previous answer was kept); 'lubrication': seconds per step "
             "building the lubrication operator (and a preconditioner when GMRES ran) and applying it.", "",
             "| N | stresslets | lubrication | particle-steps/s | s/step | Stokes solves/step | CG it/solve "
             "| GMRES it/step | spreading | transforms | y-solve | interpolation | cg | contacts | lubrication "
             "| / monopole step |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    mono = {}
    for m in rows:
        sp = m["split"]
        if not m["stresslets"]:
            mono[m["n"]] = m["wall"]
        ratio = f"{m['wall'] / mono[m['n']]:.2f}" if m["stresslets"] else ""
        lines.append(f"| {m['n']} | {'yes' if m['stresslets'] else 'no'} | {'yes' if m['lubrication'] else 'no'} | "
                     f"{m['rate']:.1f} | {m['wall'] / steps:.4f} | {m['stokes'] / steps:.2f} | {m['cg']:.2f} | "
                     f"{m['gmres']:.2f} | "
                     + " | ".join(f"{sp[key]:.4f}" for key in ("spreading", "transforms", "y-solve", "interpolation",
                                                              "cg", "contacts"))
                     + (f" | {sp['lubrication_setup'] + sp['lubrication_preconditioner']:.4f}" if m["lubrication"]
                        else " | -")
                     + f" | {ratio} |")
    paper = [m for m in rows if m["n"] == 6875]
    if paper:
        lines += ["", f"Projected wall time of the paper's monodisperse run (N = 6875, {PAPER_STEPS:.3g} steps of "
                  "dt = 4e-3) from these steps:", ""]
        for m in paper:
            t = PAPER_STEPS * m["wall"] / steps
            lines.append(f"- stresslets {'yes' if m['stresslets'] else 'no'}, lubrication "
                         f"{'yes' if m['lubrication'] else 'no'}: {m['wall'] / steps:.4f} s/step -> "
                         f"{t:.3g} s = {t / 3600:.1f} h = {t / 86400:.2f} days on this machine")
    return lines


def run_planners(sizes, argv):
    rows = []
    for n in sizes:
        for st in (False, True):
            steps = 5 if n <= 1000 else (2 if n <= 3000 else 1)
            r = compare_planners(n, st, steps)
            rows.append(r)
            print(f"N={r['n']:5d} stresslets={st!s:5} grid {r['grid']} plan {r['plan']} "
                  f"fft E/M {r['fft']['estimate'] / r['fft']['measure']:.2f} "
                  f"step E/M {r['step']['estimate']:.4f}/{r['step']['measure']:.4f} "
                  f"= {r['step']['estimate'] / r['step']['measure']:.2f} (paired median {r['paired']:.2f})",
                  flush=True)
    threads = os.environ.get("NUMBA_NUM_THREADS", "default")
    command = f"NUMBA_NUM_THREADS={threads} python benchmarks/bench_fcm_dynamics.py {' '.join(argv)}"
    return planner_section(rows, command)


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[300, 1000, 3000, 6875])
    ap.add_argument("--compare-n", type=int, default=300)
    ap.add_argument("--planners", type=int, nargs="*", default=[],
                    help="also compare the FFTW planners at these N (95: the small_mono_fcm box)")
    ap.add_argument("--planners-only", action="store_true",
                    help="only the planner comparison: replace its section of the results file")
    ap.add_argument("--lubrication", type=int, nargs="*", default=None,
                    help="only the cost of the lubrication effect at these N: replace its section")
    ap.add_argument("--previous", type=int, nargs="*", default=None,
                    help=f"only the cost split of the FCM core of {PREVIOUS} against today's at these N: "
                         "replace its section")
    ap.add_argument("--fused", type=int, nargs="*", default=None,
                    help="only fused against unfused warm starts of the stresslet CG at these N: replace its section")
    ap.add_argument("--velocity-start", type=int, nargs="*", default=None,
                    help="only lubricated steps with the coupled solve started from the previous answer against "
                         "from M f at these N: replace its section")
    ap.add_argument("--developed", type=int, nargs="*", default=None,
                    help="only steps after the start-up transient (200 untimed steps) at these N, with the paper "
                         "run's projection at N = 6875: replace its section")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    out = RESULTS / "fcm_dynamics.md"
    # the options that each measure one section and replace it in the results file
    for sizes, run, default, heading, option in (
            (args.fused, run_fused, [300, 1000], FUSED_SECTION, "fused"),
            (args.velocity_start, run_velocity_start, [300, 1000, 6875], VELOCITY_START_SECTION, "velocity_start"),
            (args.developed, run_developed, [300, 1000, 6875], DEVELOPED_SECTION, "developed"),
            (args.previous, run_previous, [6875], None, "previous"),
            (args.lubrication, run_lubrication, [95, 300], LUBRICATION_SECTION, "lubrication")):
        if sizes is not None:
            block = run(sizes or default, argv)
            text = out.read_text() if out.exists() else "# FCM dynamics throughput\n"
            record(f"fcm_dynamics_{option}", ratios=RATIOS, values={"section": block}, results=RESULTS, argv=argv,
                   markdown=replace_section(text, heading or previous_heading(), block), md=out.name,
                   study="fcm_dynamics")
            print("\n".join(block))
            return
    planners = run_planners(args.planners, argv) if args.planners else existing_section(out, PLANNER_SECTION)
    if args.planners_only:
        text = out.read_text() if out.exists() else "# FCM dynamics throughput\n"
        record("fcm_dynamics_planners", values={"section": planners or []}, results=RESULTS, argv=argv,
               markdown=replace_section(text, PLANNER_SECTION, planners or []), md=out.name, study="fcm_dynamics")
        print("\n".join(planners or []))
        return
    n_cmp, cmp = compare_schemes(args.compare_n)
    for k, v in cmp.items():
        print(k, v, flush=True)
    factor = cmp["imex"]["solves_per_step"]
    rows = []
    for n in args.sizes:
        for st in (False, True):
            steps = 10 if n <= 1000 else 2
            r = measure(n, st, steps)
            rows.append(r)
            print(f"N={r['n']:5d} stresslets={st!s:5} {r['rate']:9.1f} particle-steps/s "
                  f"{r['per_solve']:.3f} s/solve cg/solve {r['cg']:.1f}", flush=True)
    threads = os.environ.get("NUMBA_NUM_THREADS", "default")
    lines = ["# FCM dynamics throughput", "",
             f"Command: `NUMBA_NUM_THREADS={threads} python benchmarks/bench_fcm_dynamics.py "
             f"--sizes {' '.join(map(str, args.sizes))}`", "",
             "phi_B = 0.4, walls, contact on, dt = 4e-3, grid spacing a/3, CG tol 1e-2 (warm-started), IMEX contacts.",
             "Steps timed after two warm-up steps from the random start (few contacts: about 1 solve per step).",
             "Cost split in seconds per step; cg = the rest of the mobility solve (CG vector work, assembly).",
             "A warm-started stresslet solve costs one Stokes solve at 0 CG iterations (the start fused into the force "
             "solve; two every FUSED_START_AGE + 1 solves, section 'Fused warm starts').", "",
             "| N | stresslets | grid | particle-steps/s | s/solve | solves/step | CG it/solve | spreading | transforms | y-solve | interpolation | cg | contacts |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s = r["split"]
        lines.append(f"| {r['n']} | {'yes' if r['stresslets'] else 'no'} | {'x'.join(map(str, r['grid']))} | "
                     f"{r['rate']:.1f} | {r['per_solve']:.3f} | {r['solves'] / r['steps']:.2f} | {r['cg']:.1f} | "
                     + " | ".join(f"{s[k]:.4f}" for k in ("spreading", "transforms", "y-solve", "interpolation", "cg", "contacts"))
                     + " |")
    ex, im = cmp["explicit"], cmp["imex"]
    lines += ["", f"## Contact schemes on a developed state (N = {n_cmp}, H_y = 20a, monopoles, dt = 4e-3)", "",
              f"After 2 strain units from the random start, each scheme runs {im['strain']:.2f} strain units "
              "from the same positions.", "",
              "| scheme | steps | solves/step | solves/strain | s/strain | Newton it/step | CG it/Newton | contacts | min r/2abar | min d/a |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in cmp.items():
        lines.append(f"| {name} | {v['steps']} | {v['solves_per_step']:.2f} | {v['solves_per_strain']:.0f} | "
                     f"{v['s_per_strain']:.2f} | {v['newton']:.2f} | {v['cg']:.1f} | {v['contacts']} | "
                     f"{v['min_pair']:.5f} | {v['min_wall']:.5f} |")
    lines += ["", f"Ratio explicit / IMEX: {ex['solves_per_strain'] / im['solves_per_strain']:.2f} in solves per strain, "
              f"{ex['s_per_strain'] / im['s_per_strain']:.2f} in seconds per strain (same run). "
              f"IMEX Newton + guard: {im['timers']['guard']:.4f} s per step against "
              f"{im['timers']['mobility']:.4f} s of mobility solves."]
    paper = [r for r in rows if r["n"] == 6875]
    if paper:
        lines += ["", "## Projected wall time of the paper's monodisperse run", "",
                  f"600 strains x (h / U_z = 20 / 1.28) / dt = {600 * 20 / 1.28 / 4e-3:.3g} steps, "
                  f"x {factor:.2f} solves per step (IMEX on the developed state above):", ""]
        for r in paper:
            t = 600 * 20 / 1.28 / 4e-3 * factor * r["per_solve"]
            lines.append(f"- stresslets {'yes' if r['stresslets'] else 'no'}: {r['per_solve']:.2f} s/solve -> "
                         f"{t:.3g} s = {t / 86400:.0f} days on this machine")
    if planners:
        lines += [""] + planners
    old_lines = out.read_text().split("\n") if out.exists() else []
    for heading in [h for h in old_lines if h.startswith(PREVIOUS_SECTION)] + [LUBRICATION_SECTION, FUSED_SECTION,
                                                                                 DEVELOPED_SECTION]:
        kept = existing_section(out, heading)
        if kept:
            lines += [""] + kept
    RATIOS[f"N = {n_cmp}, developed state: explicit / IMEX seconds per strain"] = ex["s_per_strain"] / im["s_per_strain"]
    record("fcm_dynamics", ratios=RATIOS, values={"rows": rows, "schemes": cmp}, markdown="\n".join(lines),
           results=RESULTS, argv=argv)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
