"""H5MD 1.1 trajectories and atomic checkpoints of the FCM dynamics.

Trajectory layout (``trajectory.h5``, readable by standard H5MD readers)::

    h5md/                      version = [1, 1]; author/name, creator/name, version
    particles/all/
        box/                   dimension = 3, boundary = [periodic, none|periodic, periodic]
            edges/{step,time,value}     value (T, 3)  L_x, H_y, L_z in a_L (fixed; stored per
                               frame as MDAnalysis's H5MD reader expects)
        species                (N,)  0 = large (or monodisperse), 1 = small
        radius                 (N,)  a_i / a_L
        position/{step,time,value}      value (T, N, 3)  wrapped into the box
        image/{step,time,value}         value (T, N, 3)  periodic image counts
        velocity/{step,time,value}      value (T, N, 3)  V_n in units a_L / time
        stresslet/{step,time,value}     value (T, N, 3, 3)  FCM S_n (mu = 1)
        contact_stress/{step,time,value} value (T, N, 3, 3) -(1/2) sum_m r_nm F_nm
    observables/
        strain/{step,time,value}        gamma = (1/h) int U_z dt
        bulk_velocity/{step,time,value} U_z, mean particle streamwise velocity
    parameters/                attrs: the run's configuration (JSON) and composition;
                               provenance: JSON list, one entry per run segment (the
                               first run and each resume, with its first step): library
                               versions, FFTW version, thread counts, planner and the
                               digest of the FFTW plans, backend, machine
                               (particles.fcm.planning.roundoff_provenance)

``step`` and ``time`` are stored once (under position) and hard-linked into every
other element of the same cadence. Units are the simulation's (a_L = 1, mu = 1; time in
a_L mu / f_D-scaled forces as given) and recorded in ``parameters.attrs["units"]``; no
element carries an H5MD ``unit`` attribute, since readers that convert units (MDAnalysis)
know only physical ones. MDAnalysis opens a trajectory (its ``.h5`` name gives no format to guess,
and it needs its unit conversion off) with the line::

    u = mda.Universe(path, format="H5MD", topology_format="MINIMAL", n_atoms=h5py.File(path, "r")["particles/all/position/value"].shape[1], convert_units=False)

or ``u = particles.trajectory.h5md.mdanalysis_universe(path)``, which runs it; ``u.trajectory`` then holds
every frame's positions, velocities, box and time in the units above. Each frame is followed by a flush, so a process
killed between frames leaves a readable file; a resumed run truncates the file to
the frames its checkpoint has counted.

Checkpoints (``checkpoint.h5``) hold everything a restart needs and are written through
``continuum.files.atomic_path`` (a fresh temporary, fsynced and renamed over the previous
one): at any instant the directory holds one complete checkpoint. The trajectory is the
one file appended in place: before each frame the room for it is checked (``room_for``:
HDF5 can crash when a write fails part-way), so a full disk stops the run between
frames, and the resume cuts the file back to the frames of the last good checkpoint.
"""

from __future__ import annotations

import json
import os

import h5py
import numpy as np

from continuum.files import atomic_path, room_for
from continuum.h5format import APPEND_OPTIONS, FILE_OPTIONS, damage, dataset_options, text

from ..errors import RunError

#: The units of every stored quantity (the simulation's own; H5MD ``unit`` attributes are not used).
UNITS = {"length": "a_L (radius of the large spheres)", "viscosity": "mu = 1",
         "time": "simulation units (a_L = 1, mu = 1, forces as given)", "velocity": "a_L / time",
         "stresslet": "force x a_L", "strain": "1"}

TIME_ELEMENTS = {
    "position": ((3,), np.float64),
    "image": ((3,), np.int64),
    "velocity": ((3,), np.float64),
    "stresslet": ((3, 3), np.float64),
    "contact_stress": ((3, 3), np.float64),
}
OBSERVABLES = ("strain", "bulk_velocity")


class TrajectoryWriter:
    """Append frames to an H5MD 1.1 file; ``frames`` is the count written so far."""

    def __init__(self, path, radii, species, lengths, walls, parameters, version="0.1.0",
                 resume_frames=None, provenance=None):
        self.path = os.fspath(path)
        self.lengths = np.asarray(lengths, dtype=np.float64)
        n = len(radii)
        #: round-off determinants in which this segment differs from the previous one
        self.roundoff_changes = []
        #: bytes one frame adds (every time element and observable)
        self.frame_bytes = n * sum(8 * int(np.prod(shape)) for shape, _ in TIME_ELEMENTS.values()) + 8 * 8
        room_for(self.path, 4 * self.frame_bytes + 65536, grows=resume_frames is not None)
        if resume_frames is None:           # made whole beside the path and renamed: a link there is replaced
            with atomic_path(self.path) as tmp:
                with h5py.File(tmp, "w", **APPEND_OPTIONS) as f:
                    self._create(f, n, radii, species, lengths, walls, parameters, version)
            self.f = h5py.File(self.path, "r+", **APPEND_OPTIONS)
            self.frames = 0
        else:
            self.f = h5py.File(self.path, "r+", **APPEND_OPTIONS)
            self.frames = int(resume_frames)
            self._truncate(self.frames)
        if provenance is not None:
            self._add_provenance(provenance)
        self.f.flush()

    def _add_provenance(self, entry):
        """Append this segment's provenance; segments that started at or after its first
        step (cut back by the resume) are dropped."""
        from ..fcm.planning import roundoff_differences

        par = self.f["parameters"]
        old = json.loads(par.attrs["provenance"]) if "provenance" in par.attrs else []
        step = entry.get("step", 0)
        kept = [e for e in old if e.get("step", 0) < step]
        if kept:
            self.roundoff_changes = roundoff_differences(kept[-1], entry)
        par.attrs["provenance"] = text(json.dumps(kept + [entry]))

    @staticmethod
    def _create(f, n, radii, species, lengths, walls, parameters, version):
        h = f.create_group("h5md")
        h.attrs["version"] = np.array([1, 1], dtype=np.int32)
        h.create_group("author").attrs["name"] = text("suspflow")
        c = h.create_group("creator")
        c.attrs["name"] = text("suspflow particles")
        c.attrs["version"] = text(version)
        g = f.create_group("particles/all")
        box = g.create_group("box")
        box.attrs["dimension"] = np.int32(3)
        box.attrs["boundary"] = np.array(
            [b.encode() for b in ("periodic", "none" if walls else "periodic", "periodic")],
            dtype="S8")
        edges = box.create_group("edges")
        g.create_dataset("species", data=np.asarray(species, dtype=np.int64), **dataset_options(np.shape(species)))
        g.create_dataset("radius", data=np.asarray(radii, dtype=np.float64), **dataset_options(np.shape(radii)))
        pos = g.create_group("position")
        # one frame per chunk everywhere: an appended frame only adds chunks, never rewrites (and
        # re-checksums) a chunk holding counted frames, so a run killed mid-append leaves every frame
        # its checkpoint counts intact
        step = pos.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64,
                                  chunks=(1,), **dataset_options((0,), extendable=True))
        time = pos.create_dataset("time", shape=(0,), maxshape=(None,), dtype=np.float64,
                                  chunks=(1,), **dataset_options((0,), extendable=True))
        edges["step"] = step
        edges["time"] = time
        edges.create_dataset("value", shape=(0, 3), maxshape=(None, 3), dtype=np.float64, chunks=(1, 3),
                             **dataset_options((0, 3), extendable=True))
        for name, (shape, dtype) in TIME_ELEMENTS.items():
            grp = pos if name == "position" else g.create_group(name)
            if name != "position":
                grp["step"] = step
                grp["time"] = time
            grp.create_dataset("value", shape=(0, n) + shape, maxshape=(None, n) + shape,
                               dtype=dtype, chunks=(1, n) + shape, **dataset_options((0, n) + shape, extendable=True))
        obs = f.create_group("observables")
        for name in OBSERVABLES:
            grp = obs.create_group(name)
            grp["step"] = step
            grp["time"] = time
            grp.create_dataset("value", shape=(0,), maxshape=(None,), dtype=np.float64,
                               chunks=(1,), **dataset_options((0,), extendable=True))
        par = f.create_group("parameters")
        for key, value in parameters.items():
            par.attrs[key] = text(json.dumps(value))
        par.attrs["units"] = text(json.dumps(UNITS))

    def _datasets(self):
        g = self.f["particles/all"]
        yield g["position/step"]
        yield g["position/time"]
        for name in TIME_ELEMENTS:
            yield g[name]["value"]
        for name in OBSERVABLES:
            yield self.f["observables"][name]["value"]
        if isinstance(g["box/edges"], h5py.Group):
            yield g["box/edges/value"]

    def _truncate(self, frames):
        datasets = list(self._datasets())
        for ds in datasets:                 # all checked before any is cut
            if ds.shape[0] < frames:
                raise RunError(f"{self.path} holds {ds.shape[0]} frames, the checkpoint expects {frames}: "
                               "the trajectory is not this checkpoint's")
        for ds in datasets:
            ds.resize(frames, axis=0)

    def write(self, step, time, positions, images, velocities, stresslets, contact_stress,
              strain, bulk_velocity):
        """Append one frame and flush it to disk (refused with ``NoRoom`` before any byte where the room is short)."""
        room_for(self.path, 4 * self.frame_bytes, grows=True)
        k = self.frames
        values = dict(position=positions, image=images, velocity=velocities,
                      stresslet=stresslets, contact_stress=contact_stress)
        g = self.f["particles/all"]
        for name, value in values.items():
            ds = g[name]["value"]
            ds.resize(k + 1, axis=0)
            ds[k] = value
        for name, value in (("strain", strain), ("bulk_velocity", bulk_velocity)):
            ds = self.f["observables"][name]["value"]
            ds.resize(k + 1, axis=0)
            ds[k] = value
        if isinstance(g["box/edges"], h5py.Group):
            ds = g["box/edges/value"]
            ds.resize(k + 1, axis=0)
            ds[k] = self.lengths
        for name, value in (("step", step), ("time", time)):
            ds = g["position"][name]
            ds.resize(k + 1, axis=0)
            ds[k] = value
        self.frames = k + 1
        self.f.flush()

    def close(self):
        if self.f.id.valid:
            self.f.close()


def mdanalysis_universe(path):
    """An MDAnalysis Universe of trajectory ``path`` (the module docstring's line; MDAnalysis needed)."""
    import MDAnalysis as mda

    path = os.fspath(path)
    with h5py.File(path, "r") as f:
        n = f["particles/all/position/value"].shape[1]
    return mda.Universe(path, format="H5MD", topology_format="MINIMAL", n_atoms=n, convert_units=False)


def read_trajectory(path):
    """Dict of numpy arrays from a trajectory: step, time, strain, bulk_velocity,
    position, image, velocity, stresslet, contact_stress, radius, species, edges, walls.
    Opens without a file lock, so a running simulation's file can be read."""
    with h5py.File(path, "r", locking=False) as f:
        g = f["particles/all"]
        n = min(g[name]["value"].shape[0] for name in TIME_ELEMENTS)
        out = {name: g[name]["value"][:n] for name in TIME_ELEMENTS}
        out["step"] = g["position/step"][:n]
        out["time"] = g["position/time"][:n]
        for name in OBSERVABLES:
            out[name] = f["observables"][name]["value"][:n]
        out["radius"] = g["radius"][()]
        out["species"] = g["species"][()]
        edges = g["box/edges"]
        out["edges"] = edges["value"][0] if isinstance(edges, h5py.Group) else edges[()]  # (older files: fixed)
        out["walls"] = g["box"].attrs["boundary"][1] == b"none"
        out["parameters"] = {k: json.loads(v) for k, v in f["parameters"].attrs.items()}
    return out


def resume_frame(path, frames, n):
    """Check, reading only, that trajectory ``path`` can be resumed with ``frames`` counted frames of
    ``n`` particles (every element a resume cuts back and appends to is there, with at least that
    many frames; the provenance is readable); return (step, time, strain) of the last counted frame,
    or None where ``frames`` is 0. Raises a one-line RunError naming what is wrong."""
    path = os.fspath(path)
    allowed = ("allowed: the trajectory the run wrote here, with the frames its checkpoint counts "
               "(or remove the checkpoint to start afresh)")
    problem = damage(path)
    if problem:
        raise RunError(f"{path}: {problem}; {allowed}")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise RunError(f"{path}: cannot be read ({exc}); {allowed}") from None
    with f:
        names = ["particles/all/position/step", "particles/all/position/time"]
        names += [f"particles/all/{name}/value" for name in TIME_ELEMENTS]
        names += [f"observables/{name}/value" for name in OBSERVABLES]
        if isinstance(f.get("particles/all/box/edges"), h5py.Group):
            names.append("particles/all/box/edges/value")
        for name in names:
            ds = f.get(name)
            if not isinstance(ds, h5py.Dataset) or ds.ndim < 1:
                raise RunError(f"{path}: {name} is missing or not a data set; {allowed}")
            if ds.shape[0] < frames:
                raise RunError(f"{path}: {name} holds {ds.shape[0]} frames, the checkpoint counts {frames}; "
                               f"{allowed}")
        for name, (shape, _) in TIME_ELEMENTS.items():
            ds = f[f"particles/all/{name}/value"]
            if ds.shape[1:] != (n,) + shape:
                raise RunError(f"{path}: particles/all/{name}/value of shape {ds.shape}; allowed: "
                               f"(frames, {', '.join(map(str, (n,) + shape))}), the scene's {n} particles")
        par = f.get("parameters")
        if not isinstance(par, h5py.Group):
            raise RunError(f"{path}: parameters is missing or not a group; {allowed}")
        if "provenance" in par.attrs:
            try:
                prov = json.loads(par.attrs["provenance"])
            except (TypeError, ValueError):
                prov = None
            if not (isinstance(prov, list) and all(isinstance(e, dict) and isinstance(e.get("step", 0), int)
                                                  for e in prov)):
                raise RunError(f"{path}: parameters/provenance is not a JSON list of segment entries; {allowed}")
        try:  # every block the resume keeps: the Fletcher-32 checksums are verified as they are read
            for name in names:
                ds = f[name]
                step = max(1, (1 << 26) // max(1, ds.dtype.itemsize * int(np.prod(ds.shape[1:], dtype=np.int64))))
                for k0 in range(0, frames, step):
                    ds[k0:min(frames, k0 + step)]
        except (OSError, RuntimeError, ValueError) as exc:
            raise RunError(f"{path}: damaged HDF5 ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                           f"{allowed}") from None
        if frames == 0:
            return None
        k = frames - 1
        step = f["particles/all/position/step"][k]
        time = f["particles/all/position/time"][k]
        strain = f["observables/strain/value"][k]
    if not (np.issubdtype(np.asarray(step).dtype, np.integer) and np.isfinite(time) and np.isfinite(strain)):
        raise RunError(f"{path}: frame {k} (the last the checkpoint counts) has step {step}, time {time}, "
                       f"strain {strain}; allowed: an integer step, finite time and strain")
    return int(step), float(time), float(strain)


def write_checkpoint(path, arrays, scalars, parameters):
    """Write a checkpoint through ``continuum.files.atomic_path`` (fresh temporary, fsync, rename);
    refused before any byte is written where the room is short (an HDF5 write that fails part-way
    can crash the process), so the previous checkpoint stays. Checksummed (continuum.h5format)."""
    nbytes = sum(np.asarray(v).nbytes for v in arrays.values()) + len(json.dumps(parameters)) + 4096 * len(arrays)
    with atomic_path(path, size=2 * nbytes) as tmp:
        with h5py.File(tmp, "w", **FILE_OPTIONS) as f:
            for key, value in arrays.items():
                f.create_dataset(key, data=value, **dataset_options(np.shape(value)))
            for key, value in scalars.items():
                f.attrs[key] = value
            f.attrs["parameters"] = text(json.dumps(parameters))


def read_checkpoint(path):
    """(arrays, scalars, parameters) from a checkpoint file; ValueError (one line) for a damaged one."""
    problem = damage(path)
    if problem:
        raise ValueError(problem)
    with h5py.File(path, "r") as f:
        arrays = {key: f[key][()] for key in f.keys()}
        scalars = {key: f.attrs[key] for key in f.attrs.keys() if key != "parameters"}
        parameters = json.loads(f.attrs["parameters"])
    for key, value in scalars.items():
        if isinstance(value, np.generic):
            scalars[key] = value.item()
    return arrays, scalars, parameters
