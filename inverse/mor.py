"""MOR-Physics operator learning of the particle stress (paper Sec. 6, Eqs. 19-20, Appendix A.3).

The operator maps the streamwise velocity profiles of the species and the strain to
their wall-normal particle stresses,

    N(u_z, t) = C^-1( g(kappa, t) . C h(u_z, t) )                           (Eq. 19)

- C: the orthonormal discrete cosine transform of type II along y on the model's uniform,
  cell-centred grid y_j = y0 + (j + 1/2) dy of the window (C_kj = s_k cos(pi k (j + 1/2) / n),
  s_0 = n^-1/2, s_k = (2/n)^1/2); C^-1 = C^T. It is a fixed matrix, so the operator is
  differentiable in torch and exact.
- h: R^(n_in) x R -> R^n, a deep network applied pointwise in y to the input channels and t:
  by default (u_z,1 .. u_z,n, phi_1 .. phi_n, t). Eq. 19 writes h(u_z, t); the paper's text
  says the method "uses measurements of the volume fractions and velocities", and without
  phi the operator cannot tell suspensions apart whose velocities are alike: trained on
  beta = 0.25 and 0.75 it misses beta = 0.5 by 0.04 sigma_w (the mixture velocity does not
  say how the stress splits between the species), trained on phi_B = 0.35 and 0.45 it misses
  0.4 by 0.04; with phi both fall to ~0.01 (docs/mor.md). ``inputs = ("u",)`` is Eq. 19 as
  printed; "shear" (du_z/dy) and "y" are further pointwise features;
- g: R x R -> R^n, a deep network applied pointwise to (kappa_k, t), kappa_k = pi k / L; one
  filter per species (n = 1 is the paper's g: R x R -> R);
- n = 1 (monodisperse, species "all") or 2 (bidisperse, "large", "small").

Training (Eq. 20): least squares against sigma22 over the training snapshots, Adam. The
strain snapshots of the data are split at random into train/validation/test (60/20/20 by
default); the operator with the lowest validation loss is kept.

Deep narrow ELU stacks (A.3: width 64, depth 32) train badly as plain stacks: the signal and
its gradient shrink or grow by a factor per layer. Each network is therefore residual with
zero-initialised residual gains (ReZero: h_{l+1} = h_l + a_l ELU(W_l h_l + b_l), a_l = 0 at
the start, so the untrained network is the linear map of its input and output layers and
depth is added as training finds it useful); inputs and outputs are standardised with the
training set's statistics (u_z and sigma22 per species, t and kappa mapped to [0, 1]). The
measurements behind these choices are in docs/mor.md and benchmarks/results/mor_*.md.

The networks run in float32 by default (``dtype``; float64 available). At the default sizes
the training time is set by the number of layers (a fixed overhead per operation on 128
points), not by the arithmetic: float64 trains as fast, width 16 costs 0.8x width 64
(benchmarks/results/mor_cost.md); 10000 steps take 9-10 min on one core. A fixed seed on
one machine and thread count gives the same model bitwise.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import torch
from torch import nn

FORMAT = "suspflow-mor"
VERSION = 1
SPECIES = {1: ("all",), 2: ("large", "small")}
DTYPES = {"float32": torch.float32, "float64": torch.float64}  # DTYPE_NAMES


from continuum.files import atomic_path  # noqa: E402

from .checkpoint import plain  # noqa: E402
from .mor_settings import DTYPE_NAMES, INPUTS, MORError, MORSettings  # noqa: E402,F401


class PointwiseNet(nn.Module):
    """R^n_in -> R^n_out applied pointwise: input layer, ``depth`` ELU layers (residual or plain), output layer."""

    def __init__(self, n_in, n_out, width, depth, residual=True, dtype=torch.float64):
        super().__init__()
        self.inp = nn.Linear(n_in, width, dtype=dtype)
        self.hidden = nn.ModuleList(nn.Linear(width, width, dtype=dtype) for _ in range(depth))
        self.residual = residual
        self.gains = nn.Parameter(torch.zeros(depth, dtype=dtype)) if residual else None
        self.out = nn.Linear(width, n_out, dtype=dtype)

    def forward(self, x):
        h = self.inp(x)
        if self.residual:
            for a, layer in zip(self.gains, self.hidden):
                h = h + a * nn.functional.elu(layer(h))
        else:
            h = nn.functional.elu(h)
            for layer in self.hidden:
                h = nn.functional.elu(layer(h))
        return self.out(h)


def dct_matrix(n):
    """Orthonormal DCT-II matrix (n x n): X = C x, x = C^T X."""
    j = np.arange(n)
    C = np.cos(np.pi * np.outer(j, j + 0.5) / n) * np.sqrt(2.0 / n)
    C[0] /= np.sqrt(2.0)
    return C


class MOROperator(nn.Module):
    """N(u_z, t) = C^-1(g(kappa, t) . C h(u_z, t)) on a uniform cell-centred grid of n_y points."""

    def __init__(self, n_species, n_y, width, depth, residual=True, dtype=torch.float64, n_in=None):
        super().__init__()
        self.ns, self.n_y = int(n_species), int(n_y)
        self.n_in = int(n_in or n_species)
        self.h = PointwiseNet(self.n_in + 1, self.ns, width, depth, residual, dtype)
        self.g = PointwiseNet(2, self.ns, width, depth, residual, dtype)
        self.register_buffer("C", torch.tensor(dct_matrix(self.n_y), dtype=dtype))
        self.register_buffer("kappa", torch.linspace(0.0, 1.0, self.n_y, dtype=dtype))

    def forward(self, u, t):
        """u: (batch, n_y, n_in) standardised input channels; t: (batch,) scaled strains -> (batch, n_y, ns)."""
        b = u.shape[0]
        tt = t[:, None, None].expand(b, self.n_y, 1)
        hu = self.h(torch.cat((u, tt), dim=2))                              # (b, n_y, ns)
        kk = torch.cat((self.kappa[None, :, None].expand(b, self.n_y, 1), tt), dim=2)
        gk = self.g(kk)                                                       # (b, n_y, ns)
        spectrum = torch.einsum("kj,bjs->bks", self.C, hu)
        return torch.einsum("kj,bks->bjs", self.C, gk * spectrum)


# --------------------------------------------------------------------------- data
@dataclass
class Snapshots:
    """The operator's input channels x (m, n_y, n_in: the features of ``inputs``, e.g. u_z and phi per
    species) and sigma22 (m, n_y, ns) on the model grid, strains (m,), with their sources."""

    x: np.ndarray
    sigma: np.ndarray
    gamma: np.ndarray
    source: list
    sigma_w: float
    species: tuple


def model_grid(window, n_y):
    y0, y1 = window[0], window[1]
    dy = (y1 - y0) / n_y
    return y0 + (np.arange(n_y) + 0.5) * dy


def snapshots_from_profiles(profiles, window, n_y, species=None, need_sigma=True, name="data", inputs=("u",)):
    """Cut Profiles to the window and resample the input features (and sigma22) in y onto the model grid.

    inputs: feature names in channel order: "u" (u_z per species), "phi" (volume fraction per
    species), "shear" (du_z/dy per species, from the spline of u_z), "y" (the position).
    """
    from scipy.interpolate import CubicSpline

    species = tuple(species or (SPECIES[2] if profiles.bidisperse() else SPECIES[1]))
    y, g = profiles.y, profiles.gamma
    y0, y1, g0, g1 = window
    tol = 1e-9 * max(1.0, abs(y1))
    if y[0] > y0 + tol or y[-1] < y1 - tol:
        raise MORError(f"{name}: data y in [{y[0]:g}, {y[-1]:g}] do not cover the window y in [{y0:g}, {y1:g}]")
    ig = (g >= g0 - 1e-9) & (g <= g1 + 1e-9)
    if ig.sum() < 1:
        raise MORError(f"{name}: no strain snapshot in [{g0:g}, {g1:g}] (data gamma in [{g[0]:g}, {g[-1]:g}])")
    yg = model_grid(window, n_y)
    m = int(ig.sum())
    for sp in species:
        if sp not in profiles.species:
            raise MORError(f"{name}: no species {sp!r} (present: {', '.join(profiles.species)})")

    def field_of(fname, sp):
        if not profiles.has(fname, sp):
            raise MORError(f"{name}: no field {sp}/{fname}, which the operator's inputs need")
        return profiles.field(fname, sp)[:, ig]

    channels = []
    for feat in inputs:
        if feat not in INPUTS:
            raise MORError(f"input {feat!r}; allowed: {', '.join(INPUTS)}")
        if feat == "y":
            channels.append(np.broadcast_to(yg[None, :], (m, n_y)))
            continue
        for sp in species:
            src = field_of("u_z" if feat in ("u", "shear") else "phi", sp)
            channels.append(CubicSpline(y, src, axis=0)(yg, 1 if feat == "shear" else 0).T)
    s = [CubicSpline(y, field_of("sigma22", sp), axis=0)(yg).T for sp in species] if need_sigma else None
    sw = float(profiles.attrs.get("sigma_w") or 1.0)
    sig = np.stack(s, axis=2) if need_sigma else None
    return Snapshots(np.stack(channels, axis=2), sig, g[ig].copy(), [name] * m, sw, species)


def snapshots_for(profiles, settings, species=None, need_sigma=True, name="data"):
    """``snapshots_from_profiles`` with the window, grid and inputs of ``settings``."""
    return snapshots_from_profiles(profiles, settings.window, settings.n_y, species, need_sigma, name,
                                   tuple(settings.inputs))


def n_inputs(settings, n_species):
    return n_species * sum(f != "y" for f in settings.inputs) + ("y" in settings.inputs)


def concatenate(parts):
    sp = parts[0].species
    for p in parts[1:]:
        if p.species != sp:
            raise MORError(f"data files have different species ({', '.join(sp)} and {', '.join(p.species)})")
    sws = {round(p.sigma_w, 12) for p in parts}
    if len(sws) > 1:
        raise MORError("data files have different wall shear stresses sigma_w; one operator is learned per channel")
    return Snapshots(np.concatenate([p.x for p in parts]), np.concatenate([p.sigma for p in parts]),
                     np.concatenate([p.gamma for p in parts]), sum((p.source for p in parts), []), parts[0].sigma_w, sp)


def split_indices(m, split, seed):
    """Random train/validation/test indices of m snapshots (each part at least one when its share > 0)."""
    rng = np.random.default_rng(int(seed))
    perm = rng.permutation(m)
    n_tr = max(1, int(round(split[0] * m)))
    n_va = max(1, int(round(split[1] * m)))
    n_te = m - n_tr - n_va
    if split[2] > 0 and n_te < 1:
        raise MORError(f"{m} snapshots cannot be split {split}: at least one each for training, validation and test")
    return np.sort(perm[:n_tr]), np.sort(perm[n_tr:n_tr + n_va]), np.sort(perm[n_tr + n_va:])


@dataclass
class Scaling:
    """Standardisation: u and sigma per species (mean, std over the training set); t to [0, 1]."""

    u_mean: list
    u_std: list
    s_mean: list
    s_std: list
    t_min: float
    t_max: float

    @classmethod
    def fit(cls, snaps, idx):
        u = snaps.x[idx]
        s = snaps.sigma[idx]
        u_std = u.std(axis=(0, 1))
        s_std = s.std(axis=(0, 1))
        if np.any(u_std <= 1e-12 * np.maximum(1.0, np.abs(u.mean(axis=(0, 1))))):
            raise MORError("an input channel (u_z, phi, ...) is constant over the training data; the operator has "
                           "nothing to learn from it")
        if np.any(s_std <= 0):
            raise MORError("sigma22 is constant over the training data")
        t = snaps.gamma[idx]
        t_min, t_max = float(t.min()), float(t.max())
        if t_max <= t_min:
            t_max = t_min + 1.0
        return cls(u.mean(axis=(0, 1)).tolist(), u_std.tolist(), s.mean(axis=(0, 1)).tolist(), s_std.tolist(),
                   t_min, t_max)

    def inputs(self, u, gamma, dtype=torch.float64):
        u = (u - np.asarray(self.u_mean)) / np.asarray(self.u_std)
        t = (np.asarray(gamma) - self.t_min) / (self.t_max - self.t_min)
        return torch.as_tensor(u, dtype=dtype), torch.as_tensor(t, dtype=dtype)

    def target(self, s, dtype=torch.float64):
        return torch.as_tensor((s - np.asarray(self.s_mean)) / np.asarray(self.s_std), dtype=dtype)

    def stress(self, out):
        return out * np.asarray(self.s_std) + np.asarray(self.s_mean)


# --------------------------------------------------------------------------- model
@dataclass
class MORModel:
    """A trained operator with everything needed to apply it: settings, grid, scaling, record."""

    settings: MORSettings
    species: tuple
    sigma_w: float
    scaling: Scaling
    operator: MOROperator
    report: dict = field(default_factory=dict)

    @property
    def window(self):
        return tuple(self.settings.window)

    @property
    def y(self):
        return model_grid(self.window, self.settings.n_y)

    def predict_snapshots(self, u, gamma):
        """sigma22 (m, n_y, ns) from the input channels (m, n_y, n_in) on the model grid and strains (m,)."""
        if u.shape[1:] != (self.settings.n_y, self.operator.n_in):
            raise MORError(f"input has shape {u.shape[1:]}, the model takes ({self.settings.n_y}, {self.operator.n_in})")
        ui, ti = self.scaling.inputs(u, gamma, DTYPES[self.settings.dtype])
        self.operator.eval()
        with torch.no_grad():
            out = self.operator(ui, ti).double().numpy()
        return self.scaling.stress(out)

    def predict_profiles(self, profiles, name="data"):
        """sigma22_predicted per species on the data's own grid inside the window: (y, gamma, {species: array})."""
        from scipy.interpolate import CubicSpline

        snaps = snapshots_from_profiles(profiles, self.window, self.settings.n_y, self.species, need_sigma=False,
                                        name=name, inputs=self.settings.inputs)
        pred = self.predict_snapshots(snaps.x, snaps.gamma)
        y0, y1 = self.window[:2]
        iy = (profiles.y >= y0 - 1e-9) & (profiles.y <= y1 + 1e-9)
        if iy.sum() < 2:
            raise MORError(f"{name}: fewer than 2 data points in the window y in [{y0:g}, {y1:g}]")
        yd = profiles.y[iy]
        out = {sp: CubicSpline(self.y, pred[:, :, a], axis=1, extrapolate=True)(yd).T
               for a, sp in enumerate(self.species)}
        return yd, snaps.gamma, iy, out

    def save(self, path):
        """Write the model (torch.save) through ``continuum.files.atomic_path``."""
        state = dict(format=FORMAT, version=VERSION, settings=plain(asdict(self.settings)), species=list(self.species),
                     sigma_w=self.sigma_w, scaling=asdict(self.scaling), state=self.operator.state_dict(),
                     report=plain(self.report))
        with atomic_path(path) as tmp:
            torch.save(state, tmp)
        return path

    @classmethod
    def load(cls, path):
        """The model saved at ``path``: its archive's sizes checked before anything is inflated
        (inverse.archive), then every entry against the settings; a one-line MORError otherwise."""
        from .archive import archive_problem

        problem = archive_problem(path)
        if problem:
            raise MORError(f"{path}: not a readable MOR-Physics model file: {problem}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception:
            raise MORError(f"{path}: not a readable MOR-Physics model file") from None
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise MORError(f"{path}: not a suspflow MOR-Physics model (format != {FORMAT!r})")
        if state.get("version") != VERSION:
            raise MORError(f"{path}: model version {state.get('version')} not supported (allowed: {VERSION})")
        settings, species, sigma_w, scaling, tensors = _checked_state(path, state)
        op = MOROperator(len(species), settings.n_y, settings.width, settings.depth, settings.residual,
                         DTYPES[settings.dtype], n_in=n_inputs(settings, len(species)))
        try:
            op.load_state_dict(tensors)
        except RuntimeError as exc:  # not expected after _checked_state; still one line
            raise MORError(f"{path}: the saved weights do not fit the model ({str(exc).splitlines()[0]})") from None
        report = state.get("report", {})
        return cls(settings, species, sigma_w, scaling, op, report if isinstance(report, dict) else {})


def _checked_state(path, state):
    """(settings, species, sigma_w, Scaling, tensors) of a loaded model file, every entry checked (presence, type,
    range, and the saved tensors' shapes against what the settings and species build) before any network is made."""
    from continuum.profiles import SPECIES

    for key in ("settings", "species", "sigma_w", "scaling", "state"):
        if key not in state:
            raise MORError(f"{path}: model file has no {key!r} entry; allowed: a model file as suspflow learn writes "
                           "it (format, version, settings, species, sigma_w, scaling, state)")
    settings = _checked_settings(path, state["settings"])
    species = state["species"]
    if (not isinstance(species, (list, tuple)) or not species or any(s not in SPECIES for s in species)
            or len(set(species)) != len(species)):
        _bad(path, "species", species, f"a list of distinct species from {', '.join(SPECIES)}")
    species = tuple(species)
    sigma_w = state["sigma_w"]
    if isinstance(sigma_w, bool) or not isinstance(sigma_w, (int, float)) or not math.isfinite(sigma_w) \
            or sigma_w <= 0:
        _bad(path, "sigma_w", sigma_w, "a finite number > 0 (the wall shear stress of the training data)")
    scaling = _checked_scaling(path, state["scaling"], len(species), n_inputs(settings, len(species)))
    tensors = _checked_tensors(path, state["state"], settings, species)
    return settings, species, float(sigma_w), scaling, tensors


def _bad(path, key, value, allowed):
    text = repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    raise MORError(f"{path}: model {key} = {text}; allowed: {allowed}")


def _checked_settings(path, st):
    """The MORSettings of a model file's ``settings`` entry (validated)."""
    if not isinstance(st, dict):
        _bad(path, "settings", st, "a dict of the [learn] settings")
    known = {f.name for f in fields(MORSettings)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in st.items() if k in known}
    if "inputs" not in st:
        kw["inputs"] = ("u",)  # models saved before the inputs setting took u_z only
    try:
        return MORSettings(**kw).validate()
    except MORError as exc:
        msg = str(exc)
        raise MORError(f"{path}: model settings.{msg[len('mor: '):] if msg.startswith('mor: ') else msg}") from None
    except (TypeError, ValueError) as exc:
        raise MORError(f"{path}: model settings are malformed ({str(exc).splitlines()[0]}); allowed: the [learn] "
                       "settings as suspflow learn writes them") from None


def _checked_scaling(path, sc, ns, n_in):
    """The Scaling of a model file's ``scaling`` entry: n_in input channels, ns species."""
    names = [f.name for f in fields(Scaling)]
    if not isinstance(sc, dict) or set(sc) != set(names):
        _bad(path, "scaling", sc if not isinstance(sc, dict) else sorted(sc), f"a dict of {', '.join(names)}")
    for key, n, positive in (("u_mean", n_in, False), ("u_std", n_in, True), ("s_mean", ns, False),
                             ("s_std", ns, True)):
        v = sc[key]
        ok = isinstance(v, (list, tuple)) and len(v) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and (x > 0 or not positive)
            for x in v)
        if not ok:
            what = "input channel: settings.inputs per species" if key.startswith("u") else "species"
            _bad(path, f"scaling.{key}", v,
                 f"a list of {n} finite numbers{' > 0' if positive else ''} (one per {what})")
    for key in ("t_min", "t_max"):
        v = sc[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            _bad(path, f"scaling.{key}", v, "a finite number")
    if not sc["t_max"] > sc["t_min"]:
        _bad(path, "scaling.t_max", sc["t_max"], f"a number > scaling.t_min = {sc['t_min']!r}")
    return Scaling(**{k: (list(sc[k]) if isinstance(sc[k], tuple) else sc[k]) for k in names})


def _checked_tensors(path, tensors, settings, species):
    """A model file's weight tensors, their names and shapes those that ``settings`` and ``species`` build."""
    if not isinstance(tensors, dict) or not all(isinstance(v, torch.Tensor) for v in tensors.values()):
        _bad(path, "state", type(tensors).__name__, "a dict of the operator's weight tensors")
    with torch.device("meta"):  # the shapes the settings and species build, without allocating them
        want = {k: tuple(v.shape) for k, v in MOROperator(len(species), settings.n_y, settings.width, settings.depth,
                                                            settings.residual, DTYPES[settings.dtype],
                                                            n_in=n_inputs(settings, len(species))).state_dict().items()}
    have = {k: tuple(v.shape) for k, v in tensors.items()}
    described = (f"settings width = {settings.width}, depth = {settings.depth}, residual = {settings.residual}, "
                 f"n_y = {settings.n_y}, inputs = {list(settings.inputs)} and species = {list(species)}")
    missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
    if missing or extra:
        raise MORError(f"{path}: model state has {'no ' + ', '.join(missing[:3]) if missing else ''}"
                       f"{'; ' if missing and extra else ''}{'extra ' + ', '.join(extra[:3]) if extra else ''}"
                       f"{' ...' if len(missing) > 3 or len(extra) > 3 else ''}; allowed: the weights that {described} "
                       "build")
    for k, shape in want.items():
        if have[k] != shape:
            raise MORError(f"{path}: model state {k} has shape {list(have[k])}; allowed: {list(shape)}, what "
                           f"{described} build")
        t = tensors[k]
        if not t.is_floating_point() or not bool(torch.isfinite(t).all()):
            raise MORError(f"{path}: model state {k} is not finite floating point ({t.dtype}); allowed: finite weights")
    return tensors


def rmse(a, b, sigma_w):
    """Root-mean-square difference scaled by sigma_w, per species: list of floats."""
    return [float(np.sqrt(np.mean((a[..., k] - b[..., k]) ** 2)) / sigma_w) for k in range(a.shape[-1])]


# --------------------------------------------------------------------------- training
def train(snaps, settings=MORSettings(), *, test=None, device="cpu", progress=None):
    """Train Eq. 19 on ``snaps`` by Eq. 20; returns a MORModel whose report has the RMSEs.

    test: optional Snapshots held out entirely (other files); then the split's test share is
    still reported. RMSE as the paper's, sigma scaled by sigma_w, over all points of a set.
    """
    settings = settings.validate()
    if not np.all(np.isfinite(snaps.x)) or not np.all(np.isfinite(snaps.sigma)):
        raise MORError("the data have NaN or inf values in u_z or sigma22")
    if snaps.x.shape[2] != n_inputs(settings, len(snaps.species)):
        raise MORError(f"the snapshots have {snaps.x.shape[2]} input channels, the inputs {list(settings.inputs)} "
                       f"need {n_inputs(settings, len(snaps.species))} (build them with snapshots_for)")
    m = snaps.x.shape[0]
    if m < 3:
        raise MORError(f"{m} strain snapshot(s) in the window; allowed: at least 3 (train, validation, test)")
    tr, va, te = split_indices(m, settings.split, settings.seed)
    scaling = Scaling.fit(snaps, tr)
    torch.manual_seed(int(settings.seed))
    gen = torch.Generator().manual_seed(int(settings.seed))
    dev = torch.device(device)
    dt = DTYPES[settings.dtype]
    op = MOROperator(len(snaps.species), settings.n_y, settings.width, settings.depth, settings.residual, dt,
                     n_in=snaps.x.shape[2]).to(dev)
    U, T = scaling.inputs(snaps.x, snaps.gamma, dt)
    S = scaling.target(snaps.sigma, dt)
    U, T, S = U.to(dev), T.to(dev), S.to(dev)
    opt = torch.optim.Adam(op.parameters(), lr=settings.lr)
    tr_t = torch.as_tensor(tr)
    va_t = torch.as_tensor(va)
    batch = settings.batch if settings.batch and settings.batch < tr.size else tr.size
    best = (math.inf, None, 0)
    history = []
    t0 = time.perf_counter()
    for step in range(1, settings.steps + 1):
        if batch < tr.size:
            pick = tr_t[torch.randperm(tr.size, generator=gen)[:batch]]
        else:
            pick = tr_t
        opt.zero_grad(set_to_none=True)
        loss = torch.mean((op(U[pick], T[pick]) - S[pick]) ** 2)
        loss.backward()
        opt.step()
        if step % settings.validate_every == 0 or step == settings.steps:
            with torch.no_grad():
                vl = float(torch.mean((op(U[va_t], T[va_t]) - S[va_t]) ** 2))
            history.append((step, float(loss.detach()), vl))
            if vl < best[0]:
                best = (vl, {k: v.detach().clone() for k, v in op.state_dict().items()}, step)
            if progress is not None:
                progress(dict(step=step, steps=settings.steps, loss=float(loss.detach()), validation=vl,
                              best_step=best[2]))
    seconds = time.perf_counter() - t0
    op.load_state_dict(best[1])
    op = op.cpu()
    model = MORModel(settings, snaps.species, snaps.sigma_w, scaling, op)
    pred = model.predict_snapshots(snaps.x, snaps.gamma)
    rep = dict(train_rmse=rmse(pred[tr], snaps.sigma[tr], snaps.sigma_w),
               validation_rmse=rmse(pred[va], snaps.sigma[va], snaps.sigma_w),
               test_rmse=rmse(pred[te], snaps.sigma[te], snaps.sigma_w) if te.size else None,
               n_train=int(tr.size), n_validation=int(va.size), n_test=int(te.size), best_step=int(best[2]),
               seconds=seconds, history=history, sources=sorted(set(snaps.source)),
               test_gamma=snaps.gamma[te].tolist(), species=list(snaps.species), device=str(dev),
               threads=torch.get_num_threads())
    if test is not None:
        if test.species != snaps.species:
            raise MORError("held-out data have different species from the training data")
        pt = model.predict_snapshots(test.x, test.gamma)
        rep["heldout_rmse"] = rmse(pt, test.sigma, snaps.sigma_w)
        rep["heldout_sources"] = sorted(set(test.source))
    model.report = rep
    return model
