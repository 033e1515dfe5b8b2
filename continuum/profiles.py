"""Phase-averaged profiles on a (y, gamma) grid: the project's common data.

This module is the only code that knows the HDF5 layout. Layout (version 1)::

    /                         attrs: format="suspflow-profiles", version=1,
                                     provenance (JSON: version, time, command line),
                                     history (JSON list: provenance of the inputs),
                                     scene (TOML text, when a scene made it),
                                     sigma_w, H_y, ... (free-form scalar metadata)
    /grid/y       (ny,)       attrs: units="a"  (wall-normal position, lower wall y = 0)
    /grid/gamma   (ng,)       attrs: units="1"  (accumulated strain)
    /species/<name>/<field>   (ny, ng) float64, attrs: units, scaling, description,
                                     DIMENSION_LIST -> /grid/y, /grid/gamma

Species are "all" (monodisperse) or "large", "small" and "all" (bidisperse).
Fields are in simulation units a = 1, mu = 1; stresses are not divided by the
wall shear stress sigma_w = f^D h, which is stored in the root attributes so a
report can scale them.  Files are written through ``continuum.files.atomic_path``
(a fresh temporary beside the target, fsynced, then renamed).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .files import atomic_path, atomic_write_text
from .h5format import FILE_OPTIONS, as_str, damage, dataset_options, text
from .memory import machine_memory, profiles_bytes
from .settings import SYSTEM, allowed as allowed_words, metadata, system_metadata, value_ok

FORMAT = "suspflow-profiles"
VERSION = 1

FIELDS = {
    "phi": ("1", "volume fraction"),
    "flux": ("a/time", "wall-normal particle flux j_perp"),
    "u_z": ("a/time", "streamwise particle velocity"),
    "sigma11": ("mu/time", "particle stress, spanwise normal"),
    "sigma22": ("mu/time", "particle stress, wall-normal normal"),
    "sigma33": ("mu/time", "particle stress, streamwise normal"),
    "sigma12": ("mu/time", "particle stress 12"),
    "sigma13": ("mu/time", "particle stress 13"),
    "sigma23": ("mu/time", "particle shear stress 23"),
    "pressure": ("mu/time", "contact pressure Pi = -tr(S^C)/3"),
}
# Derived fields written by solvers (recovered stress, implied flux, exact references).
EXTRA_FIELDS = {
    "sigma22_recovered": ("mu/time", "sigma22 recovered by least squares"),
    "flux_recovered": ("a/time", "flux implied by the recovered sigma22"),
    "sigma22_exact": ("mu/time", "exact sigma22 of a manufactured problem"),
    "phi_smoothed": ("1", "volume fraction smoothed for the flux from volume fraction (Eq. 22)"),
    "sigma22_reference": ("mu/time", "sigma22 of a reference (truth) file, for comparison"),
    "flux_reference": ("a/time", "flux of a reference (truth) file, for comparison"),
    "sigma22_predicted": ("mu/time", "sigma22 predicted by a learned operator (MOR-Physics)"),
    "shear_rate": ("1/time", "shear rate du_z/dy"),
}
# Standard errors of ensemble means (suspflow ensemble): "<field>_stderr" for every field above.
EXTRA_FIELDS.update({f"{name}_stderr": (units, f"standard error of the ensemble mean of {name}")
                     for name, (units, _) in list(FIELDS.items()) + list(EXTRA_FIELDS.items())})
SPECIES = ("all", "large", "small")
STRESS_FIELDS = ("sigma11", "sigma22", "sigma33", "sigma12", "sigma13", "sigma23", "pressure")


class ProfilesError(ValueError):
    """Bad profile data or file; the message is one line naming what is wrong."""


def _known(name):
    return name in FIELDS or name in EXTRA_FIELDS


@dataclass
class Profiles:
    """Fields on a tensor (y, gamma) grid, per species.

    ``fields[species][name]`` is an array of shape (len(y), len(gamma)).
    """

    y: np.ndarray
    gamma: np.ndarray
    fields: dict = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)

    def __post_init__(self):
        self.y = np.asarray(self.y, dtype=float)
        self.gamma = np.asarray(self.gamma, dtype=float)
        for name, axis in (("y", self.y), ("gamma", self.gamma)):
            if axis.ndim != 1 or axis.size < 2:
                raise ProfilesError(f"grid {name} must be 1-D with at least 2 points, got shape {axis.shape}")
            if not np.all(np.isfinite(axis)):
                raise ProfilesError(f"grid {name} has NaN or inf values")
            if np.any(np.diff(axis) <= 0):
                raise ProfilesError(f"grid {name} must be strictly increasing (no duplicate points)")
        shape = (self.y.size, self.gamma.size)
        clean = {}
        for sp, fs in self.fields.items():
            if sp not in SPECIES:
                raise ProfilesError(f"unknown species {sp!r}; allowed: {', '.join(SPECIES)}")
            clean[sp] = {}
            for name, arr in fs.items():
                if not _known(name):
                    raise ProfilesError(f"unknown field {name!r}; allowed: {', '.join(list(FIELDS) + list(EXTRA_FIELDS))}")
                arr = np.asarray(arr, dtype=float)
                if arr.shape != shape:
                    raise ProfilesError(f"field {sp}/{name} has shape {arr.shape}, grid needs {shape}")
                if not np.all(np.isfinite(arr)):
                    raise ProfilesError(f"field {sp}/{name} has NaN or inf values")
                clean[sp][name] = arr
        self.fields = clean

    # ------------------------------------------------------------------ access
    @property
    def species(self):
        return tuple(self.fields)

    @property
    def shape(self):
        return (self.y.size, self.gamma.size)

    def has(self, name, species="all"):
        return name in self.fields.get(species, {})

    def field(self, name, species="all"):
        try:
            return self.fields[species][name]
        except KeyError:
            have = ", ".join(f"{s}/{n}" for s in self.fields for n in self.fields[s]) or "none"
            raise ProfilesError(f"no field {species}/{name} in the profiles (present: {have})") from None

    def with_fields(self, species, new):
        """Return a copy with the fields ``new`` (name -> array) added to ``species``."""
        fields = {sp: dict(fs) for sp, fs in self.fields.items()}
        fields.setdefault(species, {}).update(new)
        return Profiles(self.y, self.gamma, fields, dict(self.attrs))

    def bidisperse(self):
        return "large" in self.fields and "small" in self.fields

    def radius(self, species):
        """Particle radius of a species in units of a (the large radius)."""
        if species == "small":
            if "radius_small" not in self.attrs:
                raise ProfilesError("profiles have species 'small' but no attribute radius_small")
            return float(self.attrs["radius_small"])
        return float(self.attrs.get("radius_large", self.attrs.get("radius", 1.0)))

    # ------------------------------------------------------------------ HDF5
    def save(self, path):
        """Write atomically to ``path`` (HDF5)."""
        import h5py

        path = Path(path)
        with atomic_path(path, size=self._nbytes()) as tmp:
            with h5py.File(tmp, "w", **FILE_OPTIONS) as f:
                f.attrs["format"] = text(FORMAT)
                f.attrs["version"] = VERSION
                attrs = dict(self.attrs)
                if "provenance" in attrs:  # data from an earlier step: keep its record in the history
                    attrs["history"] = list(attrs.get("history", [])) + [attrs["provenance"]]
                attrs["provenance"] = _provenance()
                for key, val in attrs.items():
                    if isinstance(val, (dict, list, tuple)):
                        f.attrs[key] = text(json.dumps(val))
                    elif val is None:
                        continue
                    else:
                        f.attrs[key] = text(val) if isinstance(val, str) else val
                g = f.create_group("grid")
                dy = g.create_dataset("y", data=self.y, **dataset_options(self.y.shape))
                dy.attrs["units"] = text("a")
                dy.attrs["description"] = text("wall-normal position, lower wall at y = 0")
                dg = g.create_dataset("gamma", data=self.gamma, **dataset_options(self.gamma.shape))
                dg.attrs["units"] = text("1")
                dg.attrs["description"] = text("accumulated strain")
                dy.make_scale("y")
                dg.make_scale("gamma")
                for sp, fs in self.fields.items():
                    gs = f.create_group(f"species/{sp}")
                    for name, arr in fs.items():
                        d = gs.create_dataset(name, data=arr, **dataset_options(arr.shape))
                        units, desc = FIELDS.get(name) or EXTRA_FIELDS[name]
                        d.attrs["units"] = text(units)
                        d.attrs["description"] = text(desc)
                        d.attrs["scaling"] = text("divide by root attribute sigma_w for stresses in wall-shear units"
                                                  if units == "mu/time" else "none")
                        d.dims[0].attach_scale(dy)
                        d.dims[1].attach_scale(dg)
                        d.dims[0].label = "y"
                        d.dims[1].label = "gamma"
        return path

    def _nbytes(self):
        """A generous bound on the bytes of the saved file (arrays, attributes, HDF5 metadata)."""
        arrays = sum(np.asarray(a).nbytes for fs in self.fields.values() for a in fs.values())
        attrs = len(json.dumps({k: str(v) for k, v in self.attrs.items()}))
        return 2 * (arrays + self.y.nbytes + self.gamma.nbytes + attrs) + 65536

    @classmethod
    def load(cls, path):
        """Read a profiles file (the layout above); every problem is one ProfilesError line naming the file."""
        import h5py

        path = Path(path)
        if not path.is_file():
            raise ProfilesError(f"{path}: no such file")
        problem = damage(path)
        if problem:
            raise ProfilesError(f"{path}: {problem}; allowed: a profiles file as suspflow writes it")
        try:
            f = h5py.File(path, "r")
        except OSError:
            raise ProfilesError(f"{path}: not an HDF5 file") from None
        try:
            with f:
                grid_shape = _checked_grid(path, f)
                species, datasets = _field_datasets(path, f, grid_shape)
                _check_memory(path, grid_shape, len(datasets))
                y = f["grid/y"][()]
                gamma = f["grid/gamma"][()]
                fields = {sp: {} for sp in species}
                for (sp, name), obj in datasets.items():
                    fields[sp][name] = obj[()]
                attrs = _root_attrs(f)
            try:
                check_attrs(attrs, gamma.size if np.ndim(gamma) == 1 else None)
                prof = cls(y, gamma, fields, attrs)
                check_field_ranges(prof)
                return prof
            except ProfilesError as exc:
                raise ProfilesError(f"{path}: {exc}") from None
        except ProfilesError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else ""
            raise ProfilesError(f"{path}: damaged or unreadable HDF5 ({type(exc).__name__}: {msg}); allowed: a "
                                "profiles file as suspflow writes it") from None

    # ------------------------------------------------------------------ tables
    @classmethod
    def from_table(cls, path, species="all", attrs=None):
        """Read a whitespace- or comma-separated table with a header naming its columns.

        Columns: y, gamma and any of the fields (phi, flux, u_z, sigma11 ... sigma23,
        pressure). Rows must cover a tensor grid (every y with every gamma, any
        order, uniform or not) exactly once, with y in [0, H_y] (H_y at most the
        largest channel, 1e6) and strains gamma >= 0. An optional ``species`` column holds
        the species of each row; otherwise all rows belong to ``species``. A
        column left empty for every row of a species means that field is absent
        for that species (as ``to_csv`` writes bidisperse data). Columns named
        after the channel attributes (TABLE_ATTRS, as ``to_csv`` writes them) give
        those attributes: one value in every row, or for the series over the
        strains (bulk_velocity, flow_rate) one value per strain. An older
        ``# suspflow-attrs: {...}`` comment line is read too.
        """
        path = Path(path)
        header, rows, table_attrs = _table_rows(path, _table_text(path))
        num_cols, by_species = _rows_by_species(path, header, rows, species)
        fields = {}
        columns = {}                       # attribute columns: name -> (gamma, value) of every row
        y_ref = g_ref = None
        for sp, rows_sp in by_species.items():
            arr = np.array([r[0] for r in rows_sp])
            empty = np.array([r[1] for r in rows_sp])
            ys, gs, flat = _species_grid(path, sp, arr, num_cols)
            if y_ref is None:
                y_ref, g_ref = ys, gs
            elif ys.shape != y_ref.shape or gs.shape != g_ref.shape or not (
                    np.allclose(ys, y_ref) and np.allclose(gs, g_ref)):
                raise ProfilesError(f"{path}: species {sp} is on a different grid from the others")
            fields[sp] = _species_fields(path, sp, arr, empty, num_cols, (ys, gs, flat), columns)
        for name, (gc, vals) in columns.items():
            table_attrs[name] = _column_attr(path, name, gc, vals, g_ref)
        meta = {"source": f"table {path.name}", **table_attrs}
        meta.update(attrs or {})
        bv = meta.get("bulk_velocity")
        if isinstance(bv, list) and len(bv) != g_ref.size:
            raise ProfilesError(f"{path}: bulk_velocity has {len(bv)} values for {g_ref.size} strains")
        try:
            check_attrs(meta, g_ref.size)
            prof = cls(y_ref, g_ref, fields, meta)
            check_field_ranges(prof)
        except ProfilesError as exc:
            raise ProfilesError(f"{path}: {exc}") from None
        return prof

    def to_csv(self, path):
        """Write a CSV (atomic): one header line species, y, gamma, every field present, then the
        channel attributes present (TABLE_ATTRS) as columns: a constant in every row, or for a
        series over the strains its value at the row's strain. No comment lines, so that
        ``pandas.read_csv(path)`` and spreadsheets read it as it is; ``from_table`` reads it back
        with the attributes."""
        path = Path(path)
        order = list(FIELDS) + list(EXTRA_FIELDS)
        names = sorted({n for fs in self.fields.values() for n in fs}, key=order.index)
        Y, G = np.meshgrid(self.y, self.gamma, indexing="ij")
        keep = {}
        for k in TABLE_ATTRS:
            if self.attrs.get(k) is None:
                continue
            v = np.asarray(_plain_attr(self.attrs[k]), dtype=float)
            keep[k] = np.broadcast_to(v, self.gamma.shape) if v.ndim == 0 else v
        lines = [",".join(["species", "y", "gamma", *names, *keep])]
        for sp, fs in self.fields.items():
            cols = [fs.get(n, np.full(self.shape, np.nan)) for n in names]
            for i in range(self.y.size):
                for k in range(self.gamma.size):
                    vals = [repr(float(Y[i, k])), repr(float(G[i, k]))]
                    vals += ["" if np.isnan(c[i, k]) else repr(float(c[i, k])) for c in cols]
                    vals += [repr(float(a[k])) for a in keep.values()]
                    lines.append(",".join([sp, *vals]))
        atomic_write_text(path, "\n".join(lines) + "\n")
        return path

    def to_xdmf(self, path):
        """Export every field to XDMF (meshio) as point data on a quad mesh in (y, gamma).

        The heavy data go to ``xdmf_heavy_path(path)`` (OUT.xdmf.h5), a name made from the
        output's own, so that writing OUT.xdmf never touches OUT.h5 (meshio's own choice,
        which would replace a profiles file of that name); both files are written atomically.
        """
        import meshio

        path = Path(path)
        ny, ng = self.shape
        Y, G = np.meshgrid(self.y, self.gamma, indexing="ij")
        points = np.column_stack([Y.ravel(), G.ravel(), np.zeros(Y.size)])
        idx = np.arange(ny * ng).reshape(ny, ng)
        quads = np.column_stack([idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(),
                                 idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()])
        data = {f"{sp}_{n}": a.ravel() for sp, fs in self.fields.items() for n, a in fs.items()}
        heavy = xdmf_heavy_path(path)
        nbytes = points.nbytes + quads.nbytes + sum(a.nbytes for a in data.values())
        with atomic_path(path, heavy, size=2 * nbytes) as (light, heavy_tmp):
            # meshio writes the heavy data to LIGHT.with_suffix(".h5") and refers to it by that name
            mesh = meshio.Mesh(points, [("quad", quads)], point_data=data)
            meshio.write(heavy_tmp.with_suffix(".xdmf"), mesh, file_format="xdmf")
            os.replace(heavy_tmp.with_suffix(".xdmf"), light)
        return path


#: The channel data a table keeps in columns of those names (``to_csv``) and ``from_table`` reads back.
TABLE_ATTRS = ("H_y", "f_D", "sigma_w", "radius_large", "radius_small", "bulk_velocity", "flow_rate")
#: The comment line of attributes in tables of earlier versions (still read by ``from_table``).
ATTRS_COMMENT = "# suspflow-attrs:"
#: Largest wall-normal position of a table: the largest channel (continuum.settings.SYSTEM H_y).
Y_MAX = float(SYSTEM["H_y"]["hi"])


def _column_attr(path, name, gamma, values, strains):
    """The attribute of a table's column ``name``: its one value, or (a series over the strains,
    SERIES_ATTRS) one value per strain of ``strains`` (a number where they are all equal)."""
    if not np.all(np.isfinite(values)):
        raise ProfilesError(f"{path}: column {name!r} has NaN or inf; allowed: finite numbers")
    tol = 1e-12 * max(1.0, float(np.max(np.abs(values))))
    if name in SERIES_ATTRS:
        per = []
        for g in strains:
            v = values[gamma == g]
            if np.ptp(v) > tol:
                raise ProfilesError(f"{path}: column {name!r} differs between rows of strain {g:g}; allowed: one "
                                    "value per strain")
            per.append(float(v[0]))
        return per[0] if np.ptp(per) <= tol else per
    if np.ptp(values) > tol:
        raise ProfilesError(f"{path}: column {name!r} is not the same in every row (from {values.min():.6g} to "
                            f"{values.max():.6g}); allowed: one value, a channel attribute")
    return float(values[0])

def _checked_grid(path, f):
    """(ny, ngamma) of an open profiles file after checking its format, version and grid datasets."""
    import h5py

    if as_str(f.attrs.get("format")) != FORMAT:
        raise ProfilesError(f"{path}: not a suspflow profiles file (root attribute format != {FORMAT!r})")
    if int(f.attrs.get("version", -1)) != VERSION:
        raise ProfilesError(f"{path}: profiles version {f.attrs.get('version')} not supported (allowed: {VERSION})")
    for name in ("grid/y", "grid/gamma"):
        obj = f.get(name)
        if obj is None:
            raise ProfilesError(f"{path}: missing grid/y or grid/gamma")
        if not isinstance(obj, h5py.Dataset) or obj.dtype.kind not in "fiu":
            raise ProfilesError(f"{path}: {name} is not a numeric dataset")
        if obj.ndim != 1:
            raise ProfilesError(f"{path}: {name} has shape {obj.shape}; allowed: a 1-D dataset "
                                "(at least 2 points)")
    return (f["grid/y"].shape[0], f["grid/gamma"].shape[0])


def _field_datasets(path, f, grid_shape):
    """The species groups of an open profiles file and its field datasets, {(species, name): dataset}.

    Every dataset's declared shape is checked before anything is read: a sparse or compressed
    file can declare far more data than it holds (or than this machine has)."""
    import h5py

    species = f.get("species", {})
    if not isinstance(species, (h5py.Group, dict)):
        raise ProfilesError(f"{path}: /species is not a group")
    datasets = {}
    for sp in species:
        if not isinstance(species[sp], h5py.Group):
            raise ProfilesError(f"{path}: /species/{sp} is not a group of fields")
        for name, obj in species[sp].items():
            if not isinstance(obj, h5py.Dataset) or obj.dtype.kind not in "fiu":
                what = "a group" if isinstance(obj, h5py.Group) else f"of type {getattr(obj, 'dtype', '?')}"
                raise ProfilesError(f"{path}: field {sp}/{name} is {what}; allowed: a numeric (ny, ngamma) "
                                    "dataset")
            if obj.shape != grid_shape:
                raise ProfilesError(f"{path}: field {sp}/{name} has shape {obj.shape}; allowed: the grid's "
                                    f"(ny, ngamma) = {grid_shape}")
            datasets[(sp, name)] = obj
    return list(species), datasets


def _check_memory(path, grid_shape, n_fields):
    """ProfilesError when the grid's fields (float64 in memory) would not fit in this machine's memory."""
    need = profiles_bytes(grid_shape[0], grid_shape[1], n_fields)
    have = machine_memory()
    if need > have:
        raise ProfilesError(f"{path}: grid {grid_shape[0]} y x {grid_shape[1]} gamma with {n_fields} "
                            f"field(s) would need about {need / 2**30:.3g} GiB, more than this machine's "
                            f"{have / 2**30:.3g} GiB; allowed: profiles that fit in memory")


def _root_attrs(f):
    """The root attributes of an open profiles file as Python values (JSON text decoded)."""
    attrs = {}
    for key, val in f.attrs.items():
        if key in ("format", "version"):
            continue
        if isinstance(val, bytes):
            val = val.decode()
        if isinstance(val, np.generic):
            val = val.item()
        if isinstance(val, str) and val[:1] in "[{":
            try:
                val = json.loads(val)
            except ValueError:
                pass
        attrs[key] = val
    return attrs


def _table_text(path):
    """The text of a table file (UTF-8)."""
    if not path.is_file():
        raise ProfilesError(f"{path}: no such file")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ProfilesError(f"{path}: not UTF-8 text (byte {exc.start}); allowed: a CSV or whitespace table "
                            "with a header line") from None


def _table_rows(path, text):
    """(header, rows of cell strings, attributes of ``# suspflow-attrs:`` lines) of a table's text."""
    table_attrs = {}
    for ln in text.splitlines():
        if ln.startswith(ATTRS_COMMENT):
            table_attrs.update(_table_attrs(path, ln[len(ATTRS_COMMENT):]))
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise ProfilesError(f"{path}: needs a header line and at least one data row")
    sep = "," if "," in lines[0] else None
    header = [h.strip() for h in lines[0].split(sep)]
    allowed = ["species", "y", "gamma", *FIELDS, *EXTRA_FIELDS, *TABLE_ATTRS]
    for h in header:
        if h not in allowed:
            raise ProfilesError(f"{path}: unknown column {h!r}; allowed: {', '.join(allowed)}")
    if len(set(header)) != len(header):
        raise ProfilesError(f"{path}: duplicate column names in header")
    for req in ("y", "gamma"):
        if req not in header:
            raise ProfilesError(f"{path}: missing column {req!r} (a table needs y and gamma)")
    if not any(h in FIELDS or h in EXTRA_FIELDS for h in header):
        raise ProfilesError(f"{path}: no field column (only {', '.join(header)}); allowed: y, gamma and at least "
                            f"one of {', '.join(FIELDS)}")
    rows = []
    for i, ln in enumerate(lines[1:], start=2):
        parts = [p.strip() for p in ln.split(sep)]
        if len(parts) != len(header):
            raise ProfilesError(f"{path}: data row {i} has {len(parts)} values, header has {len(header)}")
        rows.append(parts)
    return header, rows, table_attrs


def _rows_by_species(path, header, rows, species):
    """The numeric columns and, per species, its rows as (values, which cells were empty)."""
    sp_col = header.index("species") if "species" in header else None
    num_cols = [h for h in header if h != "species"]
    by_species = {}
    for i, parts in enumerate(rows, start=2):
        sp = parts[sp_col] if sp_col is not None else species
        if sp not in SPECIES:
            raise ProfilesError(f"{path}: row {i}: unknown species {sp!r}; allowed: {', '.join(SPECIES)}")
        raw = [parts[header.index(h)] for h in num_cols]
        try:
            vals = [float(v) if v != "" else 0.0 for v in raw]
        except ValueError:
            raise ProfilesError(f"{path}: row {i}: non-numeric value") from None
        if raw[num_cols.index("y")] == "" or raw[num_cols.index("gamma")] == "":
            raise ProfilesError(f"{path}: row {i}: empty y or gamma")
        by_species.setdefault(sp, []).append((vals, [v == "" for v in raw]))
    return num_cols, by_species


def _species_grid(path, sp, arr, num_cols):
    """(y values, gamma values, flat grid index of each row) of one species' rows, checked to be a tensor grid."""
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ProfilesError(f"{path}: NaN or inf in column {num_cols[bad[1]]!r} (species {sp})")
    yc, gc = arr[:, num_cols.index("y")], arr[:, num_cols.index("gamma")]
    if yc.min() < 0 or yc.max() > Y_MAX:
        raise ProfilesError(f"{path}: y from {yc.min():.6g} to {yc.max():.6g} (species {sp}) leaves every "
                            f"channel; allowed: y in [0, H_y] (lower wall at y = 0, H_y <= {Y_MAX:g})")
    if gc.min() < 0:
        raise ProfilesError(f"{path}: gamma = {gc.min():.6g} (species {sp}); allowed: accumulated strains "
                            "gamma >= 0")
    ys, yi = np.unique(yc, return_inverse=True)
    gs, gi = np.unique(gc, return_inverse=True)
    if ys.size < 2 or gs.size < 2:
        raise ProfilesError(f"{path}: needs at least 2 distinct y and 2 distinct gamma values")
    flat = yi * gs.size + gi
    if np.unique(flat).size != flat.size:
        raise ProfilesError(f"{path}: duplicate (y, gamma) points (species {sp})")
    if flat.size != ys.size * gs.size:
        raise ProfilesError(
            f"{path}: not a tensor grid: {flat.size} rows for {ys.size} y x {gs.size} gamma values (species {sp})")
    return ys, gs, flat


def _species_fields(path, sp, arr, empty, num_cols, grid, columns):
    """The fields of one species on its grid (ys, gs, flat); attribute columns go to ``columns``."""
    ys, gs, flat = grid
    gc = arr[:, num_cols.index("gamma")]
    fields = {}
    for c, name in enumerate(num_cols):
        if name in TABLE_ATTRS:
            if empty[:, c].any():
                raise ProfilesError(f"{path}: column {name!r} has empty cells (species {sp}); allowed: a "
                                    "value in every row")
            g_old, v_old = columns.get(name, (np.empty(0), np.empty(0)))
            columns[name] = (np.concatenate([g_old, gc]), np.concatenate([v_old, arr[:, c]]))
            continue
        if name in ("y", "gamma") or empty[:, c].all():
            continue  # a column left empty for a whole species: that field is absent there
        if empty[:, c].any():
            raise ProfilesError(f"{path}: column {name!r} has empty cells (species {sp})")
        out = np.empty(ys.size * gs.size)
        out[flat] = arr[:, c]
        fields[name] = out.reshape(ys.size, gs.size)
    return fields


def _attr_spec(doc, **bounds):
    """The metadata (continuum.settings.metadata) of a real-valued attribute, so that value_ok and allowed apply."""
    return metadata(doc, kind=float, **bounds)


#: The scalar root attributes that the engines read from a profiles file, with what is allowed (the
#: system quantities take the bounds of continuum.settings.SYSTEM, the scene's [channel] and [suspension]).
SCALAR_ATTRS = {
    "H_y": system_metadata("H_y"),
    "L_x": system_metadata("L_x"),
    "L_z": system_metadata("L_z"),
    "f_D": system_metadata("f_D"),
    "phi_B": system_metadata("phi_B"),
    "lambda": system_metadata("lam"),
    "beta": system_metadata("beta"),
    "radius_small": system_metadata("lam", doc="small-particle radius a_S / a_L"),
    "radius_large": _attr_spec("large-particle radius", lo=0, lo_open=True),
    "radius": _attr_spec("particle radius", lo=0, lo_open=True),
    "sigma_w": _attr_spec("wall shear stress f_D H_y / 2 (0: not recorded)", lo=0),
    "noise_rms": _attr_spec("sampling noise rms on phi", lo=0),
}
#: Root attributes that are series over the strains: a number (constant) or one value per strain.
SERIES_ATTRS = ("bulk_velocity", "flow_rate", "centreline_velocity", "gdot_nl", "time")
#: How far a noisy measurement's phi may leave [0, 1), in units of its recorded sampling noise noise_rms.
NOISE_SIGMAS = 6.0


def _short(value, n=60):
    text = repr(value)
    return text if len(text) <= n else text[:n - 3] + "..."


def check_attrs(attrs, n_gamma=None):
    """Raise ProfilesError (one line) for a root attribute the engines read that has a wrong type or range."""
    for key, md in SCALAR_ATTRS.items():
        if key not in attrs:
            continue
        val = attrs[key]
        if isinstance(val, np.generic):
            val = val.item()
        if val is None or not value_ok(val, md):
            words = allowed_words(md).replace("a number", "a finite number", 1)
            raise ProfilesError(f"attribute {key} = {_short(val)}; allowed: {words} ({md['doc']})")
    for key in SERIES_ATTRS:
        if key not in attrs:
            continue
        val = attrs[key]
        what = f"a finite number or a list of {n_gamma if n_gamma is not None else 'ngamma'} finite numbers (one per strain)"
        ok = not isinstance(val, (str, bytes, bool, dict)) and val is not None
        if ok:
            try:
                arr = np.asarray(val, dtype=float)
            except (TypeError, ValueError):
                ok = False
            else:
                ok = (arr.ndim == 0 or (arr.ndim == 1 and (n_gamma is None or arr.size == n_gamma))) and bool(
                    np.all(np.isfinite(arr)))
        if not ok:
            raise ProfilesError(f"attribute {key} = {_short(val)}; allowed: {what}")


def check_field_ranges(prof):
    """Raise ProfilesError (one line) for fields outside their physical range: a volume fraction phi in
    [0, 1) (a recorded sampling noise noise_rms widens it by NOISE_SIGMAS * noise_rms), standard errors >= 0.
    The closure's maximum packing phi_m is not imposed here: local averages of particle data may exceed
    it, and the recovery checks phi < phi_m for the closure it is given."""
    noise = prof.attrs.get("noise_rms") or 0.0
    tol = NOISE_SIGMAS * float(noise)
    for sp, fs in prof.fields.items():
        phi = fs.get("phi")
        if phi is not None:
            lo, hi = float(phi.min()), float(phi.max())
            if lo < -tol or hi >= 1.0 + tol:
                extra = (f", widened by {NOISE_SIGMAS:g} x noise_rms = {tol:.4g} for the recorded sampling noise"
                         if tol else "")
                raise ProfilesError(f"field {sp}/phi has values in [{lo:.4g}, {hi:.4g}]; allowed: a volume "
                                    f"fraction in [0, 1){extra}")
        for name, arr in fs.items():
            if name.endswith("_stderr") and arr.size and float(arr.min()) < 0:
                raise ProfilesError(f"field {sp}/{name} has negative values (min {float(arr.min()):.4g}); "
                                    "allowed: a standard error >= 0")


def _plain_attr(value):
    return np.asarray(value).tolist() if isinstance(value, (np.ndarray, np.generic)) else value


def _table_attrs(path, text):
    """The JSON object of a ``# suspflow-attrs:`` line: numbers (or lists of numbers) for TABLE_ATTRS."""
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError):
        raise ProfilesError(f"{path}: the {ATTRS_COMMENT} line is not a JSON object; allowed: "
                            f"{{\"key\": number or list of numbers}} with keys from {', '.join(TABLE_ATTRS)}") from None
    if not isinstance(obj, dict):
        raise ProfilesError(f"{path}: the {ATTRS_COMMENT} line is not a JSON object")
    out = {}
    for key, val in obj.items():
        if key not in TABLE_ATTRS:
            raise ProfilesError(f"{path}: {ATTRS_COMMENT} key {key!r}; allowed: {', '.join(TABLE_ATTRS)}")
        try:
            num = np.asarray(val, dtype=float)
        except (TypeError, ValueError):
            raise ProfilesError(f"{path}: {ATTRS_COMMENT} {key} is not a number or a list of numbers") from None
        if num.ndim > 1 or not np.all(np.isfinite(num)):
            raise ProfilesError(f"{path}: {ATTRS_COMMENT} {key} is not a finite number or list of numbers")
        out[key] = num.tolist()
    return out


def xdmf_heavy_path(path):
    """Where ``Profiles.to_xdmf(path)`` puts the heavy data: OUT.xdmf -> OUT.xdmf.h5."""
    path = Path(path)
    return path.with_name(path.name + ".h5")


def _provenance():
    """Who wrote the file: package version, time, command line, Python and platform, and
    what determines the round-off of the numbers: versions of the numerical libraries
    (importlib.metadata: nothing is imported), thread settings (environment, and the
    thread counts of numba / torch where the process has already imported them). The
    FFTW planner and backend of particle data are in the trajectory's entry of ``history``."""
    import os
    import platform
    import sys
    from datetime import datetime, timezone
    from importlib import metadata

    def version(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    threads = {key.lower(): os.environ.get(key)
               for key in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    threads["cpu_count"] = os.cpu_count()
    numba = sys.modules.get("numba")
    if numba is not None and hasattr(numba, "get_num_threads"):
        threads["numba"] = int(numba.get_num_threads())
    torch = sys.modules.get("torch")
    if torch is not None and hasattr(torch, "get_num_threads"):
        threads["torch"] = int(torch.get_num_threads())
    versions = {name: version(name) for name in
                ("numpy", "scipy", "pyfftw", "numba", "llvmlite", "torch", "scikit-fem", "h5py")}
    return {"suspflow": version("suspflow") or "unknown",
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "argv": list(sys.argv), "python": platform.python_version(), "platform": platform.platform(),
            "machine": platform.machine(), "versions": versions, "threads": threads}


