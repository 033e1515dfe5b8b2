"""Work-precision study of the particle truth: which run settings still give the reference's profiles.

A *variant* is the base truth scene with some [channel] / [particles] keys changed (a narrower
box, a larger time step, a coarser grid, a looser stresslet CG, stresslets or lubrication off or
on). Every variant runs as a ``suspflow ensemble`` of M members (independent random starts) to
the same strain, and its profiles over a strain window are compared with the reference's:

* lateral averaging is the phasic average itself (paper Eqs. 2-3: every sphere's cross section
  over L_x L_z); the profiles are then folded about the centreplane as the paper does,
  f(d) = (f(y) + s f(H_y - y)) / 2 with d = min(y, H_y - y) and s = +1 for fields even in the
  reflection (phi, u_z, sigma11, sigma22, sigma33, sigma13, the contact pressure) and s = -1 for
  the odd ones (the wall-normal flux, sigma12, sigma23);
* the folded profile is averaged over the frames inside the window and over bins of width
  ``bin_width`` (about one radius, so that neighbouring bins are nearly independent: a sphere
  reaches one radius either side of its centre);
* member k gives one sample m_k(d) of that average; the ensemble's mean is their mean and its
  standard error s(d) = std(m_k, ddof=1) / sqrt(M);
* a variant's difference from the reference in units of the standard error is, per bin,
  t(d) = (m_v - m_r) / sqrt(s_v^2 + s_r^2) (Welch), and per field the mean of t^2 over bins,
  T.  Under the hypothesis that both ensembles sample the same profile, each t^2 is close to
  F(1, nu) with the Welch-Satterthwaite nu, so E[T] = nu / (nu - 2) (1.5 for 4 + 4 members),
  not 1; the p-value of T is taken from the same statistic drawn from Gaussian members of the
  same counts (Monte Carlo, ``null_draws``), not from a chi^2 table that would ignore how few
  members estimate each standard error.

A variant is *indistinguishable* from the reference when every field's p-value is above
0.05 / n_fields (Bonferroni at 5 % over the fields), *different* when one is below
0.001 / n_fields, and otherwise *inconclusive* (more members would decide).  Its cost is the
wall time per strain unit of one member on one thread, from the members' own run summaries
(``particle-steps/s`` over the steps they took) and the steps per strain unit h / (U_z dt).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: fields compared, with their parity under the reflection y -> H_y - y (+1 even, -1 odd)
PARITY = {"phi": 1, "u_z": 1, "sigma11": 1, "sigma22": 1, "sigma33": 1, "sigma13": 1, "pressure": 1,
          "flux": -1, "sigma12": -1, "sigma23": -1}
STUDY_FIELDS = ("phi", "u_z", "sigma11", "sigma22", "sigma33", "sigma23", "pressure", "flux")
SIGNIFICANCE = 0.05            # family-wise level for "indistinguishable"
CLEARLY = 0.001                # family-wise level for "different"


@dataclass(frozen=True)
class Variant:
    """One setting of the study: a name, the changed scene keys, and why it is in the study."""

    name: str
    changes: dict = field(default_factory=dict)      # {"particles": {...}, "channel": {...}}
    why: str = ""


#: The study at the paper's gap (h = 20a, phi_B = 0.4), against the reference ``ref``.
VARIANTS = (
    Variant("ref", {}, "reference: 10a x 10a box, dt 4e-3, grid a/3, CG tol 1e-2, stresslets"),
    Variant("no_stresslets", {"particles": {"effects": ["walls", "contact"]}},
            "monopole FCM: the spheres carry no stresslet (expected unfaithful)"),
    Variant("dt8e-3", {"particles": {"dt": 8e-3}}, "twice the time step (the guard allows 8.7e-3)"),
    Variant("dt8e-3_grid0.5", {"particles": {"dt": 8e-3, "grid_spacing": 0.5}},
            "the two indistinguishable cheapenings together: twice the step on the a/2 grid"),
    Variant("tol1e-1", {"particles": {"tol": 1e-1}}, "ten times looser stresslet CG"),
    Variant("grid0.5", {"particles": {"grid_spacing": 0.5}}, "coarser FCM grid, a/2"),
    Variant("grid0.4", {"particles": {"grid_spacing": 0.4}}, "coarser FCM grid, a/2.5"),
    Variant("lubrication", {"particles": {"effects": ["walls", "contact", "stresslets", "lubrication"]}},
            "near-field lubrication on (the paper's FCM has it)"),
    Variant("box8", {"channel": {"L_x": 8.0, "L_z": 8.0}}, "narrower periodic box, 8a x 8a"),
    Variant("box15", {"channel": {"L_x": 15.0, "L_z": 15.0}}, "wider periodic box, 15a x 15a"),
    Variant("box20", {"channel": {"L_x": 20.0, "L_z": 20.0}}, "wider periodic box, 20a x 20a"),
    Variant("paper_box", {"channel": {"L_x": 30.0, "L_z": 60.0}}, "the paper's 30a x 60a box (short span)"),
)


def variant(name):
    for v in VARIANTS:
        if v.name == name:
            return v
    raise KeyError(f"unknown variant {name!r}; allowed: {', '.join(v.name for v in VARIANTS)}")


# ---------------------------------------------------------------- scenes

def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} into a scene")


def scene_text(base, changes, header=""):
    """TOML text of scene dict ``base`` ({section: {key: value}}) with ``changes`` applied."""
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    for section, keys in base.items():
        merged = dict(keys, **changes.get(section, {}))
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in merged.items()]
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------- profiles

def fold(y, values, height, parity):
    """Fold a profile (ny, ...) about the centreplane: (wall distances d of the lower half, folded values).

    Uses continuum.conservation.mirror_operator (exact on a grid symmetric about H_y / 2, cubic
    splines otherwise); a grid that does not cover its own mirror image is refused."""
    from continuum.conservation import mirror_operator

    y = np.asarray(y, float)
    mirror = mirror_operator(y, height)
    if mirror is None:
        raise ValueError("profiles' y grid does not cover its mirror image about the centreplane (not symmetric); "
                         "allowed: a grid over the whole gap")
    even = mirror @ values
    folded = even if parity > 0 else values - even
    lower = y < height / 2
    return y[lower], folded[lower]


def binned(d, values, bin_width, half_height):
    """Mean of ``values`` (nd, ...) in bins [k w, (k + 1) w) of the wall distance d: (centres, means)."""
    nb = max(int(round(half_height / bin_width)), 1)
    edges = np.linspace(0.0, half_height, nb + 1)
    idx = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, nb - 1)
    out = np.stack([values[idx == k].mean(axis=0) for k in range(nb)])
    return 0.5 * (edges[:-1] + edges[1:]), out


def member_profile(prof, window, fields=STUDY_FIELDS, species="all", bin_width=1.0):
    """One member's window-averaged, folded and binned profiles: ({field: (nb,)}, bin centres, frames).

    ``prof`` is a continuum.profiles.Profiles with the member's frames as its gamma grid."""
    g0, g1 = window
    sel = (prof.gamma >= g0 - 1e-9) & (prof.gamma <= g1 + 1e-9)
    if not sel.any():
        raise ValueError(f"no frame of the member in the strain window [{g0:g}, {g1:g}] "
                         f"(its frames span [{prof.gamma.min():g}, {prof.gamma.max():g}])")
    height = float(prof.attrs.get("H_y", prof.y[-1] + prof.y[0]))
    out, centres = {}, None
    for name in fields:
        arr = prof.field(name, species)[:, sel].mean(axis=1)
        d, folded = fold(prof.y, arr, height, PARITY[name])
        centres, out[name] = binned(d, folded, bin_width, height / 2)
    return out, centres, int(sel.sum())


def ensemble_profile(members):
    """Mean and standard error over members of :func:`member_profile` results: {field: (mean, se, M)}."""
    names = members[0].keys()
    res = {}
    for name in names:
        stack = np.stack([m[name] for m in members])
        m = stack.shape[0]
        se = stack.std(axis=0, ddof=1) / np.sqrt(m) if m > 1 else np.full(stack.shape[1:], np.nan)
        res[name] = (stack.mean(axis=0), se, m)
    return res


def welch(mean_a, se_a, m_a, mean_b, se_b, m_b):
    """Welch t per bin and its Welch-Satterthwaite degrees of freedom."""
    var = se_a**2 + se_b**2
    t = (mean_a - mean_b) / np.sqrt(np.where(var > 0, var, np.inf))
    num = var**2
    den = se_a**4 / max(m_a - 1, 1) + se_b**4 / max(m_b - 1, 1)
    nu = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.inf)
    return t, nu


def null_pvalue(stat, nbins, m_a, m_b, draws=20000, seed=12345):
    """P(T >= stat) for T = mean over ``nbins`` independent bins of the Welch t^2 between Gaussian
    samples of m_a and m_b members with equal means (and equal variances, the case the study
    tests); a Monte Carlo of the statistic itself."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((draws, nbins, m_a))
    b = rng.standard_normal((draws, nbins, m_b))
    se_a = a.std(axis=2, ddof=1) / np.sqrt(m_a)
    se_b = b.std(axis=2, ddof=1) / np.sqrt(m_b)
    t2 = (a.mean(axis=2) - b.mean(axis=2)) ** 2 / (se_a**2 + se_b**2)
    sample = t2.mean(axis=1)
    return float((np.count_nonzero(sample >= stat) + 1) / (draws + 1))


def compare(test, ref, draws=20000):
    """Per field: T (mean Welch t^2), max |t|, the p-value of T, and the rms difference relative to
    the reference's rms standard error.  ``test`` and ``ref`` as from :func:`ensemble_profile`."""
    out = {}
    for name, (mr, sr, nr) in ref.items():
        if name not in test:
            continue
        mt, st, nt = test[name]
        t, _ = welch(mt, st, nt, mr, sr, nr)
        ok = np.isfinite(t)
        stat = float(np.mean(t[ok] ** 2)) if ok.any() else float("nan")
        p = null_pvalue(stat, int(ok.sum()), nt, nr, draws) if ok.any() and nt > 1 and nr > 1 else float("nan")
        rms_se = float(np.sqrt(np.mean(sr**2)))
        out[name] = {"T": stat, "max_abs_t": float(np.max(np.abs(t[ok]))) if ok.any() else float("nan"),
                     "p": p, "rms_diff_over_se": float(np.sqrt(np.mean((mt - mr) ** 2)) / rms_se)
                     if rms_se > 0 else float("nan"), "bins": int(ok.sum())}
    return out


def paired_null_pvalue(stat, nbins, m, draws=20000, seed=12345):
    """P(T >= stat) for T = mean over bins of the paired t^2 of m member differences with zero mean."""
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((draws, nbins, m))
    t2 = d.mean(axis=2) ** 2 / (d.var(axis=2, ddof=1) / m)
    return float((np.count_nonzero(t2.mean(axis=1) >= stat) + 1) / (draws + 1))


def compare_paired(test_members, ref_members, draws=20000):
    """Per field, the paired comparison of members of the same seeds (member k of the variant against
    member k of the reference: the same random start, so over a short span their profiles are
    correlated and the independent-ensembles test of :func:`compare` loses its null): t per bin from
    the member differences d_k, T = mean t^2 and its Monte Carlo p-value (t with m - 1 degrees of
    freedom), and the rms mean difference in units of its standard error."""
    m = min(len(test_members), len(ref_members))
    out = {}
    for name in ref_members[0]:
        d = np.stack([test_members[k][name] - ref_members[k][name] for k in range(m)])
        se = d.std(axis=0, ddof=1) / np.sqrt(m)
        ok = se > 0
        t = d.mean(axis=0)[ok] / se[ok]
        stat = float(np.mean(t**2)) if ok.any() else float("nan")
        p = paired_null_pvalue(stat, int(ok.sum()), m, draws) if ok.any() and m > 1 else float("nan")
        out[name] = {"T": stat, "max_abs_t": float(np.max(np.abs(t))) if ok.any() else float("nan"), "p": p,
                     "rms_diff_over_se": float(np.sqrt(np.mean(t**2))) if ok.any() else float("nan"),
                     "bins": int(ok.sum())}
    return out


def verdict(fields_cmp):
    """'indistinguishable', 'different' or 'inconclusive' from the per-field p-values (Bonferroni)."""
    ps = [c["p"] for c in fields_cmp.values() if math.isfinite(c["p"])]
    if not ps:
        return "no data"
    n = len(ps)
    if min(ps) < CLEARLY / n:
        return "different"
    if min(ps) > SIGNIFICANCE / n:
        return "indistinguishable"
    return "inconclusive"


# ---------------------------------------------------------------- stress bookkeeping

def running_mean(y, f, width):
    """Mean of ``f`` (ny, ...) over [y - width/2, y + width/2] at each node whose window lies inside
    the grid (nan elsewhere): the exact integral of the piecewise-linear interpolant of ``f``, so
    any grid, uniform or not, and exact for profiles linear between nodes."""
    y = np.asarray(y, float)
    f_in = np.asarray(f, float)
    f = f_in.reshape(y.size, -1)
    dy = np.diff(y)[:, None]
    cum = np.concatenate([np.zeros((1, f.shape[1])), np.cumsum(0.5 * (f[1:] + f[:-1]) * dy, axis=0)])

    def integral(x):                       # int from y_0 to x of the interpolant, x inside the grid
        k = np.clip(np.searchsorted(y, x, side="right") - 1, 0, y.size - 2)
        t = (x - y[k])[:, None]
        return cum[k] + f[k] * t + 0.5 * (f[k + 1] - f[k]) / dy[k] * t * t

    lo, hi = y - 0.5 * width, y + 0.5 * width
    inside = (lo >= y[0] - 1e-12) & (hi <= y[-1] + 1e-12)
    out = np.full(f.shape, np.nan)
    out[inside] = (integral(np.clip(hi[inside], y[0], y[-1]))
                   - integral(np.clip(lo[inside], y[0], y[-1]))) / width
    return out.reshape(f_in.shape)


def balance_deviation(y, totals, expected, sigma_w, height, width=1.0, margin=2.5):
    """The shear stress balance of an ensemble, judged outside ``margin`` (in a) from both walls.

    ``totals`` (M, ny): each member's time-averaged fluid + particle shear stress, ``expected``
    sigma_w (1 - y/h). The phasic particle stress (every sphere's cross section) and the fluid's
    stress (FCM's Gaussian envelopes) spread a sphere's stress differently over distances below a
    radius, which in the layered wall region makes sub-radius wiggles of opposite sign in the two
    parts; both sides are therefore compared as running means over ``width`` (default 1a, the
    study's bins). Returns a dict: ``max`` max |mean - expected| / sigma_w, ``where`` its y,
    ``stderr`` the members' standard error / sigma_w there, ``profile`` (mean - expected) / sigma_w,
    ``raw_max`` the same maximum without the running mean."""
    y = np.asarray(y, float)
    totals = np.atleast_2d(np.asarray(totals, float))
    m = totals.shape[0]
    dev = (totals - np.asarray(expected, float)) / sigma_w          # (M, ny)
    smooth = running_mean(y, dev.T, width).T if width > 0 else dev
    mean = smooth.mean(axis=0)
    se = smooth.std(axis=0, ddof=1) / np.sqrt(m) if m > 1 else np.full(y.size, np.nan)
    sel = (y > margin) & (y < height - margin) & np.isfinite(mean)
    if not sel.any():
        raise ValueError(f"no profile point more than {margin:g} a from both walls of a {height:g} a gap")
    k = np.flatnonzero(sel)[np.argmax(np.abs(mean[sel]))]
    raw = dev.mean(axis=0)
    return {"max": float(abs(mean[k])), "where": float(y[k]), "stderr": float(se[k]), "profile": mean,
            "raw_max": float(np.max(np.abs(raw[sel]))), "members": m, "width": width, "margin": margin}


def shear_bookkeeping(member_dirs, window, width=1.0, margin=2.5, dy=0.25):
    """:func:`balance_deviation` of an ensemble's members (their ``trajectory.h5``) over the frames
    in the strain ``window`` (particles.trajectory.stress_balance.shear_balance: the fluid's mu dU/dy solved
    again at each frame, plus the written particle stress, antisymmetric part)."""
    from particles.trajectory.h5md import read_trajectory
    from particles.trajectory.stress_balance import shear_balance

    g0, g1 = window
    totals, bal = [], None
    for d in member_dirs:
        path = Path(d) / "trajectory.h5"
        if not path.is_file():
            raise ValueError(f"{path}: missing; allowed: the folder of a member run with its trajectory")
        strain = np.asarray(read_trajectory(path)["strain"])
        frames = np.flatnonzero((strain >= g0 - 1e-9) & (strain <= g1 + 1e-9))
        if frames.size == 0:
            raise ValueError(f"{path}: no frame in the strain window [{g0:g}, {g1:g}]")
        bal = shear_balance(path, frames=frames, dy=dy)
        totals.append(bal["antisymmetric"])
    res = balance_deviation(bal["y"], totals, bal["expected"], bal["sigma_w"], 2.0 * bal["h"], width, margin)
    res.update(y=bal["y"], sigma_w=bal["sigma_w"], window=tuple(window))
    return res


# ---------------------------------------------------------------- cost

_RATE = re.compile(r"particle-steps/s: ([0-9.eE+-]+)")
_STEPS = re.compile(r"steps: (\d+) \(this run (\d+),.*strain ([0-9.eE+-]+), U_z ([0-9.eE+-]+)")
_N = re.compile(r"particles: N = (\d+)")


def member_cost(log_text):
    """(particles N, particle-steps/s, steps, strain) from a member's run summary, or None."""
    r, s, n = _RATE.search(log_text), _STEPS.search(log_text), _N.search(log_text)
    if not (r and s and n):
        return None
    return int(n.group(1)), float(r.group(1)), int(s.group(1)), float(s.group(3))


def seconds_per_strain(n, rate, steps, strain):
    """Wall seconds per strain unit of one member: N * (steps per strain) / (particle-steps/s)."""
    return n * (steps / strain) / rate if rate > 0 and strain > 0 else float("nan")
