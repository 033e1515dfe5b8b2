"""PNG figures of profiles at selected strains (the paper's Figs. 2, 4, 7, 9, 17)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pick_strains(gamma, count=5):
    """Indices of ``count`` strains spread evenly over the grid."""
    idx = np.unique(np.linspace(0, len(gamma) - 1, count).round().astype(int))
    return idx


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
    idx = pick_strains(profiles.gamma, strains) if np.isscalar(strains) else np.asarray(strains)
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
                ax.plot(profiles.y, data[:, k], color=color, lw=1.4, label=f"gamma = {profiles.gamma[k]:.0f}")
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
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
