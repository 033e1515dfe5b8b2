"""PNG figures of profiles at selected strains (the paper's Figs. 2, 4, 7, 9, 17).

Every ``plot_*`` function saves its figure and returns the matplotlib Figure (closed), whose
axes tell what was drawn: one line per strain, labelled ``gamma = G`` with the strain G of the
grid column drawn, axis labels in the paper's notation with their units or scale.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from continuum.profiles import STRESS_FIELDS

#: Symbols of the profile fields (matplotlib mathtext).
SYMBOLS = {"phi": r"\phi", "flux": r"j_\perp", "u_z": r"u_z", "sigma11": r"\sigma_{11}", "sigma22": r"\sigma_{22}",
           "sigma33": r"\sigma_{33}", "sigma12": r"\sigma_{12}", "sigma13": r"\sigma_{13}",
           "sigma23": r"\sigma_{23}", "pressure": r"\Pi", "shear_rate": r"\dot\gamma"}
#: Suffixes of derived fields (continuum.profiles.EXTRA_FIELDS) and the words shown for them.
VARIANTS = {"recovered": "recovered", "reference": "reference", "smoothed": "smoothed", "predicted": "predicted",
            "exact": "exact", "stderr": "standard error"}
#: Units of the fields in simulation units (a = 1, mu = 1, t the simulation time unit); stresses are
#: shown in sigma_w = f^D h where the data record it.
UNITS = {"phi": "", "flux": "a/t", "u_z": "a/t", "shear_rate": "1/t"}

from continuum.files import atomic_path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pick_strains(gamma, count=5):
    """Indices of ``count`` strains spread evenly over the grid."""
    idx = np.unique(np.linspace(0, len(gamma) - 1, count).round().astype(int))
    return idx


def strain_indices(gamma, strains):
    """Indices of the strains to draw: ``strains`` a count (spread evenly) or a list of strain values
    (the nearest grid strain to each)."""
    if np.isscalar(strains):
        return pick_strains(gamma, int(strains))
    g = np.asarray(gamma)
    return np.unique([int(np.argmin(np.abs(g - float(v)))) for v in strains])


def strain_label(g):
    """A strain as every legend shows it: ``gamma = 20``, ``gamma = 0.5`` (format :g)."""
    return rf"$\gamma$ = {float(g):g}"


def split_name(name):
    """(quantity, variant) of a field name: ``sigma22_recovered`` -> (``sigma22``, ``recovered``)."""
    for suffix in VARIANTS:
        if name.endswith("_" + suffix) and name[: -len(suffix) - 1] in SYMBOLS:
            return name[: -len(suffix) - 1], suffix
    return name, None


def quantity_label(name, sigma_w=None):
    """(scale, label) of the quantity of field ``name``: multiply the data by scale to get what the label
    says, e.g. (1 / sigma_w, ``sigma_22 / sigma_w``), (1, ``j_perp (a/t)``), (1, ``phi``)."""
    base, _ = split_name(name)
    sym = SYMBOLS.get(base)
    if sym is None:
        return 1.0, name
    if base in STRESS_FIELDS:
        if sigma_w:
            return 1.0 / float(sigma_w), rf"${sym}/\sigma_w$"
        return 1.0, rf"${sym}$ ($\mu/t$)"
    unit = UNITS.get(base, "")
    return 1.0, rf"${sym}$" + (f" (${unit}$)" if unit else "")


def field_label(name, sigma_w=None):
    """(scale, label) of field ``name``, its variant in words: ``sigma_22 / sigma_w, recovered``."""
    scale, label = quantity_label(name, sigma_w)
    _, variant = split_name(name)
    return scale, label + (f", {VARIANTS[variant]}" if variant else "")


def same_quantity(a, b):
    """Whether fields ``a`` and ``b`` hold the same physical quantity (so one can be compared with the other)."""
    return split_name(a)[0] == split_name(b)[0]


def _sigma_w(*profiles):
    for p in profiles:
        sw = p.attrs.get("sigma_w") if p is not None else None
        if sw:
            return float(sw)
    return None


def _styles_legend(ax, solid, dashed):
    """Legend: the strains by colour, then what the solid and dashed lines are."""
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    if dashed:
        handles += [Line2D([], [], color="k", lw=1.4), Line2D([], [], color="k", lw=1.2, ls="--")]
        labels += [f"solid: {solid}", f"dashed: {dashed}"]
    ax.legend(handles, labels, fontsize=7)


def plot_profiles(profiles, fields, path, species=None, strains=5, overlays=None, title=None):
    """One panel per field and species: field(y) at several strains, one colour per strain.

    strains: a count (spread evenly over the grid) or strain values (the nearest grid strain to
    each, labelled with its own value). overlays: {field: other_field} draws other_field dashed on
    the same panel (e.g. {"phi": "phi_smoothed"}). Returns the Figure.
    """
    plt = _pyplot()
    species = species or [s for s in profiles.species if any(profiles.has(f, s) for f in fields)]
    idx = strain_indices(profiles.gamma, strains)
    sw = _sigma_w(profiles)
    ncol = len(fields)
    nrow = len(species)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
    cmap = plt.get_cmap("viridis")
    legend = None
    for r, sp in enumerate(species):
        for c, name in enumerate(fields):
            ax = axes[r][c]
            if not profiles.has(name, sp):
                ax.set_visible(False)
                continue
            scale, label = field_label(name, sw)
            other = (overlays or {}).get(name)
            other = other if other and profiles.has(other, sp) else None
            for n, k in enumerate(idx):
                color = cmap(n / max(len(idx) - 1, 1))
                ax.plot(profiles.y, profiles.field(name, sp)[:, k] * scale, color=color, lw=1.4,
                        label=strain_label(profiles.gamma[k]))
                if other:
                    ax.plot(profiles.y, profiles.field(other, sp)[:, k] * scale, color=color, lw=1.2, ls="--")
            ax.set_xlabel(r"$y/a$")
            ax.set_ylabel(quantity_label(name, sw)[1] if other else label)
            ax.set_title(f"{sp}: {name}" + (f" (solid), {other} (dashed)" if other else ""), fontsize=9)
            ax.grid(alpha=0.3)
            if legend is None:
                legend = (ax, name, other)
    if legend is not None:
        _styles_legend(*legend)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(plt, fig, path)


def _save(plt, fig, path):
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return fig


def comparison_pairs(fields):
    """[(field, reference_field)] of plain names (the same field of the reference) or pairs."""
    return [f if isinstance(f, tuple) else (f, f) for f in fields]


def plot_comparison(profiles, reference, fields, path, species=None, strains=5, labels=("file", "reference"),
                    title=None):
    """Fields of ``profiles`` (solid) against fields of ``reference`` (dashed), with the difference under each.

    fields: names (compared with the same field of the reference) or (field, reference_field) pairs,
    e.g. ("sigma22_recovered", "sigma22"); reference_field None draws the field alone. Two rows per
    species: the profiles at the strains, and profiles - reference on the first file's grid
    (the reference interpolated where the grids differ), in the field's scale (stresses in
    sigma_w). ``reference`` may be ``profiles`` itself. labels: what the solid and the dashed lines
    are (e.g. file names; None: the field names say it). Returns the Figure; ValueError when a named
    reference field is missing.
    """
    from continuum.recovery import GridInterpolant

    plt = _pyplot()
    pairs = comparison_pairs(fields)
    species = species or [s for s in profiles.species if any(profiles.has(f, s) for f, _ in pairs)]
    for sp in species:
        for f, rf in pairs:
            if rf is not None and profiles.has(f, sp) and not reference.has(rf, sp):
                raise ValueError(f"the reference has no {sp}/{rf}")
    idx = strain_indices(profiles.gamma, strains)
    sw = _sigma_w(profiles, reference)
    ncol = len(pairs)
    fig, axes = plt.subplots(2 * len(species), ncol, figsize=(4.4 * ncol, 3.1 * 2 * len(species)), squeeze=False)
    cmap = plt.get_cmap("viridis")
    same_grid = (reference.y.shape == profiles.y.shape and reference.gamma.shape == profiles.gamma.shape
                 and np.allclose(reference.y, profiles.y) and np.allclose(reference.gamma, profiles.gamma))
    Y, G = np.meshgrid(profiles.y, profiles.gamma, indexing="ij")
    drawn, compared = [], []
    for r, sp in enumerate(species):
        for c, (name, rname) in enumerate(pairs):
            ax, ex = axes[2 * r][c], axes[2 * r + 1][c]
            if not profiles.has(name, sp):
                ax.set_visible(False)
                ex.set_visible(False)
                continue
            scale, label = field_label(name, sw)
            a = profiles.field(name, sp)
            b = None
            if rname is not None:
                b = reference.field(rname, sp)
                if not same_grid:
                    b = GridInterpolant(reference.y, reference.gamma, b)(Y, G)
            for n, k in enumerate(idx):
                color = cmap(n / max(len(idx) - 1, 1))
                ax.plot(profiles.y, a[:, k] * scale, color=color, lw=1.4, label=strain_label(profiles.gamma[k]))
                if b is not None:
                    ax.plot(profiles.y, b[:, k] * scale, color=color, lw=1.2, ls="--")
                    ex.plot(profiles.y, (a[:, k] - b[:, k]) * scale, color=color, lw=1.2,
                            label=strain_label(profiles.gamma[k]))
            drawn.append(ax)
            if b is None:
                ax.set_ylabel(label)
                ax.set_title(f"{sp}: {name}" + (f" ({labels[0]})" if labels else ""), fontsize=8)
                ex.set_visible(False)
            else:
                qlabel = quantity_label(name, sw)[1]
                rel = np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)
                ax.set_ylabel(qlabel)
                ax.set_title(f"{sp}: {name} (solid) vs {rname} (dashed)", fontsize=8)
                ex.set_ylabel(f"{qlabel}: difference")
                what = f"{labels[0]} - {labels[1]}" if labels else f"{name} - {rname}"
                ex.set_title(f"{what} (relative L2 {rel:.3g})", fontsize=8)
                ex.axhline(0.0, color="k", lw=0.6)
                compared.append(ax)
            for axx in (ax, ex):
                axx.set_xlabel(r"$y/a$")
                axx.grid(alpha=0.3)
    if compared or drawn:
        _styles_legend((compared or drawn)[0], *(labels if labels and compared else (None, None)))
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(plt, fig, path)


def plot_operator(model, snaps, idx, path, title="test snapshots"):
    """Learned against true sigma22 (paper Figs. 22-27): profiles at four strains, and a scatter coloured by y.

    Returns the Figure."""
    plt = _pyplot()
    idx = np.asarray(idx, dtype=int)
    pred = model.predict_snapshots(snaps.x[idx], snaps.gamma[idx])
    true = snaps.sigma[idx]
    sw = snaps.sigma_w
    ns = len(model.species)
    order = np.argsort(snaps.gamma[idx])
    pick = order[np.unique(np.linspace(0, len(order) - 1, min(4, len(order))).round().astype(int))]
    fig, axes = plt.subplots(ns, 2, figsize=(9.5, 3.6 * ns), squeeze=False)
    cmap = plt.get_cmap("viridis")
    y = model.y
    for a, sp in enumerate(model.species):
        ax, sc = axes[a]
        for n, k in enumerate(pick):
            c = cmap(n / max(len(pick) - 1, 1))
            g = snaps.gamma[idx][k]
            ax.plot(y, true[k, :, a] / sw, color=c, lw=1.4, label=strain_label(g))
            ax.plot(y, pred[k, :, a] / sw, color=c, lw=1.2, ls="--")
        ax.set_xlabel(r"$y/a$")
        ax.set_ylabel(r"$\sigma_{22}/\sigma_w$")
        ax.set_title(f"{sp}: data solid, MOR-Physics dashed ({title})", fontsize=8)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        Y = np.broadcast_to(y, true[:, :, a].shape)
        s = sc.scatter(true[:, :, a].ravel() / sw, pred[:, :, a].ravel() / sw, c=Y.ravel(), s=4, cmap="viridis")
        lo = min(true[:, :, a].min(), pred[:, :, a].min()) / sw
        hi = max(true[:, :, a].max(), pred[:, :, a].max()) / sw
        sc.plot([lo, hi], [lo, hi], "k-", lw=0.8)
        rm = float(np.sqrt(np.mean((pred[:, :, a] - true[:, :, a]) ** 2)) / sw)
        sc.set_xlabel(r"$\sigma_{22}/\sigma_w$, data")
        sc.set_ylabel(r"$\sigma_{22}/\sigma_w$, learned")
        sc.set_title(f"{sp}: RMSE {rm:.4f} sigma_w, colour: $y/a$", fontsize=8)
        fig.colorbar(s, ax=sc)
    return _save(plt, fig, path)
