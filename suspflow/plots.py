"""PNG figures of profiles at selected strains (the paper's Figs. 2, 4, 7, 9, 17)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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


def _scaled(profiles, name, arr):
    sw = profiles.attrs.get("sigma_w")
    if name.startswith("sigma") or name == "pressure":
        if sw:
            return arr / float(sw), f"{name} / sigma_w"
    return arr, name


def plot_profiles(profiles, fields, path, species=None, strains=5, overlays=None, title=None):
    """One panel per field: field(y) at several strains, per species.

    overlays: {field: other_field} draws other_field dashed on the same panel
    (e.g. {"sigma22": "sigma22_recovered"}), as in the paper's Fig. 17.
    """
    plt = _pyplot()
    species = species or [s for s in profiles.species if any(profiles.has(f, s) for f in fields)]
    idx = strain_indices(profiles.gamma, strains)
    ncol = len(fields)
    nrow = len(species)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for r, sp in enumerate(species):
        for c, name in enumerate(fields):
            ax = axes[r][c]
            if not profiles.has(name, sp):
                ax.set_visible(False)
                continue
            data, label = _scaled(profiles, name, profiles.field(name, sp))
            other = (overlays or {}).get(name)
            for n, k in enumerate(idx):
                color = cmap(n / max(len(idx) - 1, 1))
                ax.plot(profiles.y, data[:, k], color=color, lw=1.4, label=f"gamma = {_strain_label(profiles.gamma, k)}")
                if other and profiles.has(other, sp):
                    od, _ = _scaled(profiles, other, profiles.field(other, sp))
                    ax.plot(profiles.y, od[:, k], color=color, lw=1.2, ls="--")
            ax.set_xlabel("y / a")
            ax.set_ylabel(label)
            ax.set_title(f"{sp}: {name}" + (f" (dashed: {other})" if other else ""), fontsize=9)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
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
    return path


def plot_comparison(profiles, reference, fields, path, species=None, strains=5, labels=("file", "reference")):
    """Each field of ``profiles`` (solid) against the same field of ``reference`` (dashed), plus the error.

    Two rows per species: the fields at several strains, and their difference
    profiles - reference (interpolated to the first file's grid when the grids differ).
    """
    from continuum.recovery import GridInterpolant

    plt = _pyplot()
    species = species or [s for s in profiles.species if any(profiles.has(f, s) and reference.has(f, s)
                                                             for f in fields)]
    pairs = [(sp, f) for sp in species for f in fields if profiles.has(f, sp) and reference.has(f, sp)]
    if not pairs:
        raise ValueError("no field is present in both files")
    idx = strain_indices(profiles.gamma, strains)
    fig, axes = plt.subplots(2, len(pairs), figsize=(4.4 * len(pairs), 6.2), squeeze=False)
    cmap = plt.get_cmap("viridis")
    Y, G = np.meshgrid(profiles.y, profiles.gamma, indexing="ij")
    for c, (sp, name) in enumerate(pairs):
        a = profiles.field(name, sp)
        b = reference.field(name, sp)
        if b.shape != a.shape or not (np.allclose(reference.y, profiles.y) and np.allclose(reference.gamma, profiles.gamma)):
            b = GridInterpolant(reference.y, reference.gamma, b)(Y, G)
        da, label = _scaled(profiles, name, a)
        db, _ = _scaled(profiles, name, b)
        ax, ex = axes[0][c], axes[1][c]
        for n, k in enumerate(idx):
            color = cmap(n / max(len(idx) - 1, 1))
            ax.plot(profiles.y, da[:, k], color=color, lw=1.4, label=f"gamma = {_strain_label(profiles.gamma, k)}")
            ax.plot(profiles.y, db[:, k], color=color, lw=1.2, ls="--")
            ex.plot(profiles.y, da[:, k] - db[:, k], color=color, lw=1.2)
        rel = np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)
        ax.set_title(f"{sp}: {name} ({labels[0]} solid, {labels[1]} dashed)", fontsize=8)
        ax.set_ylabel(label)
        ex.set_title(f"difference (relative L2 {rel:.3g})", fontsize=8)
        ex.set_ylabel(f"{label} difference")
        for axx in (ax, ex):
            axx.set_xlabel("y / a")
            axx.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    return _save(plt, fig, path)


def _strain_label(gamma, k):
    """A strain as printed in a legend, with the digits that tell it from its neighbours."""
    g = float(gamma[k])
    for digits in range(0, 6):
        txt = f"{g:.{digits}f}"
        neighbours = [float(gamma[j]) for j in (k - 1, k + 1) if 0 <= j < len(gamma)]
        if all(f"{n:.{digits}f}" != txt for n in neighbours):
            return txt
    return f"{g:.6g}"


def plot_operator(model, snaps, idx, path, title="test snapshots"):
    """Learned against true sigma22 (paper Figs. 22-27): profiles at four strains, and a scatter coloured by y."""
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
            ax.plot(y, true[k, :, a] / sw, color=c, lw=1.4, label=f"gamma = {g:.4g}")
            ax.plot(y, pred[k, :, a] / sw, color=c, lw=1.2, ls="--")
        ax.set_xlabel("y / a")
        ax.set_ylabel("sigma22 / sigma_w")
        ax.set_title(f"{sp}: data solid, MOR-Physics dashed ({title})", fontsize=8)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        Y = np.broadcast_to(y, true[:, :, a].shape)
        s = sc.scatter(true[:, :, a].ravel() / sw, pred[:, :, a].ravel() / sw, c=Y.ravel(), s=4, cmap="viridis")
        lo = min(true[:, :, a].min(), pred[:, :, a].min()) / sw
        hi = max(true[:, :, a].max(), pred[:, :, a].max()) / sw
        sc.plot([lo, hi], [lo, hi], "k-", lw=0.8)
        rm = float(np.sqrt(np.mean((pred[:, :, a] - true[:, :, a]) ** 2)) / sw)
        sc.set_xlabel("sigma22 / sigma_w (data)")
        sc.set_ylabel("sigma22 / sigma_w (learned)")
        sc.set_title(f"{sp}: RMSE {rm:.4f} sigma_w, colour: y / a", fontsize=8)
        fig.colorbar(s, ax=sc)
    return _save(plt, fig, path)
