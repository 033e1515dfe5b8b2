"""Inputs that change with strain: the bulk velocity U_z(gamma), the boundary stress g(gamma).

A series is given as a number (constant), as a table of (gamma, value) rows (a file of
two whitespace- or comma-separated columns, optionally with a header line), or as
values on a strain grid (an attribute of the data). ``series_on`` evaluates it on the
strains of the data, refusing a table that does not cover them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline


class SeriesError(ValueError):
    """A strain series that cannot be used; one-line message."""


def read_series(path, name="series"):
    """(gamma, values) of a two-column table; gamma strictly increasing, values finite."""
    path = Path(path)
    if not path.is_file():
        raise SeriesError(f"{name} table {path}: no such file")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise SeriesError(f"{name} table {path}: not a text file") from None
    rows = []
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        parts = [p for p in s.replace(",", " ").split() if p]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            if not rows:
                continue  # a header line
            raise SeriesError(f"{name} table {path}: line {i} is not two numbers") from None
        if len(vals) != 2:
            raise SeriesError(f"{name} table {path}: line {i} has {len(vals)} values; allowed: gamma, value")
        rows.append(vals)
    if len(rows) < 2:
        raise SeriesError(f"{name} table {path}: needs at least 2 rows of gamma, value")
    arr = np.array(rows)
    if not np.all(np.isfinite(arr)):
        raise SeriesError(f"{name} table {path}: NaN or inf values")
    order = np.argsort(arr[:, 0])
    arr = arr[order]
    if np.any(np.diff(arr[:, 0]) <= 0):
        raise SeriesError(f"{name} table {path}: duplicate strains")
    return arr[:, 0], arr[:, 1]


def interpolate_series(gs, vs, gamma, name="series", where="table"):
    """Values of the series (gs, vs) at gamma; the series must cover gamma (to 1e-9 relative)."""
    gs = np.asarray(gs, dtype=float)
    vs = np.asarray(vs, dtype=float)
    gamma = np.asarray(gamma, dtype=float)
    tol = 1e-9 * max(1.0, abs(gs[-1]))
    if gamma.min() < gs[0] - tol or gamma.max() > gs[-1] + tol:
        raise SeriesError(f"{name} {where} covers strains [{gs[0]:g}, {gs[-1]:g}] but the data need "
                          f"[{gamma.min():g}, {gamma.max():g}]; allowed: a table spanning the data's strains")
    g = np.clip(gamma, gs[0], gs[-1])
    if gs.size >= 4:
        return CubicSpline(gs, vs)(g)
    return np.interp(g, gs, vs)


def series_on(spec, gamma, name="series", data_gamma=None):
    """Evaluate a series spec on gamma: a number, a path to a table, or values on ``data_gamma``."""
    gamma = np.asarray(gamma, dtype=float)
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        v = float(spec)
        if not np.isfinite(v):
            raise SeriesError(f"{name} = {spec!r}; allowed: a finite number")
        return np.full(gamma.shape, v)
    if isinstance(spec, (str, Path)):
        return interpolate_series(*read_series(spec, name), gamma, name, where=f"table {spec}")
    arr = np.asarray(spec, dtype=float).ravel()
    if data_gamma is None:
        if arr.size != gamma.size:
            raise SeriesError(f"{name} has {arr.size} values for {gamma.size} strains")
        return arr.copy()
    data_gamma = np.asarray(data_gamma, dtype=float)
    if arr.size != data_gamma.size:
        raise SeriesError(f"{name} has {arr.size} values for {data_gamma.size} strains of the data")
    if not np.all(np.isfinite(arr)):
        raise SeriesError(f"{name} has NaN or inf values")
    if arr.size == gamma.size and np.allclose(data_gamma, gamma):
        return arr.copy()
    return interpolate_series(data_gamma, arr, gamma, name, where="series of the data")
