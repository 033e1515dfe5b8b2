"""Reseeding (paper Sec. 2.1): restart a run from a snapshot after a small random displacement.

A snapshot of a run's trajectory (the frame nearest a strain gamma_r) is jiggled: every
particle moves by an isotropic Gaussian displacement whose root mean square in the x-y plane
is ``rms`` (the paper's mean separation just after reseeding is 0.0077 a); a particle whose
move would bring it closer to a neighbour or a wall than both the contact distance and its
distance before the move draws again at half the size (up to 30 times, then stays put), so
the jiggle makes no new overlaps. The jiggled state becomes the checkpoint of a new run
folder, from which ``simulate`` continues (first step first-order, like a fresh start: the
contacts and the multistep history are gone, as the paper intends); its trajectory starts at
gamma_r. ``separation`` is the paper's S(gamma) between two trajectories:
S = sqrt(mean over particles of (dx^2 + dy^2)), unwrapped positions.

The engine runs one member; ensembles of reseeded members are orchestrated by the app layer.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np

from continuum.files import atomic_path
from continuum.h5format import text

from ..trajectory import h5md
from ..fcm.box import Box
from ..errors import RunError

#: The paper's mean separation just after reseeding (Sec. 2.1), in units of a.
PAPER_RMS = 0.0077


def _distances_from(pos, i, box):
    d = box.minimum_image(pos - pos[i], copy=False)
    r = np.sqrt(np.einsum("ij,ij->i", d, d))
    r[i] = np.inf
    return r


def jiggle(positions, radii, lengths, walls, rms, rng, tries=30):
    """Positions moved by the reseeding displacement without new overlaps (see the module doc):
    a pair ends no closer than min(a_i + a_j, its distance before), a particle no closer to a wall
    than min(a_i, its distance before)."""
    pos = np.array(positions, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    box = Box.from_lengths(lengths, walls)
    radii = np.asarray(radii, dtype=np.float64)
    sigma = float(rms) / np.sqrt(2.0)           # per axis: rms in the x-y plane is ``rms``
    out = pos.copy()
    for i in range(pos.shape[0]):
        allowed = np.minimum(radii + radii[i], _distances_from(pos, i, box))
        wall_old = min(pos[i, 1], lengths[1] - pos[i, 1])
        scale = 1.0
        for _ in range(tries):
            trial = pos[i] + rng.normal(0.0, sigma * scale, 3)
            scale *= 0.5
            if walls and min(trial[1], lengths[1] - trial[1]) < min(radii[i], wall_old) - 1e-12:
                continue
            keep = out[i].copy()
            out[i] = trial
            if np.all(_distances_from(out, i, box) >= allowed - 1e-12):
                break
            out[i] = keep
    return box.wrap(out)


def snapshot(trajectory, strain):
    """(frame index, its strain, positions, images, step, time) of the frame nearest ``strain``."""
    t = h5md.read_trajectory(trajectory)
    if t["strain"].size == 0:
        raise RunError(f"{trajectory}: has no frames; allowed: a trajectory of a run past the reseeding strain")
    i = int(np.argmin(np.abs(t["strain"] - strain)))
    if abs(t["strain"][i] - strain) > 0.5 * max(np.diff(t["strain"]).max(initial=0.0), 1e-9) + 1e-9:
        raise RunError(f"{trajectory}: no frame near strain {strain:g} (frames {t['strain'][0]:g} .. "
                       f"{t['strain'][-1]:g}); allowed: a reseeding strain inside the run")
    return i, float(t["strain"][i]), t["position"][i], t["image"][i], int(t["step"][i]), float(t["time"][i]), t


def write_reseeded_run(original, out, config, strain, rms, seed):
    """Make run folder ``out`` start from the jiggled snapshot of run folder ``original`` at the frame
    nearest ``strain``; returns a dict (frame strain, S(0) of the jiggle). ``config`` is the member's
    SimConfig (the run's own, as the checkpoint records it)."""
    from .dynamics import CHECKPOINT, TRAJECTORY

    original, out = Path(original), Path(out)
    traj = original / TRAJECTORY
    if not traj.is_file():
        raise RunError(f"{traj}: missing; allowed: the folder of a run to reseed")
    i, g, pos, img, step, time, t = snapshot(traj, strain)
    rng = np.random.default_rng([int(seed), 0x5EED])
    new = jiggle(pos, t["radius"], t["edges"], bool(t["walls"]), rms, rng)
    lengths = np.asarray(t["edges"], dtype=np.float64)
    box = Box.from_lengths(lengths, walls=bool(t["walls"]))
    # folded on the periodic axes (y too in a triply periodic run), as the image counts below
    d = box.minimum_image(new - pos, copy=False)
    s0 = float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2)))
    img = np.array(img, dtype=np.int64) + np.floor_divide(pos + d, lengths).astype(np.int64) * np.asarray(box.periodic)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / TRAJECTORY, size=traj.stat().st_size) as tmp:
        shutil.copyfile(traj, tmp)
        with h5py.File(tmp, "r+") as f:
            par = f["parameters"].attrs
            before = json.loads(par["config"]) if "config" in par else None
            par["reseeded"] = text(json.dumps(dict(original=str(original), strain=g, frame=i, rms=float(rms),
                                                   seed=int(seed), S0=s0, original_config=before)))
            # the frames from here on are the member's: its configuration (its effects may differ)
            par["config"] = text(json.dumps(config.to_dict()))
    arrays = dict(positions=new, images=img, radii=np.asarray(t["radius"]), species=np.asarray(t["species"]))
    # frames stay on the nominal strains k output_every of the original (written at the first step past each)
    nominal = round(g / config.output_every) * config.output_every
    scalars = dict(step=step, time=time, strain=g, dt_prev=0.0, next_output=nominal,
                   next_checkpoint=g + config.checkpoint_every,
                   frames=0, substeps=0, level=0)
    h5md.write_checkpoint(out / CHECKPOINT, arrays, scalars, config.to_dict())
    return dict(strain=g, S0=s0, frame=i)


def separation(traj_a, traj_b, every):
    """(nominal strains, S) between two trajectories at the nominal output strains both cover
    (frames matched to the nominal strain k * every they were written for)."""
    a, b = h5md.read_trajectory(traj_a), h5md.read_trajectory(traj_b)
    lengths = np.asarray(a["edges"], dtype=np.float64)

    def by_nominal(t):
        k = np.rint(t["strain"] / every).astype(np.int64)
        return {int(kk): j for j, kk in enumerate(k)}

    ka, kb = by_nominal(a), by_nominal(b)
    common = sorted(set(ka) & set(kb))
    s = []
    for k in common:
        pa = a["position"][ka[k]] + a["image"][ka[k]] * lengths
        pb = b["position"][kb[k]] + b["image"][kb[k]] * lengths
        d = pa - pb
        s.append(float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2))))
    return np.array(common, dtype=float) * every, np.array(s)
