"""The FCM's own hindered-settling function f(phi) = U_settle(phi) / U_0 in the truth's walled channel, from static mobility solves.

    python benchmarks/bench_fcm_hindrance.py [--phis 0.05,0.1,0.2,0.3,0.4,0.5] [--seeds 16]
        [--lubrication-seeds 4] [--no-lubrication] [--monopoles] [--starts random,hs] [--mc-sweeps 1000]
        [--box 10,40,10] [--band 10,30] [--grid 0.3333333333] [--tol 1e-2] [--threads 1]
        [--truth benchmarks/results/truth_study/dt8e-3 --truth-from 10 --truth-every 1]
        [--box-check 15 --box-check-phis 0.1,0.4 --box-check-seeds 6]

The balance model's Eq. 11 takes the migration flux as j = 2 a^2 f(phi) / (9 mu) d sigma22/dy with the
hindered-settling function f = (1 - phi)^alpha, alpha = 5 (continuum/closures.py ALPHA). This study measures
the f of the FCM itself, with no time stepping: for each phi and random non-overlapping configuration
(particles.motion.initial.random_start, walls at y = 0 and H_y, seeds 0, 1, ...), one mobility solve with the
same force F = (0, 0, -1) on every sphere (radius a = 1, mu = 1, torque-free) and a uniform body force on the
fluid that balances it, body_force = -N F_z / (L_x H_y L_z) along z (particles.fcm.stokes: the body force is a
force density added to the fluid's with the particles' forces' sign, so F and the body force sum to zero).

The suspension velocity is the solve's fluid field (``solve(..., fluid=True)``) outside the spheres and each
sphere's rigid motion inside (rigid_field). The force is applied along z (the periodic flow direction, as
first asked) and, for the stresslet and lubrication variants, along y (wall-normal: the direction of the
migration flux; the walls' pressure balances it, and the plane-mean v is zero by continuity). Spheres whose
centres lie in the bulk band y0 <= y <= y1 (default 10-30 of H_y = 40) are measured:

- U = -mean_i (w_i - ubar_i) (the local frame), with ubar(y) the plane mean of the suspension velocity and
  ubar_i its average over sphere i's volume. Along z the plane means are the y-dependent mean flow of the
  periodic box (driven by the wall layers and by the configuration's density fluctuations in y; tens of times
  the settling velocity in a 10 a x 10 a box); the local frame removes it at each sphere (two far-apart spheres:
  f = 1 within 0.3 %; an added pressure-driven flow of 4.6 settling velocities changes U by 1 %).
- the band frame (f_band, the first definition): U = -(U_p - U_mix), U_p the spheres' mean w, U_mix the band's
  mean suspension velocity (= phi_band U_p + (1 - phi_band) U_f, U_f the mean over the fluid nodes). The mean
  flow's variation across the band makes it noisy (seed standard deviation about 4 times the local frame's)
  and biased: two far-apart spheres give f_band = 0.75-0.8 instead of 1.

Normalisations: f_S = U / (F / (6 pi mu a)), against the unbounded Stokes velocity, and f = U / U_0, U_0 the same
U of one sphere at the box's centre (y = H_y / 2). f(N = 1) = 1 by construction and the single sphere's
periodic-image correction (U_0 / U_Stokes = 0.62 along z, 0.71 along y in the 10 a x 10 a box) cancels to first
order as phi -> 0; at high phi the suspension's own box correction is screened, f_S is box-independent
(--box-check) and f overestimates. f_S is the result at phi >= 0.3. Per phi: mean and standard error over
the seeds, phi_band (the solid fraction of the band's grid nodes; above phi by the particle-free wall layers),
(1 - phi_band)^5, (1 - phi_band)^alpha_fit (alpha_fit by least squares on log f_S over the phis, through
f(0) = 1), f_S / (1 - phi_band)^5 and the local exponent log f_S / log(1 - phi_band).

Variants: stresslets without lubrication (the project's truth), with lubrication (``Mobility(...,
lubrication=True)``, the first --lubrication-seeds configurations) and, with --monopoles, monopoles alone
(stresslets=False). Configurations (--starts): ``random``, the random start as it is (its overlap removal leaves
many pairs at the contact distance 2.01 a: about 5 times the uniform number of neighbours within 2.2 a), and
``hs``, the same followed by --mc-sweeps hard-sphere Monte Carlo sweeps (contact 2.01 a, walls 1.005 a): the
equilibrium hard-sphere structure that Batchelor's dilute limit and Richardson-Zaki's fits refer to. The pair
structure matters: f is a property of the microstructure as well as of the hydrodynamics. --truth DIR adds the
frames of a `suspflow ensemble` (member_*/trajectory.h5, strains >= --truth-from): the truth's own sheared
microstructure. --box-check L repeats the stresslet variant of the first start with L_x = L_z = L.

A phi whose random start fails (overlap removal does not converge) ends the list; the table says so.

Writes fcm_hindrance.md and .json (harness.record: the table's numbers as values; no speed ratio, the
hindrance is the result) into out/benchmarks/, or benchmarks/results/ with --record.
"""

from __future__ import annotations

import math
import platform
import sys
import time
from pathlib import Path

import numba
import numpy as np

from harness import command, parser, record  # noqa: E402  (benchmarks/harness.py)
from machine import results_dir  # noqa: E402  (benchmarks/machine.py)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RESULTS = results_dir()
#: a smoke run of well under a minute: a small channel, two phis, one seed per variant
SMALLEST = ["--phis", "0.1,0.3", "--seeds", "1", "--lubrication-seeds", "1", "--monopoles", "--box", "6,12,6",
            "--band", "3,9", "--mc-sweeps", "50", "--box-check", "8", "--box-check-phis", "0.3", "--box-check-seeds",
            "1", "--truth", "benchmarks/results/truth_study/dt8e-3", "--truth-from", "20"]
PHIS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5)
F_Z = -1.0
VARIANTS = ("stresslets", "lubrication", "monopoles")
LABELS = {"stresslets": "stresslets, no lubrication (the truth)", "lubrication": "stresslets + lubrication",
          "monopoles": "monopoles only (no stresslets, no lubrication)"}


# ----------------------------------------------------------------------------- the measurement

def channel_box(lengths):
    """The walled channel L_x x H_y x L_z (walls at y = 0 and H_y)."""
    from particles import Box

    return Box.from_lengths(lengths, walls=True)


def mobility(box, n, grid=1.0 / 3.0, tol=1e-2, stresslets=True, lubrication=False, threads=1):
    """particles.Mobility of n unit spheres in ``box`` (FFTW_ESTIMATE plans: the same in every process)."""
    from particles import Mobility

    return Mobility(box, np.ones(n), grid_spacing=grid, stresslets=stresslets, tol=tol, lubrication=lubrication,
                    threads=threads, planner="FFTW_ESTIMATE")


#: hard-sphere Monte Carlo sweeps after the random start (start "hs"), and the largest trial displacement
MC_SWEEPS = 1000
MC_STEP = 0.3
MC_CHUNK = 50
MC_ACCEPT = 0.35
#: the contact distance of the random start (particles.motion.contact R_REF_FACTOR: 2.01 a) and its wall distance
CONTACT = 2.01
WALL_GAP = 1.005
STARTS = ("random", "hs")
START_LABELS = {"random": "random start (overlap removal: many pairs left at r = 2.01 a)",
                "hs": f"hard-sphere equilibrium ({MC_SWEEPS} Monte Carlo sweeps after the random start)",
                "truth": "the truth's sheared frames"}


@numba.njit(cache=True)
def _mc_sweeps(pos, lengths, walls, contact, wall_gap, sweeps, step, seed):
    """Metropolis hard-sphere moves (every trial displacement uniform in [-step, step]^3, rejected on an
    overlap closer than ``contact`` (minimum image in x, z; and y without walls) or a centre closer than
    ``wall_gap`` to a wall); returns the acceptance rate. O(N^2) per sweep."""
    np.random.seed(seed)
    n = pos.shape[0]
    c2 = contact * contact
    accepted = 0
    for _ in range(sweeps):
        for _k in range(n):
            i = np.random.randint(n)
            trial = np.empty(3)
            for d in range(3):
                trial[d] = pos[i, d] + step * (2.0 * np.random.random() - 1.0)
            if walls:
                if trial[1] < wall_gap or trial[1] > lengths[1] - wall_gap:
                    continue
            else:
                trial[1] -= lengths[1] * np.floor(trial[1] / lengths[1])
            trial[0] -= lengths[0] * np.floor(trial[0] / lengths[0])
            trial[2] -= lengths[2] * np.floor(trial[2] / lengths[2])
            ok = True
            for j in range(n):
                if j == i:
                    continue
                r2 = 0.0
                for d in range(3):
                    dd = trial[d] - pos[j, d]
                    if d != 1 or not walls:
                        dd -= lengths[d] * np.rint(dd / lengths[d])
                    r2 += dd * dd
                if r2 < c2:
                    ok = False
                    break
            if ok:
                for d in range(3):
                    pos[i, d] = trial[d]
                accepted += 1
    return accepted / max(sweeps * n, 1)


def hard_sphere_equilibrium(pos, lengths, walls=True, sweeps=MC_SWEEPS, seed=0, step=MC_STEP):
    """Positions after ``sweeps`` hard-sphere Monte Carlo sweeps from ``pos`` (a copy; contact CONTACT, walls
    WALL_GAP as the random start's), in chunks of MC_CHUNK sweeps with the trial step adapted towards
    MC_ACCEPT acceptance; and the overall acceptance rate."""
    p = np.array(pos, dtype=np.float64, copy=True)
    edges = np.asarray(lengths, dtype=np.float64)
    done, acc_sum = 0, 0.0
    while done < sweeps:
        k = min(MC_CHUNK, sweeps - done)
        acc = _mc_sweeps(p, edges, bool(walls), CONTACT, WALL_GAP, int(k), float(step), int(seed) * 1000003 + done)
        acc_sum += acc * k
        done += k
        step = float(np.clip(step * np.clip(acc / MC_ACCEPT, 0.5, 1.5), 0.005, 0.5))
    return p, acc_sum / max(sweeps, 1)


def configuration(phi, lengths, seed, start="random", sweeps=MC_SWEEPS):
    """(composition, positions) of a non-overlapping start at phi in the walled channel: the random start
    (particles.motion.initial.random_start) or, ``start="hs"``, that followed by hard-sphere Monte Carlo.
    Raises RuntimeError when the overlap removal does not converge or leaves an overlap."""
    from particles.motion.initial import composition, minimum_gaps, random_start

    lx, hy, lz = (float(v) for v in lengths)
    edges = np.array([lx, hy, lz])
    comp = composition(lx, hy, lz, phi)
    if comp.n == 0:
        raise RuntimeError(f"phi = {phi:g}: no sphere fits the box's count")
    pos = random_start(comp, edges, True, seed)
    if start == "hs":
        pos = hard_sphere_equilibrium(pos, edges, True, sweeps, seed)[0]
    elif start != "random":
        raise ValueError(f"start {start!r}; allowed: {', '.join(STARTS)}")
    pair, wall = minimum_gaps(pos, comp.radii, edges, True)
    if pair < 1.0 or wall < 1.0:
        raise RuntimeError(f"phi = {phi:g}: overlaps left (min r/2a {pair:.4f}, min wall gap/a {wall:.4f})")
    return comp, pos


def near_neighbours(pos, box, reach=2.2):
    """Mean number of other centres within ``reach`` of a centre (minimum image in x, z): the contact peak of
    the pair distribution (uniform pairs at phi: 8 phi (reach^3 - CONTACT^3) / 8 = phi (reach^3 - 2.01^3))."""
    d = box.minimum_image(pos[:, None, :] - pos[None, :, :])
    r2 = np.einsum("ijk,ijk->ij", d, d)
    np.fill_diagonal(r2, np.inf)
    return float((r2 < reach * reach).sum() / pos.shape[0])


def truth_frames(ensemble, strain_from=10.0, every=1):
    """[(member, strain, positions)] of the ensemble's member trajectories (member_*/trajectory.h5), the frames
    at strains >= strain_from, every ``every``-th; and the box edges."""
    import h5py

    out, edges = [], None
    for traj in sorted(Path(ensemble).glob("member_*/trajectory.h5")):
        with h5py.File(traj, "r") as f:
            strain = f["observables/strain/value"][:]
            pos = f["particles/all/position/value"]
            edges = f["particles/all/box/edges/value"][0]
            keep = np.nonzero(strain >= strain_from - 1e-6)[0][::max(int(every), 1)]
            out += [(traj.parent.name, float(strain[k]), np.array(pos[k], dtype=np.float64)) for k in keep]
    return out, edges


def balancing_body_force(forces, box):
    """The uniform fluid force density that balances the particles' forces: -sum(F) / V (3,)."""
    return -np.asarray(forces, dtype=np.float64).reshape(-1, 3).sum(axis=0) / box.volume


def rigid_field(fluid, positions, velocities, rotations, radii, box):
    """The suspension's velocity on the fluid grid (3, nx, ny, nz): the FCM field outside the spheres, each
    sphere's rigid motion U + W x (node - centre) (minimum image in x and z) on the nodes within it; and the
    (nx, ny, nz) labels of the nodes (the sphere's index, -1 outside)."""
    x, y, z = fluid.x, fluid.y, fluid.z
    u = np.array(fluid.u, dtype=np.float64, copy=True)
    label = -np.ones((x.size, y.size, z.size), dtype=np.int64)
    dx, dz = x[1] - x[0], z[1] - z[0]
    rot = np.zeros_like(velocities) if rotations is None else rotations
    for i, (p, a) in enumerate(zip(box.wrap(positions), np.asarray(radii, dtype=np.float64))):
        # nearby nodes only: their offsets folded to the minimum image
        ix = np.arange(int(math.floor((p[0] - a) / dx)) - 1, int(math.ceil((p[0] + a) / dx)) + 2) % x.size
        iz = np.arange(int(math.floor((p[2] - a) / dz)) - 1, int(math.ceil((p[2] + a) / dz)) + 2) % z.size
        jy = np.nonzero(np.abs(y - p[1]) <= a)[0]
        ddx = x[ix] - p[0]
        ddx -= box.L_x * np.rint(ddx / box.L_x)
        ddz = z[iz] - p[2]
        ddz -= box.L_z * np.rint(ddz / box.L_z)
        ddy = y[jy] - p[1]
        rx, ry, rz = np.broadcast_arrays(ddx[:, None, None], ddy[None, :, None], ddz[None, None, :])
        inside = rx ** 2 + ry ** 2 + rz ** 2 <= a * a
        block = np.ix_(ix, jy, iz)
        sub = label[block]
        sub[inside] = i
        label[block] = sub
        w = rot[i]
        rigid = (velocities[i, 0] + w[1] * rz - w[2] * ry, velocities[i, 1] + w[2] * rx - w[0] * rz,
                 velocities[i, 2] + w[0] * ry - w[1] * rx)
        for c in range(3):
            sub = u[c][block]
            sub[inside] = rigid[c][inside]
            u[c][block] = sub
    return u, label


def sphere_average(profile, y, centres, a=1.0):
    """The average of a profile(y) over each sphere's volume: weights pi (a^2 - (y - y_i)^2) on the nodes y."""
    w = np.clip(a * a - (y[None, :] - np.asarray(centres, dtype=np.float64)[:, None]) ** 2, 0.0, None)
    return (w * profile[None, :]).sum(axis=1) / w.sum(axis=1)


def settling(mob, box, positions, band, force=F_Z, extra_body=0.0, axis=2):
    """One static solve of the settling problem: every sphere the force ``force`` along ``axis`` (2: z, the
    periodic flow direction; 1: y, wall-normal, the migration direction), the fluid the balancing body force
    (plus ``extra_body`` along z: a pressure-driven flow on top, for checks; along y the walls' pressure
    balances any body force and the plane-mean v is zero by continuity). Returns (dict), for the spheres whose
    centres lie in the band (y0, y1), of the velocity component along ``axis``:

    - U_p: their mean w; U_mix: the band's mean of the suspension velocity (rigid inside the spheres,
      rigid_field), = phi_band <U_p> + (1 - phi_band) U_f; U_mix_formula: the same with <U_p> = U_p;
      U_grid: the band's plain mean of the FCM field; phi_band: the solid fraction of the band's nodes;
    - U_settle = -(U_p - U_mix) (the band frame);
    - U_local = -mean(w_i - ubar_i), ubar_i the plane-mean suspension velocity ubar(y) averaged over sphere
      i's volume (the local frame: the y-dependent mean flow removed at each sphere); U_local_grid: the same
      with the plane means of the FCM field itself (not rigid inside the spheres);
    - body force, total force (z), the walls' force on the fluid (z), seconds.
    """
    n = positions.shape[0]
    forces = np.zeros((n, 3))
    forces[:, axis] = force
    body = balancing_body_force(forces, box)
    t = time.perf_counter()
    res = mob.solve(positions, forces, body_force=body + np.array([0.0, 0.0, extra_body]), fluid=True)
    secs = time.perf_counter() - t
    y0, y1 = band
    fl = res.fluid
    w = res.velocities[:, axis]
    yp = box.wrap(positions)[:, 1]
    inband = (yp >= y0) & (yp <= y1)
    if not inband.any():
        raise ValueError(f"no sphere centre in the band y {y0:g}-{y1:g}")
    u, label = rigid_field(fl, positions, res.velocities, res.rotations, mob.radii, box)
    jy = (fl.y >= y0 - 1e-12) & (fl.y <= y1 + 1e-12)
    solid = label[:, jy, :] >= 0
    phi_band = float(solid.mean())
    u_p = float(w[inband].mean())
    u_f = float(fl.u[axis][:, jy, :][~solid].mean())
    u_mix = float(u[axis][:, jy, :].mean())
    ubar = u[axis].mean(axis=(0, 2))
    local = sphere_average(ubar, fl.y, yp[inband], float(mob.radii.max()))
    local_grid = sphere_average(fl.u[axis].mean(axis=(0, 2)), fl.y, yp[inband], float(mob.radii.max()))
    return dict(U_p=u_p, U_f=u_f, U_mix=u_mix, U_mix_formula=phi_band * u_p + (1.0 - phi_band) * u_f,
                U_grid=float(fl.u[axis][:, jy, :].mean()), phi_band=phi_band, n_band=int(inband.sum()),
                U_settle=-(u_p - u_mix), U_local=-float(np.mean(w[inband] - local)),
                U_local_grid=-float(np.mean(w[inband] - local_grid)), body_force=float(body[axis]),
                total_force=float(body[axis] * box.volume + forces[:, axis].sum()),
                wall_force=float(res.force_on_fluid[axis]),
                seconds=secs)


def single_sphere(box, band, grid=1.0 / 3.0, tol=1e-2, stresslets=True, lubrication=False, threads=1, axis=2):
    """settling() of one sphere at the centre of the box (y = H_y / 2): the reference U_0."""
    mob = mobility(box, 1, grid, tol, stresslets, lubrication, threads)
    pos = np.array([[0.5 * box.L_x, 0.5 * box.H_y, 0.5 * box.L_z]])
    return settling(mob, box, pos, band, axis=axis)


def measure(phi, seeds, box, band, ref, grid=1.0 / 3.0, tol=1e-2, stresslets=True, lubrication=False, threads=1,
            configs=None, start="random", axis=2):
    """settling() of seeds 0 .. seeds-1 at phi (configuration(..., start)), each with f = U_local / U_0 (local
    frame), f_grid = U_local_grid / U_0 and f_band = U_settle / U_0 (band frame) added, U_0 the frame's value of
    the single sphere ``ref`` (single_sphere), and the configuration's near_neighbours; ``configs``:
    {seed: positions} made before (filled in)."""
    configs = {} if configs is None else configs
    for s in range(seeds):
        if s not in configs:
            configs[s] = configuration(phi, box.lengths, s, start)[1]
    return measure_configs([configs[s] for s in range(seeds)], box, band, ref, grid, tol, stresslets, lubrication,
                           threads, axis)


def measure_configs(configs, box, band, ref, grid=1.0 / 3.0, tol=1e-2, stresslets=True, lubrication=False, threads=1,
                    axis=2):
    """measure() of a list of configurations (positions (N, 3), the same N)."""
    runs, mob = [], None
    for k, pos in enumerate(configs):
        if mob is None:
            mob = mobility(box, pos.shape[0], grid, tol, stresslets, lubrication, threads)
        r = settling(mob, box, pos, band, axis=axis)
        r.update(f=r["U_local"] / ref["U_local"], f_grid=r["U_local_grid"] / ref["U_local_grid"],
                 f_band=r["U_settle"] / ref["U_settle"], seed=k, near=near_neighbours(pos, box))
        runs.append(r)
    return runs


def summary(runs, u_stokes):
    """Mean and standard error over the seeds of f, f_grid, f_band and f_Stokes (U_local over F / (6 pi mu a)),
    means of the rest."""
    def ms(key, scale=1.0):
        v = np.array([r[key] for r in runs], dtype=np.float64) / scale
        return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else float("nan")

    out = dict(seeds=len(runs), seconds=float(sum(r["seconds"] for r in runs)))
    for key, src, scale in (("f", "f", 1.0), ("f_grid", "f_grid", 1.0), ("f_band", "f_band", 1.0),
                            ("f_stokes", "U_local", u_stokes)):
        out[key], out[key + "_se"] = ms(src, scale)
    for key in ("phi_band", "n_band", "near", "U_p", "U_mix", "U_grid", "U_local", "U_settle", "wall_force"):
        out[key] = ms(key)[0]
    out["mix_over_local"] = float(max(abs(r["U_mix"] / r["U_local"]) for r in runs))
    return out


def fit_alpha(phis, f):
    """alpha of f = (1 - phi)^alpha by least squares on log f (through f(0) = 1); NaN without a point."""
    x = np.log1p(-np.asarray(phis, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        y = np.log(np.asarray(f, dtype=np.float64))
    ok = np.isfinite(y) & (x < 0)
    if not ok.any():
        return float("nan")
    return float(np.sum(x[ok] * y[ok]) / np.sum(x[ok] ** 2))


def local_alpha(phi, f):
    """log f / log(1 - phi): the exponent of (1 - phi)^alpha through this one point."""
    return math.log(f) / math.log(1.0 - phi) if f > 0 and 0 < phi < 1 else float("nan")


# ----------------------------------------------------------------------------- the study

def _floats(ap, flag, text, count=None, lo=None, hi=None, what="numbers"):
    try:
        v = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        v = []
    if not v or (count is not None and len(v) != count) or not all(np.isfinite(v)) or \
            (lo is not None and min(v) <= lo) or (hi is not None and max(v) >= hi):
        ap.error(f"{flag} {text}: allowed: {what}")
    return v


def pm(m, se):
    return f"{m:.4f} +- {se:.4f}" if np.isfinite(se) else f"{m:.4f}"


AXES = {"z": 2, "y": 1}
#: the variants also measured with the force along y (the migration direction)
Y_VARIANTS = ("stresslets", "lubrication")
KW = {"stresslets": dict(stresslets=True, lubrication=False), "lubrication": dict(stresslets=True, lubrication=True),
      "monopoles": dict(stresslets=False, lubrication=False)}


def _args(ap, argv):
    """The parsed flags, checked (one-line ap.error naming the flag and what is allowed)."""
    args = ap.parse_args(argv)
    args.phi_list = _floats(ap, "--phis", args.phis, lo=0.0, hi=0.64,
                            what="comma-separated volume fractions in (0, 0.64)")
    if sorted(args.phi_list) != args.phi_list or len(set(args.phi_list)) != len(args.phi_list):
        ap.error(f"--phis {args.phis}: allowed: increasing volume fractions in (0, 0.64), each once")
    args.lengths = _floats(ap, "--box", args.box, count=3, lo=0.0, what="L_x,H_y,L_z, three positive lengths")
    if min(args.lengths) < 4.0:
        ap.error(f"--box {args.box}: allowed: every length at least 4 a (two diameters)")
    band = args.band_range = _floats(ap, "--band", args.band, count=2, what="y0,y1 with 0 <= y0 < y1 <= H_y")
    if not 0.0 <= band[0] < band[1] <= args.lengths[1] or not band[0] <= 0.5 * args.lengths[1] <= band[1]:
        ap.error(f"--band {args.band}: allowed: y0,y1 with 0 <= y0 < y1 <= H_y = {args.lengths[1]:g} and the "
                 "centreplane (the single sphere) in the band")
    args.start_list = [t.strip() for t in args.starts.split(",") if t.strip()]
    bad = [t for t in args.start_list if t not in STARTS]
    if not args.start_list or bad or len(set(args.start_list)) != len(args.start_list):
        ap.error(f"--starts {args.starts}: allowed: comma-separated, each once, from {', '.join(STARTS)}")
    for flag, n in (("--seeds", args.seeds), ("--lubrication-seeds", args.lubrication_seeds),
                    ("--box-check-seeds", args.box_check_seeds), ("--truth-every", args.truth_every)):
        if n < 1:
            ap.error(f"{flag} {n}: allowed: at least 1")
    if args.mc_sweeps < 0:
        ap.error(f"--mc-sweeps {args.mc_sweeps}: allowed: 0 or more")
    if not 0.0 < args.grid <= 0.5:
        ap.error(f"--grid {args.grid:g}: allowed: a spacing in (0, 0.5] a")
    if not 0.0 < args.tol < 1.0:
        ap.error(f"--tol {args.tol:g}: allowed: a tolerance in (0, 1)")
    if args.threads < 1:
        ap.error(f"--threads {args.threads}: allowed: at least 1")
    if args.box_check and not 4.0 <= args.box_check <= 40.0:
        ap.error(f"--box-check {args.box_check:g}: allowed: 0 (none) or a length in [4, 40] a")
    args.check_phis = _floats(ap, "--box-check-phis", args.box_check_phis, lo=0.0, hi=0.64,
                              what="comma-separated volume fractions in (0, 0.64)")
    if args.truth:
        trajs = sorted(Path(args.truth).glob("member_*/trajectory.h5"))
        if not trajs:
            ap.error(f"--truth {args.truth}: no member_*/trajectory.h5; allowed: a `suspflow ensemble` output folder")
        import h5py

        last, radii = [], set()
        for traj in trajs:
            with h5py.File(traj, "r") as f:
                last.append(float(f["observables/strain/value"][-1]))
                if "particles/all/radius" in f:
                    radii.update(np.round(np.unique(np.asarray(f["particles/all/radius"][()], float)), 12).tolist())
        if args.truth_from > max(last) + 1e-6:
            ap.error(f"--truth-from {args.truth_from:g}: no frame at or after it (the members end at strains "
                     f"{', '.join(f'{g:g}' for g in last)}); allowed: a strain up to {max(last):g}")
        if radii - {1.0}:
            ap.error(f"--truth {args.truth}: spheres of radii {', '.join(f'{r:g}' for r in sorted(radii))}; allowed: a "
                     "monodisperse truth of radius 1 (the frames are solved as such)")
    return args


def main(argv=None):
    ap = parser(__doc__)
    ap.add_argument("--phis", default=",".join(f"{p:g}" for p in PHIS), help="comma-separated volume fractions")
    ap.add_argument("--seeds", type=int, default=16, help="configurations per phi (stresslets, monopoles)")
    ap.add_argument("--lubrication-seeds", type=int, default=4, help="configurations per phi with lubrication")
    ap.add_argument("--no-lubrication", action="store_true", help="leave out the lubrication variant")
    ap.add_argument("--monopoles", action="store_true", help="add the monopoles-only variant")
    ap.add_argument("--starts", default="random,hs", help=f"configurations, from {', '.join(STARTS)}")
    ap.add_argument("--mc-sweeps", type=int, default=MC_SWEEPS, help="hard-sphere Monte Carlo sweeps (start hs)")
    ap.add_argument("--box", default="10,40,10", help="L_x,H_y,L_z in a")
    ap.add_argument("--band", default="10,30", help="y0,y1 of the bulk band")
    ap.add_argument("--grid", type=float, default=1.0 / 3.0, help="grid spacing in a")
    ap.add_argument("--tol", type=float, default=1e-2, help="stresslet CG tolerance")
    ap.add_argument("--threads", type=int, default=1, help="threads of the solver")
    ap.add_argument("--box-check", type=float, default=0.0,
                    help="also the stresslet variant with L_x = L_z = this, first start (0: no box-size check)")
    ap.add_argument("--box-check-phis", default="0.1,0.4", help="the phis of the box-size check")
    ap.add_argument("--box-check-seeds", type=int, default=6, help="configurations per phi of the box-size check")
    ap.add_argument("--truth", default="", help="a `suspflow ensemble` folder: also its members' frames")
    ap.add_argument("--truth-from", type=float, default=10.0, help="first strain of the --truth frames")
    ap.add_argument("--truth-every", type=int, default=1, help="every n-th frame of --truth")
    args = _args(ap, argv)
    argv = sys.argv[1:] if argv is None else argv
    lengths, band, phis = args.lengths, args.band_range, args.phi_list

    t_all = time.perf_counter()
    box = channel_box(lengths)
    u_stokes = -F_Z / (6.0 * math.pi)
    variants = ["stresslets"] + ([] if args.no_lubrication else ["lubrication"]) + (
        ["monopoles"] if args.monopoles else [])
    cases = [(v, "z") for v in variants] + [(v, "y") for v in variants if v in Y_VARIANTS]
    seeds = {"stresslets": args.seeds, "lubrication": args.lubrication_seeds, "monopoles": args.seeds}
    common = dict(grid=args.grid, tol=args.tol, threads=args.threads)
    refs = {}
    for v, ax in cases:
        refs[v, ax] = single_sphere(box, band, **common, **KW[v], axis=AXES[ax])
        print(f"{v} {ax}: U_0 local {refs[v, ax]['U_local']:.5g}, band {refs[v, ax]['U_settle']:.5g} "
              f"(Stokes {u_stokes:.5g})", flush=True)
    results, reached, failed = {}, {}, {}
    for start in args.start_list:
        results[start], reached[start], failed[start] = {c: {} for c in cases}, [], None
        for phi in phis:
            configs = {}
            try:
                for s in range(max(seeds[v] for v in variants)):
                    comp, configs[s] = configuration(phi, box.lengths, s, "random")
                    if start == "hs":
                        configs[s] = hard_sphere_equilibrium(configs[s], box.lengths, True, args.mc_sweeps, s)[0]
            except RuntimeError as e:
                failed[start] = f"phi = {phi:g} (seed {len(configs)}): {e}"
                print(f"{start}: stopping: {failed[start]}", flush=True)
                break
            reached[start].append(phi)
            for v, ax in cases:
                runs = measure_configs([configs[s] for s in range(seeds[v])], box, band, refs[v, ax], **common, **KW[v],
                                       axis=AXES[ax])
                r = results[start][v, ax][phi] = dict(summary(runs, u_stokes), n=int(configs[0].shape[0]), runs=runs)
                print(f"{start} {v} {ax} phi {phi:g} (band {r['phi_band']:.3f}, N {r['n']}, near {r['near']:.2f}): "
                      f"f_Stokes = {pm(r['f_stokes'], r['f_stokes_se'])}, f = {pm(r['f'], r['f_se'])}, "
                      f"f_band = {pm(r['f_band'], r['f_band_se'])} [{r['seeds']} seeds, {r['seconds']:.1f} s]", flush=True)

    truth = None
    if args.truth:
        frames, edges = truth_frames(args.truth, args.truth_from, args.truth_every)
        tbox = channel_box(edges)
        same = np.allclose(edges, lengths)
        # the band of the study's box, or the middle half of another box's channel
        tband = band if same else [0.25 * float(edges[1]), 0.75 * float(edges[1])]
        trefs = refs if same else {(v, ax): single_sphere(tbox, tband, **common, **KW[v], axis=AXES[ax])
                                   for v, ax in cases}
        truth = dict(folder=args.truth, edges=list(map(float, edges)), frames=[(m, s) for m, s, _ in frames],
                     band=tband, results={})
        sub = frames[::max(1, math.ceil(len(frames) / args.lubrication_seeds))]
        for v, ax in cases:
            pick = sub if v == "lubrication" else frames
            runs = measure_configs([q for _, _, q in pick], tbox, tband, trefs[v, ax], **common, **KW[v], axis=AXES[ax])
            r = truth["results"][v, ax] = dict(summary(runs, u_stokes), n=int(frames[0][2].shape[0]), runs=runs)
            print(f"truth {v} {ax} (band {r['phi_band']:.3f}, near {r['near']:.2f}): f_Stokes = "
                  f"{pm(r['f_stokes'], r['f_stokes_se'])}, f = {pm(r['f'], r['f_se'])} [{r['seeds']} frames]", flush=True)

    check = None
    if args.box_check:
        start = args.start_list[0]
        big = channel_box((args.box_check, lengths[1], args.box_check))
        ccases = [c for c in cases if c[0] == "stresslets"]
        check = dict(L=args.box_check, start=start, references={}, results={})
        for v, ax in ccases:
            check["references"][v, ax] = single_sphere(big, band, **common, axis=AXES[ax])
        for phi in args.check_phis:
            try:
                configs = [configuration(phi, big.lengths, s, start, args.mc_sweeps)[1]
                           for s in range(args.box_check_seeds)]
            except RuntimeError as e:
                print(f"box check: phi = {phi:g}: {e}", flush=True)
                continue
            for v, ax in ccases:
                runs = measure_configs(configs, big, band, check["references"][v, ax], **common, axis=AXES[ax])
                r = check["results"][v, ax, phi] = dict(summary(runs, u_stokes), n=int(configs[0].shape[0]), runs=runs)
                print(f"box check L {args.box_check:g} {ax} phi {phi:g}: f_Stokes = {pm(r['f_stokes'], r['f_stokes_se'])}"
                      f", f = {pm(r['f'], r['f_se'])}", flush=True)
    wall = time.perf_counter() - t_all

    fits = {}
    for start in args.start_list:
        fits[start] = {}
        for c in cases:
            pb = [results[start][c][p]["phi_band"] for p in reached[start]]
            fits[start][c] = {key: fit_alpha(pb, [results[start][c][p][key] for p in reached[start]])
                              for key in ("f_stokes", "f", "f_grid", "f_band")}
            for p in reached[start]:
                r = results[start][c][p]
                rz5 = (1.0 - r["phi_band"]) ** 5
                r.update(rz5=rz5, rz_fit=(1.0 - r["phi_band"]) ** fits[start][c]["f_stokes"], ratio=r["f_stokes"] / rz5,
                         ratio_f=r["f"] / rz5, alpha_local=local_alpha(r["phi_band"], r["f_stokes"]),
                         alpha_local_f=local_alpha(r["phi_band"], r["f"]))
    text = report(args, argv, wall, cases, refs, results, reached, failed, fits, truth, check, u_stokes)

    def keyed(d):
        return {" ".join(map(str, k)) if isinstance(k, tuple) else k: v for k, v in d.items()}
    values = dict(box=lengths, band=band, grid=args.grid, tol=args.tol, u_stokes=u_stokes, mc_sweeps=args.mc_sweeps,
                  phis=reached, failed=failed, references=keyed(refs), alpha_fit={t: keyed(f) for t, f in fits.items()},
                  wall_seconds=wall,
                  truth=None if truth is None else dict(truth, results=keyed(truth["results"])),
                  box_check=None if check is None else dict(check, references=keyed(check["references"]),
                                                            results=keyed(check["results"])),
                  results={t: {f"{v} {ax}": {f"{p:g}": results[t][v, ax][p] for p in reached[t]} for v, ax in cases}
                           for t in args.start_list})
    record("fcm_hindrance", values=values, markdown=text, results=RESULTS, argv=argv, study="fcm_hindrance")
    print(text)
    return values


def _case(c):
    return f"{c[0]} {c[1]}"


def report(args, argv, wall, cases, refs, results, reached, failed, fits, truth, check, u_stokes):
    """The study's Markdown."""
    lengths, band = args.lengths, args.band_range
    cmd = command("fcm_hindrance", argv)
    lines = ["# The FCM's hindered-settling function f(phi)", "",
             f"Command: `{cmd}`; machine: {platform.machine()} CPU, 2 cores (shared container), "
             f"{args.threads} solver thread(s); {time.strftime('%Y-%m-%d %H:%M')}; {wall:.0f} s wall.", "",
             f"Channel L_x x H_y x L_z = {lengths[0]:g} x {lengths[1]:g} x {lengths[2]:g} a (walls at y = 0, "
             f"{lengths[1]:g}), spheres a = 1, grid {args.grid:.4g} a, stresslet CG tol {args.tol:g}, mu = 1. Every "
             "sphere the same force 1, torque-free, along z (the periodic flow direction; the fluid the balancing "
             "body force N / V along z, total force zero) or along y (wall-normal: the migration direction; the "
             "walls' pressure balances it, the plane-mean v is zero by continuity). Spheres with centres in the "
             f"band y {band[0]:g}-{band[1]:g}. The suspension velocity: the FCM field outside the spheres, each "
             "sphere's rigid motion inside. Cases: variant (stresslets = the truth's FCM, no lubrication; "
             "lubrication = stresslets + lubrication; monopoles = no stresslets) and the force's direction.", "",
             "- U = -mean_i (w_i - ubar_i) (the local frame), ubar_i the plane-mean suspension velocity ubar(y) "
             "averaged over sphere i's volume: it removes the y-dependent mean flow of the periodic box along z "
             "(driven by the wall layers and by density fluctuations in y; tens of U_0 in a 10 a x 10 a box).",
             "- **f_S = U / (F / (6 pi mu a))**: against the unbounded Stokes velocity. At phi >= 0.3 it is "
             "box-independent (hydrodynamic screening: the box-size section); the result there.",
             "- f = U / U_0, U_0 the same U for one sphere at the box's centre (U_0 / U_Stokes below): f(N = 1) = 1 "
             "and the single sphere's periodic-image correction cancels to first order, right as phi -> 0 (two "
             "far-apart spheres: 1.00) but too large a correction at high phi, where the suspension's own "
             "correction is screened: f drifts down with the box (the box-size section) towards f_S.",
             "- f_grid: f with the plane means of the FCM field itself (no rigid interiors); f_band: the band frame "
             "U = -(U_p - U_mix), U_mix the band's mean suspension velocity (= phi_band U_p + (1 - phi_band) U_f), "
             "over the single sphere's (biased: two far-apart spheres 0.75-0.8).",
             "- phi_band: the solid fraction of the band's grid nodes (above phi: the particle-free wall layers). "
             "near: mean number of other centres within 2.2 a (in brackets the uniform number, "
             f"phi (2.2^3 - {CONTACT:g}^3)). RZ5 = (1 - phi_band)^5 (continuum/closures.py ALPHA); alpha_fit: least "
             "squares on log f_S over the phis, through f(0) = 1; alpha_local = log f_S / log(1 - phi_band).",
             f"- Starts: random = particles.motion.initial.random_start (its overlap removal leaves many pairs at "
             f"the contact distance {CONTACT:g} a); hs = that followed by {args.mc_sweeps} hard-sphere Monte Carlo "
             "sweeps: the equilibrium hard-sphere structure that Batchelor's and Richardson-Zaki's f refer to.", ""]
    lines += ["| start | case | U_0 / U_Stokes | alpha_fit of f_S | of f | of f_grid | of f_band |",
              "|---|---|---|---|---|---|---|"]
    for start in fits:
        for c in cases:
            a = fits[start][c]
            lines.append(f"| {start} | {_case(c)} | {refs[c]['U_local'] / u_stokes:.4f} | {a['f_stokes']:.3g} | "
                         f"{a['f']:.3g} | {a['f_grid']:.3g} | {a['f_band']:.3g} |")
    lines.append("")
    main_case = cases[0]
    for start in results:
        res = results[start]
        head = ["phi", "phi_band", "N", "near (uniform)"] + [f"f_S {_case(c)} +- se (seeds)" for c in cases]
        head += ["RZ5", f"(1 - phi_band)^alpha_fit {_case(main_case)}"]
        head2 = ["phi"] + [f"f_S / RZ5 {_case(c)}" for c in cases] + [f"alpha_local {_case(c)}" for c in cases]
        head2 += [f"f {_case(main_case)} +- se", f"f / RZ5 {_case(main_case)}", f"f_grid {_case(main_case)}",
                  f"f_band {_case(main_case)} +- se"]
        lines += [f"## {START_LABELS[start]}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for p in reached[start]:
            r = res[main_case][p]
            row = [f"{p:g}", f"{r['phi_band']:.4f}", str(r["n"]), f"{r['near']:.2f} ({p * (2.2 ** 3 - CONTACT ** 3):.2f})"]
            row += [f"{pm(res[c][p]['f_stokes'], res[c][p]['f_stokes_se'])} ({res[c][p]['seeds']})" for c in cases]
            row += [f"{r['rz5']:.4f}", f"{r['rz_fit']:.4f}"]
            lines.append("| " + " | ".join(row) + " |")
        lines += ["", "| " + " | ".join(head2) + " |", "|" + "---|" * len(head2)]
        for p in reached[start]:
            r = res[main_case][p]
            row = [f"{p:g}"] + [f"{res[c][p]['ratio']:.3g}" for c in cases] + [f"{res[c][p]['alpha_local']:.3g}" for c in cases]
            row += [pm(r["f"], r["f_se"]), f"{r['ratio_f']:.3g}", f"{r['f_grid']:.4f}", pm(r["f_band"], r["f_band_se"])]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
        if failed[start]:
            lines += [f"The {start} start failed at {failed[start]}; the table stops at phi = "
                      f"{reached[start][-1] if reached[start] else '-'}.", ""]
        elif reached[start]:
            lines += [f"The {start} start reached every phi asked (largest {reached[start][-1]:g}) without overlaps.", ""]
    if truth is not None:
        strains = sorted({s for _, s in truth["frames"]})
        lines += [f"## {START_LABELS['truth']}: {truth['folder']}", "",
                  f"{len(truth['frames'])} frames of {len({m for m, _ in truth['frames']})} members, strains "
                  f"{strains[0]:g}-{strains[-1]:g} (box {' x '.join(f'{e:g}' for e in truth['edges'])}, band y "
                  f"{truth['band'][0]:g}-{truth['band'][1]:g}); lubrication on an evenly spaced subset. The band's "
                  "phi is the sheared, migrated suspension's.", "",
                  "| case | frames | phi_band | near | f_S +- se | RZ5 | f_S / RZ5 | alpha_local | f +- se | f / RZ5 | "
                  "f_grid | f_band +- se |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for c, r in truth["results"].items():
            pb = r["phi_band"]
            rz5 = (1 - pb) ** 5
            lines.append(f"| {_case(c)} | {r['seeds']} | {pb:.4f} | {r['near']:.2f} | {pm(r['f_stokes'], r['f_stokes_se'])} | "
                         f"{rz5:.4f} | {r['f_stokes'] / rz5:.3g} | {local_alpha(pb, r['f_stokes']):.3g} | "
                         f"{pm(r['f'], r['f_se'])} | {r['f'] / rz5:.3g} | {r['f_grid']:.4f} | "
                         f"{pm(r['f_band'], r['f_band_se'])} |")
        lines.append("")
    if check is not None:
        lines += [f"## Box size: L_x = L_z = {check['L']:g} against {lengths[0]:g} x {lengths[2]:g} (stresslets, "
                  f"start {check['start']})", "",
                  "| case | phi | N | seeds | U_0 / U_Stokes | f_S +- se | f_S (this table's box) | f +- se | "
                  "f (this table's box) |", "|---|---|---|---|---|---|---|---|---|"]
        for (v, ax, phi), r in check["results"].items():
            b = results[check["start"]].get((v, ax), {}).get(phi)
            u0 = check["references"][v, ax]["U_local"] / u_stokes
            here = (pm(b["f_stokes"], b["f_stokes_se"]), pm(b["f"], b["f_se"])) if b else ("-", "-")
            lines.append(f"| {v} {ax} | {phi:g} | {r['n']} | {r['seeds']} | {u0:.4f} (here {refs[v, ax]['U_local'] / u_stokes:.4f}) | "
                         f"{pm(r['f_stokes'], r['f_stokes_se'])} | {here[0]} | {pm(r['f'], r['f_se'])} | {here[1]} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def composition_count(phi, box):
    """The sphere count of a random start at phi in ``box`` (particles.motion.initial.composition)."""
    from particles.motion.initial import composition

    return composition(box.L_x, box.H_y, box.L_z, phi).n


if __name__ == "__main__":
    main()
