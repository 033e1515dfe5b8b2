"""Cell lists and Verlet neighbour lists with a skin, for the short-range forces.

The box has edges ``lengths = (L_x, L_y, L_z)``; each axis is either periodic
(minimum image, particles.fcm.box.min_image) or bounded (walls, coordinates in [0, L]). Particles are binned in
cells of edge >= cutoff + skin, so a build costs O(N). The list holds every pair
i < j closer than cutoff + skin; it stays valid until some particle has moved
more than skin / 2 since the build, which :meth:`NeighbourList.update` checks.

The pair array is allocated outside the hot loop with a capacity; a build that
finds more pairs than the capacity reports the count, and the list grows and
rebuilds (explicit overflow check). A build from the same reference positions
gives the same pair order, which a restart relies on for bitwise equality.
"""

from __future__ import annotations

import numba
import numpy as np

from .box import min_image  # noqa: F401  (the Box's minimum image; re-exported for the kernels)


@numba.njit(cache=True)
def _axis_neighbours(n, periodic):
    """Neighbour cells along one axis: (n, 3) indices and (n,) counts, no repeats."""
    idx = np.full((n, 3), -1, dtype=np.int64)
    cnt = np.zeros(n, dtype=np.int64)
    for c in range(n):
        if periodic and n < 3:
            for m in range(n):
                idx[c, cnt[c]] = m
                cnt[c] += 1
        else:
            for off in (-1, 0, 1):
                m = c + off
                if periodic:
                    m = m % n
                elif m < 0 or m >= n:
                    continue
                idx[c, cnt[c]] = m
                cnt[c] += 1
    return idx, cnt


@numba.njit(cache=True)
def build_pairs(pos, lengths, periodic, rc, pairs):
    """Fill ``pairs`` with all i < j within rc; return the pair count (may exceed capacity)."""
    n = pos.shape[0]
    ncell = np.empty(3, dtype=np.int64)
    for k in range(3):
        ncell[k] = max(1, int(lengths[k] / rc))
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    ix, cx = _axis_neighbours(nx, periodic[0])
    iy, cy = _axis_neighbours(ny, periodic[1])
    iz, cz = _axis_neighbours(nz, periodic[2])
    head = np.full(nx * ny * nz, -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    cell_of = np.empty((n, 3), dtype=np.int64)
    for i in range(n):
        for k in range(3):
            x = pos[i, k]
            if periodic[k]:
                x = x - lengths[k] * np.floor(x / lengths[k])
            c = int(x / lengths[k] * ncell[k])
            if c < 0:
                c = 0
            elif c >= ncell[k]:
                c = ncell[k] - 1
            cell_of[i, k] = c
    # insert in reverse so each cell's chain runs in increasing particle index
    for i in range(n - 1, -1, -1):
        lin = (cell_of[i, 0] * ny + cell_of[i, 1]) * nz + cell_of[i, 2]
        nxt[i] = head[lin]
        head[lin] = i
    cap = pairs.shape[0]
    count = 0
    rc2 = rc * rc
    d = np.empty(3)
    for i in range(n):
        ax, ay, az = cell_of[i, 0], cell_of[i, 1], cell_of[i, 2]
        for a in range(cx[ax]):
            for b in range(cy[ay]):
                for c in range(cz[az]):
                    lin = (ix[ax, a] * ny + iy[ay, b]) * nz + iz[az, c]
                    j = head[lin]
                    while j != -1:
                        if j > i:
                            r2 = min_image(pos, i, pos, j, lengths, periodic, d)
                            if r2 < rc2:
                                if count < cap:
                                    pairs[count, 0] = i
                                    pairs[count, 1] = j
                                count += 1
                        j = nxt[j]
    return count


@numba.njit(cache=True)
def max_displacement(pos, ref, lengths, periodic):
    """Largest minimum-image displacement of any particle from ``ref``."""
    best = 0.0
    d = np.empty(3)
    for i in range(pos.shape[0]):
        r2 = min_image(pos, i, ref, i, lengths, periodic, d)
        if r2 > best:
            best = r2
    return np.sqrt(best)


class NeighbourList:
    """Verlet list of pairs within ``cutoff + skin``, rebuilt on demand.

    ``cutoff`` is the largest interaction range (2.01 a_max for the contact law).
    """

    def __init__(self, lengths, periodic, cutoff, skin, capacity=64):
        self.lengths = np.asarray(lengths, dtype=np.float64)
        self.periodic = np.asarray(periodic, dtype=np.bool_)
        self.cutoff = float(cutoff)
        self.skin = float(skin)
        if self.skin <= 0:
            raise ValueError("neighbour-list skin must be positive")
        for k in range(3):
            if self.periodic[k] and self.lengths[k] < 2.0 * (self.cutoff + self.skin):
                raise ValueError(
                    f"periodic edge {self.lengths[k]} shorter than twice the list range "
                    f"{self.cutoff + self.skin}")
        self.pairs = np.zeros((int(capacity), 2), dtype=np.int64)
        self.npairs = 0
        self.reference = None
        self.builds = 0
        self.overflows = 0

    @property
    def range(self):
        return self.cutoff + self.skin

    def build(self, pos):
        """Rebuild from ``pos`` (kept as the reference for the skin test)."""
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        count = build_pairs(pos, self.lengths, self.periodic, self.range, self.pairs)
        if count > self.pairs.shape[0]:
            self.overflows += 1
            self.pairs = np.zeros((int(count * 1.5) + 16, 2), dtype=np.int64)
            count = build_pairs(pos, self.lengths, self.periodic, self.range, self.pairs)
        self.npairs = count
        self.reference = pos.copy()
        self.builds += 1

    def needs_rebuild(self, pos):
        if self.reference is None or self.reference.shape != pos.shape:
            return True
        return max_displacement(pos, self.reference, self.lengths, self.periodic) > 0.5 * self.skin

    def update(self, pos):
        """Rebuild if any particle moved more than skin/2; return True if rebuilt."""
        if self.needs_rebuild(pos):
            self.build(pos)
            return True
        return False

    def active_pairs(self):
        return self.pairs[: self.npairs]
