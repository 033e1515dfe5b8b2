"""Galerkin neural networks (Ainsworth & Dong 2021) for the stress recovery (Sec. 5.2-5.3, A.2).

Basis by basis: sigma_0 = 0 (or a given initial approximation), then for
i = 1..n the basis function

    phi_i = argmax_t (L(t) - a(sigma_{i-1}, t)) / a(t, t)^(1/2)        (Eq. 23)

over networks t with two tanh hidden layers of width 20 * 2^(i-1), and
sigma_i is the Galerkin solution a(sigma_i, t) = L(t) for all t in
span{sigma_0, phi_1, ..., phi_i}. The maximised quotient eta_i is a lower
bound of the energy error ||sigma - sigma_{i-1}||_a (Cauchy-Schwarz), reported
as the a-posteriori estimate.

Training of one basis (defaults, see docs/gnn.md for the measurements behind them):
Adam, learning rate ``lr`` decayed exponentially to ``lr * lr_final`` over the
epochs of the basis; first-layer weights normal with standard deviation
``first_layer_std`` whatever the width, deeper hidden layers Glorot-normal,
biases uniform in (-1, 1) (inputs are mapped to [-1, 1]^2), output layer zero;
a fixed epoch budget per basis, keeping the parameters of the best quotient seen.
With ``lsq_output`` (the authors' public code) the output layer is re-solved by
least squares before each Adam step (Householder QR by default, ``output_solver``),
i.e. the quotient is maximised exactly over the output weights (variable
projection), and Adam moves the hidden layers.

All floating point work is float64 on the chosen device; with a fixed seed
and device the result is reproducible.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import nn

from continuum.files import atomic_path

from .checkpoint import plain
from .forms import L2Forms, RecoveryForms, Trace
from .gnn_settings import DEFAULT_EPOCHS, GNNSettings
from .quadrature import TRAINING_SHAPE, VALIDATION_SHAPE, parse_shape, tensor_gauss_legendre

FORMAT = "suspflow-gnn"
VERSION = 1

DEFAULT_LR = 1e-2
DEFAULT_FIRST_LAYER_STD = 1.0
DEFAULT_OUTPUT_SOLVER = "qr"
OUTPUT_SOLVERS = ("qr", "cholesky")


# --------------------------------------------------------------------------- networks
class BasisNetwork(nn.Module):
    """t(y, gamma) = W_out h_depth + b_out, h_l = tanh(W_l h_{l-1} + b_l), inputs scaled to [-1, 1]^2.

    ``features`` also returns the y-derivative by forward-mode differentiation
    (d h_l/dy = (1 - h_l^2) W_l d h_{l-1}/dy), which is what the forms need.
    """

    def __init__(self, width, n_out, window, depth=2):
        super().__init__()
        self.config = dict(width=int(width), n_out=int(n_out), depth=int(depth),
                           window=tuple(float(v) for v in window))
        y0, y1, g0, g1 = self.config["window"]
        self.register_buffer("shift", torch.tensor([0.5 * (y0 + y1), 0.5 * (g0 + g1)],
                                                   dtype=torch.float64))
        self.register_buffer("scale", torch.tensor([2.0 / (y1 - y0), 2.0 / (g1 - g0)],
                                                   dtype=torch.float64))
        dims = [2] + [int(width)] * int(depth)
        self.hidden = nn.ModuleList(nn.Linear(a, b, dtype=torch.float64)
                                    for a, b in zip(dims[:-1], dims[1:]))
        self.out = nn.Linear(int(width), int(n_out), dtype=torch.float64)

    def initialise(self, generator, first_layer_std=DEFAULT_FIRST_LAYER_STD):
        """First-layer weights N(0, first_layer_std^2) whatever the width, deeper hidden layers
        Glorot-normal, biases U(-1, 1), zero output.

        The first layer sets the frequencies of the features on [-1, 1]^2, so its scale must not
        shrink with the width (Glorot's sqrt(2 / (2 + width)) makes a width-1280 first layer
        nearly linear, and the wide bases, which must carry the finest error, then cannot).
        """
        with torch.no_grad():
            for i, layer in enumerate(self.hidden):
                fan_in, fan_out = layer.weight.shape[1], layer.weight.shape[0]
                std = float(first_layer_std) if i == 0 else math.sqrt(2.0 / (fan_in + fan_out))
                layer.weight.copy_(torch.randn(layer.weight.shape, generator=generator,
                                               dtype=torch.float64) * std)
                layer.bias.copy_(2.0 * torch.rand(layer.bias.shape, generator=generator,
                                                  dtype=torch.float64) - 1.0)
            self.out.weight.zero_()
            self.out.bias.zero_()
        return self

    def features(self, y, gamma, need_dy=True):
        """Hidden features with a constant appended: values (n, m + 1) and d/dy (n, m + 1) or None."""
        x = (torch.stack((y, gamma), dim=1) - self.shift) * self.scale
        h = x
        dh = None
        for i, layer in enumerate(self.hidden):
            h = torch.tanh(layer(h))
            if need_dy:
                if i == 0:
                    dh = (1.0 - h * h) * (layer.weight[:, 0] * self.scale[0])
                else:
                    dh = (1.0 - h * h) * (dh @ layer.weight.T)
        ones = torch.ones_like(h[:, :1])
        value = torch.cat((h, ones), dim=1)
        dvalue = None if dh is None else torch.cat((dh, torch.zeros_like(ones)), dim=1)
        return value, dvalue

    def coefficients(self):
        """Output layer as (n_out, m + 1): weights then bias (matching ``features``)."""
        return torch.cat((self.out.weight, self.out.bias[:, None]), dim=1)

    def set_coefficients(self, c):
        with torch.no_grad():
            self.out.weight.copy_(c[:, :-1])
            self.out.bias.copy_(c[:, -1])

    def forward(self, y, gamma, need_dy=False):
        """Values (n_out, n) and, if asked, d/dy (n_out, n)."""
        v, dv = self.features(y, gamma, need_dy)
        c = self.coefficients()
        return c @ v.T, (None if dv is None else c @ dv.T)


def feature_trace(forms, net, need_grad=True):
    """Feature traces of a network on the forms' nodes: (dpsi/dy, psi|Gamma) or (psi,)."""
    ctx = torch.enable_grad() if need_grad else torch.no_grad()
    with ctx:
        (yi, gi), bnd = forms.points()
        if forms.needs_dy:
            _, D = net.features(yi, gi, need_dy=True)
            P, _ = net.features(*bnd, need_dy=False)
            return Trace(D, P)
        V, _ = net.features(yi, gi, need_dy=False)
        return Trace(V, None)


def function_trace(forms, fn):
    """Trace of a function given as ``fn(y, gamma, need_dy) -> (value, dy)`` in numpy, shapes (ns, n)."""
    (yi, gi), bnd = forms.points()
    to = dict(device=forms.device, dtype=forms.dtype)
    if forms.needs_dy:
        _, dy = fn(yi.cpu().numpy(), gi.cpu().numpy(), True)
        vb, _ = fn(bnd[0].cpu().numpy(), bnd[1].cpu().numpy(), False)
        return Trace(torch.as_tensor(dy, **to), torch.as_tensor(vb, **to))
    v, _ = fn(yi.cpu().numpy(), gi.cpu().numpy(), False)
    return Trace(torch.as_tensor(v, **to), None)


def _solve_spd(G, r, ridge=1e-12):
    """Solve (G + ridge * mean(diag G) I) c = r by Cholesky (least-squares fallback)."""
    n = G.shape[0]
    shift = ridge * torch.clamp(torch.mean(torch.diagonal(G)), min=torch.finfo(G.dtype).tiny)
    A = G + shift * torch.eye(n, dtype=G.dtype, device=G.device)
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) == 0:
        return torch.cholesky_solve(r[:, None], L)[:, 0]
    return torch.linalg.lstsq(A.cpu(), r[:, None].cpu()).solution[:, 0].to(G.device)


def _solve_lsq(A, b, ridge=1e-20):
    """min ||A c - b||^2 + ridge ||S c||^2 by Householder QR of [A S^-1; ridge^(1/2) I] (S the
    column norms of A): the output layer without forming the Gram matrix, so singular values
    down to about ridge^(1/2) of the typical column norm are resolved instead of the normal
    equations' square root of the machine precision."""
    nrm = torch.linalg.vector_norm(A, dim=0)
    nrm = torch.where(nrm > 0, nrm, torch.ones_like(nrm))
    n = A.shape[1]
    aug = torch.cat((A / nrm, math.sqrt(ridge) * torch.eye(n, dtype=A.dtype, device=A.device)))
    Q, R = torch.linalg.qr(aug)
    rhs = Q[: A.shape[0]].T @ b
    c = torch.linalg.solve_triangular(R, rhs[:, None], upper=True)[:, 0]
    return c / nrm


# --------------------------------------------------------------------------- one basis
@dataclass
class BasisReport:
    """Training record of one basis function."""

    index: int
    width: int
    estimate: float
    epochs: int
    seconds: float
    history: list = field(default_factory=list)


def train_basis(forms, current, width, n_out, window, *, epochs=DEFAULT_EPOCHS, lr=DEFAULT_LR,
                lr_final=0.1, lsq_output=True, first_layer_std=DEFAULT_FIRST_LAYER_STD, seed=0,
                depth=2, record_every=10, output_solver=DEFAULT_OUTPUT_SOLVER):
    """Maximise (L(t) - a(current, t)) / a(t, t)^(1/2) over networks t (Eq. 23).

    Returns (network, estimate, history) with the network at the best quotient seen and
    its output layer set to the optimal least-squares coefficients when ``lsq_output``.
    """
    gen = torch.Generator().manual_seed(int(seed))
    net = BasisNetwork(width, n_out, window, depth).initialise(gen, first_layer_std)
    net = net.to(forms.device)
    defect = forms.defect(current)
    if not lsq_output:
        with torch.no_grad():
            c0 = torch.randn(net.coefficients().shape, generator=gen, dtype=torch.float64)
            net.set_coefficients(c0.to(forms.device) / math.sqrt(width))
    params = [p for n, p in net.named_parameters() if lsq_output is False or not n.startswith("out.")]
    opt = torch.optim.Adam(params, lr=lr)
    gamma = lr_final ** (1.0 / max(int(epochs), 1))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
    best, best_state, history = -math.inf, None, []

    def lsq_coefficients(ft):
        with torch.no_grad():
            fd = Trace(ft.interior.detach(), None if ft.boundary is None else ft.boundary.detach())
            if output_solver == "qr":
                return _solve_lsq(*forms.reduced(fd, defect)).reshape(n_out, -1)
            G = forms.gram(fd)
            r = forms.load(fd, defect)
            return _solve_spd(G, r).reshape(n_out, -1)

    for epoch in range(int(epochs)):
        ft = feature_trace(forms, net)
        if lsq_output:
            net.set_coefficients(lsq_coefficients(ft))
        t = forms.combine(net.coefficients(), ft)
        q = forms.quotient(current, t)
        value = float(q.detach())
        if not math.isfinite(value):
            break
        if value > best:
            best, best_state = value, copy.deepcopy(net.state_dict())
        if epoch % record_every == 0:
            history.append((epoch, value))
        opt.zero_grad(set_to_none=True)
        (-q).backward()
        opt.step()
        sched.step()
    if best_state is not None:
        net.load_state_dict(best_state)
    ft = feature_trace(forms, net, need_grad=False)
    if lsq_output:
        net.set_coefficients(lsq_coefficients(ft))
    with torch.no_grad():
        q = float(forms.quotient(current, forms.combine(net.coefficients(), ft)))
    if not math.isfinite(q):
        q = best if math.isfinite(best) else float("nan")
    history.append((int(epochs), q))
    return net, q, history


def galerkin_solve(forms, traces):
    """Coefficients c of the Galerkin solution sum_i c_i t_i: a(sum c_j t_j, t_i) = L(t_i).

    Solved as the least-squares problem min_c ||d - T sum c_i t_i||_W (the same minimiser) by
    QR of the weighted observations, with a tiny ridge so nearly dependent bases stay stable.
    """
    A = torch.stack([forms.weighted(forms.observe(t)) for t in traces], dim=1)
    return _solve_lsq(A, forms.weighted(forms.data))


def _sum_traces(traces, coefficients):
    inner = sum(c * t.interior for c, t in zip(coefficients, traces))
    bnd = None
    if traces[0].boundary is not None:
        bnd = sum(c * t.boundary for c, t in zip(coefficients, traces))
    return Trace(inner, bnd)


# --------------------------------------------------------------------------- initial guess
class SplineField:
    """A fixed field s(y, gamma) (ns components) as bicubic splines: the initial approximation sigma_0.

    Built by sampling any ``evaluate(y, gamma) -> (ns, *shape)`` on a uniform grid, so a
    coarse FE solution (or a previous GNN result) becomes a self-contained part of the file.
    """

    def __init__(self, y, gamma, values):
        from scipy.interpolate import RectBivariateSpline

        self.y = np.asarray(y, dtype=float)
        self.gamma = np.asarray(gamma, dtype=float)
        self.values = np.asarray(values, dtype=float)
        self.splines = [RectBivariateSpline(self.y, self.gamma, v, kx=3, ky=3, s=0)
                        for v in self.values]

    @classmethod
    def sample(cls, fn, window, shape=(241, 121), ns=1):
        y0, y1, g0, g1 = window
        ys, gs = np.linspace(y0, y1, shape[0]), np.linspace(g0, g1, shape[1])
        Y, G = np.meshgrid(ys, gs, indexing="ij")
        return cls(ys, gs, np.asarray(fn(Y, G), dtype=float).reshape(ns, *Y.shape))

    def __call__(self, y, gamma, need_dy=False):
        """Values (ns, *shape) and d/dy (or None)."""
        y = np.asarray(y, dtype=float)
        gamma = np.broadcast_to(np.asarray(gamma, dtype=float), y.shape)
        yc = np.clip(y.ravel(), self.y[0], self.y[-1])
        gc = np.clip(gamma.ravel(), self.gamma[0], self.gamma[-1])
        shape = (len(self.splines),) + y.shape
        v = np.stack([s.ev(yc, gc) for s in self.splines]).reshape(shape)
        d = np.stack([s.ev(yc, gc, dx=1) for s in self.splines]).reshape(shape) if need_dy else None
        return v, d

    def evaluate(self, y, gamma):
        return self(y, gamma)[0]

    def state(self):
        return dict(y=torch.as_tensor(self.y), gamma=torch.as_tensor(self.gamma),
                    values=torch.as_tensor(self.values))

    @classmethod
    def from_state(cls, state):
        return cls(state["y"].numpy(), state["gamma"].numpy(), state["values"].numpy())


# --------------------------------------------------------------------------- result
class GNNResult:
    """A trained GNN: sum_i c_i phi_i (+ c_0 sigma_0), evaluable anywhere, saved self-contained.

    Attributes: ``species``, ``window``, ``estimates`` (eta_i, the estimate of
    ||sigma - sigma_{i-1}||_a, i = 1..n), ``errors`` (energy errors ||sigma - sigma_i||_a,
    i = 0..n, on the training quadrature, from the data defect), ``report`` (per-basis
    records and settings).
    """

    def __init__(self, networks, coefficients, *, species, window, init=None, estimates=(),
                 errors=(), report=None, kind="recovery"):
        self.networks = list(networks)
        self.coefficients = torch.as_tensor(coefficients, dtype=torch.float64).cpu()
        self.species = tuple(species)
        self.window = tuple(float(v) for v in window)
        self.init = init
        self.estimates = [float(e) for e in estimates]
        self.errors = [float(e) for e in errors]
        self.report = dict(report or {})
        self.kind = kind

    @property
    def n_bases(self):
        return len(self.networks)

    def _terms(self, y, gamma, need_dy):
        yt = torch.tensor(np.ravel(y), dtype=torch.float64)
        gt = torch.tensor(np.ravel(gamma), dtype=torch.float64)
        vals, dys = [], []
        if self.init is not None:
            v, d = self.init(np.ravel(y), np.ravel(gamma), need_dy)
            vals.append(torch.as_tensor(v))
            dys.append(None if d is None else torch.as_tensor(d))
        with torch.no_grad():
            for net in self.networks:
                net = net.cpu()
                v, d = net(yt, gt, need_dy)
                vals.append(v)
                dys.append(d)
        return vals, dys

    def evaluate(self, y, gamma, dy=False):
        """sigma(y, gamma) as (ns, *y.shape); with ``dy=True`` also d sigma/dy."""
        y = np.asarray(y, dtype=float)
        gamma = np.broadcast_to(np.asarray(gamma, dtype=float), y.shape)
        vals, dys = self._terms(y, gamma, dy)
        c = self.coefficients
        shape = (len(self.species),) + y.shape
        v = sum(ci * vi for ci, vi in zip(c, vals)).numpy().reshape(shape)
        if not dy:
            return v
        d = sum(ci * di for ci, di in zip(c, dys)).numpy().reshape(shape)
        return v, d

    def flux(self, problem, y, gamma):
        """Flux implied by the recovered stress, j_a = k_a sum_b E[a, b] d sigma_b/dy (Eq. 21)."""
        _, d = self.evaluate(y, gamma, dy=True)
        E = np.asarray(problem.coupling, dtype=float)
        k = np.asarray(problem.k(np.asarray(y, float), np.broadcast_to(gamma, np.shape(y))))
        return k * np.einsum("ab,b...->a...", E, d)

    def save(self, path):
        """Write constructor arguments, state dicts, coefficients and records (torch.save)."""
        state = dict(
            format=FORMAT, version=VERSION, kind=self.kind, species=list(self.species),
            window=list(self.window),
            networks=[dict(config=dict(net.config, window=list(net.config["window"])),
                           state={k: v.cpu() for k, v in net.state_dict().items()})
                      for net in self.networks],
            coefficients=self.coefficients, estimates=self.estimates, errors=self.errors,
            init=None if self.init is None else self.init.state(),
            report=plain(self.report))
        with atomic_path(path) as tmp:
            torch.save(state, tmp)

    @classmethod
    def load(cls, path):
        """Rebuild a saved result; evaluation needs no retraining (CPU). The archive's sizes are checked
        before anything is inflated (inverse.archive); a file that is not one is a one-line ValueError."""
        from .archive import archive_problem

        problem = archive_problem(path)
        if problem:
            raise ValueError(f"{path}: not a readable suspflow GNN file: {problem}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise ValueError(f"{path}: not a readable suspflow GNN file ({str(exc).splitlines()[0][:200]})") from None
        if not isinstance(state, dict) or state.get("format") != FORMAT:
            raise ValueError(f"{path}: not a suspflow GNN file")
        nets = []
        for entry in state["networks"]:
            cfg = entry["config"]
            net = BasisNetwork(cfg["width"], cfg["n_out"], cfg["window"], cfg["depth"])
            net.load_state_dict(entry["state"])
            nets.append(net)
        init = None if state["init"] is None else SplineField.from_state(state["init"])
        return cls(nets, state["coefficients"], species=state["species"], window=state["window"],
                   init=init, estimates=state["estimates"], errors=state["errors"],
                   report=state["report"], kind=state["kind"])


# --------------------------------------------------------------------------- the solver
@dataclass(frozen=True)
class Schedule:
    """The training schedule of :func:`galerkin_neural_network`: how many bases, their widths
    (``widths``, else width0 * 2^(i-1)), the Adam epochs per basis (an int or one per basis),
    learning rate ``lr`` decayed to ``lr * lr_final``, the output layer by least squares
    (``lsq_output``, with ``output_solver``), the first layer's initial standard deviation, the seed."""

    n_bases: int = 7
    width0: int = 20
    widths: tuple | None = None
    epochs: int | tuple = DEFAULT_EPOCHS
    lr: float = DEFAULT_LR
    lr_final: float = 0.1
    lsq_output: bool = True
    first_layer_std: float = DEFAULT_FIRST_LAYER_STD
    output_solver: str = DEFAULT_OUTPUT_SOLVER
    seed: int = 0

    def per_basis(self):
        """(widths, epochs), one per basis, or ValueError naming what does not fit."""
        if self.output_solver not in OUTPUT_SOLVERS:
            raise ValueError(f"output_solver {self.output_solver!r}: choose one of {', '.join(OUTPUT_SOLVERS)}")
        n_bases = self.n_bases
        widths = list(self.widths) if self.widths is not None else [self.width0 * 2 ** i for i in range(n_bases)]
        if len(widths) != n_bases:
            raise ValueError(f"{len(widths)} widths given for {n_bases} bases")
        epochs = [int(self.epochs)] * n_bases if np.ndim(self.epochs) == 0 else [int(e) for e in self.epochs]
        if len(epochs) != n_bases:
            raise ValueError(f"{len(epochs)} epoch budgets given for {n_bases} bases")
        return widths, epochs


class _Errors:
    """Energy errors of sums of traces on some forms, and relative L2 errors against ``exact`` on the
    validation nodes (NaN where there is nothing to measure on)."""

    def __init__(self, validation, exact, n_out):
        self.vq = None if validation is None else validation.quadrature
        self.exact = None
        if exact is not None and self.vq is not None:
            self.exact = np.asarray(exact(self.vq.y, self.vq.gamma), dtype=float).reshape(n_out, -1)
        self.n_out = n_out

    @staticmethod
    def energy(ts, cs, fm):
        if fm is None:
            return float("nan")
        cur = _sum_traces(ts, cs) if ts else None
        return float(fm.energy_error(cur))

    def rel_l2(self, res):
        if self.exact is None:
            return float("nan")
        s = res.evaluate(self.vq.y, self.vq.gamma).reshape(self.n_out, -1)
        w = self.vq.weights
        return float(np.sqrt(np.sum(w * (s - self.exact) ** 2) / np.sum(w * self.exact ** 2)))


def galerkin_neural_network(forms, window, n_out, schedule=None, *, init=None, progress=None, stop=None,
                            species=("all",), kind="recovery", validation=None, exact=None, **fields):
    """Basis-by-basis GNN on any least-squares forms (RecoveryForms, L2Forms).

    ``schedule``: a :class:`Schedule` (default: its defaults); keywords of its fields (n_bases,
    width0, widths, epochs, lr, lr_final, lsq_output, first_layer_std, output_solver, seed) replace
    its values. ``init`` a SplineField sigma_0 or None (sigma_0 = 0); ``validation`` optional forms on a
    finer quadrature on which the energy error of each sigma_i is also measured; ``exact``
    optional exact-solution callable (y, gamma) -> (ns, *shape) for relative L2 errors on the
    validation nodes. ``progress(info)`` is called after each basis with a dict.
    ``stop(record)`` (optional) is asked after each basis and ends the training early when it
    returns True (e.g. once the error meets a tolerance or the noise level of the data).
    ``output_solver``: "qr" (least squares on the weighted feature matrix, default) or
    "cholesky" (normal equations with a 1e-12 ridge) for the output layer with ``lsq_output``.
    """
    sched = replace(schedule or Schedule(), **fields)
    widths, epochs = sched.per_basis()
    traces, vtraces, nets = [], [], []
    if init is not None:
        traces.append(function_trace(forms, init))
        if validation is not None:
            vtraces.append(function_trace(validation, init))
    zero = Trace(torch.zeros_like(forms.data.interior),
                 None if forms.data.boundary is None else torch.zeros_like(forms.data.boundary))
    coeffs = galerkin_solve(forms, traces) if traces else torch.zeros(0, dtype=forms.dtype)
    current = _sum_traces(traces, coeffs) if traces else zero
    check = _Errors(validation, exact, n_out)
    records = []
    errors = [check.energy(traces, coeffs, forms)]
    verrors = [check.energy(vtraces, coeffs, validation)]
    t_start = time.perf_counter()
    stopped = None
    for i, width in enumerate(widths):
        t0 = time.perf_counter()
        net, eta, hist = train_basis(forms, current, width, n_out, window, epochs=epochs[i], lr=sched.lr,
                                     lr_final=sched.lr_final, lsq_output=sched.lsq_output,
                                     first_layer_std=sched.first_layer_std, output_solver=sched.output_solver,
                                     seed=int(sched.seed) * 1000 + i)
        _append_basis(forms, validation, net, traces, vtraces)
        nets.append(net.cpu())
        coeffs = galerkin_solve(forms, traces)
        current = _sum_traces(traces, coeffs)
        errors.append(check.energy(traces, coeffs, forms))
        verrors.append(check.energy(vtraces, coeffs, validation))
        seconds = time.perf_counter() - t0
        partial = GNNResult(nets, coeffs, species=species, window=window, init=init, kind=kind)
        rec = dict(basis=i + 1, width=int(width), epochs=epochs[i], estimate=eta,
                   error_before=errors[i], error_after=errors[i + 1],
                   error_before_validation=verrors[i], error_after_validation=verrors[i + 1],
                   ratio=eta / errors[i] if errors[i] > 0 else float("nan"),
                   rel_energy_error=errors[i + 1] / errors[0] if errors[0] > 0 else float("nan"),
                   rel_l2=check.rel_l2(partial), seconds=seconds, history=hist)
        records.append(rec)
        if progress is not None:
            progress(dict(rec, n_bases=sched.n_bases))
        if stop is not None and stop(rec):
            stopped = i + 1
            break
    report = _report(sched, widths, epochs, forms, check.vq, records, stopped)
    report.update(errors_validation=verrors, seconds=time.perf_counter() - t_start)
    return GNNResult(nets, coeffs, species=species, window=window, init=init,
                     estimates=[r["estimate"] for r in records], errors=errors, report=report,
                     kind=kind)


def _append_basis(forms, validation, net, traces, vtraces):
    """Append the trace of a trained basis ``net`` on the forms (and on the validation forms)."""
    with torch.no_grad():
        ft = feature_trace(forms, net, need_grad=False)
        traces.append(forms.combine(net.coefficients(), ft))
        if validation is not None:
            vtraces.append(validation.combine(net.coefficients(),
                                              feature_trace(validation, net, need_grad=False)))


def _report(sched, widths, epochs, forms, vq, records, stopped):
    """The report of a training: the per-basis records, where it stopped, the settings."""
    n_bases = sched.n_bases
    return dict(bases=records, stopped=dict(
        bases=len(records), of=n_bases, early=stopped is not None and stopped < n_bases,
        rel_energy_error=records[-1]["rel_energy_error"] if records else float("nan")), settings=dict(
        n_bases=n_bases, widths=widths, epochs=epochs, lr=sched.lr, lr_final=sched.lr_final,
        lsq_output=sched.lsq_output, first_layer_std=sched.first_layer_std, output_solver=sched.output_solver,
        seed=sched.seed, device=str(forms.device), quadrature=list(forms.quadrature.shape or ()),
        validation=list(vq.shape or ()) if vq is not None else None))


def _device(device):
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} asked for but CUDA is not available here")
    return torch.device(device)


_GNN = GNNSettings()


def relative_energy_stop(tol):
    """``stop`` callback of galerkin_neural_network: True once the relative energy error meets ``tol``."""
    def stop(rec):
        return tol > 0 and np.isfinite(rec["rel_energy_error"]) and rec["rel_energy_error"] <= tol
    return stop


def recover_gnn(problem, n_bases=_GNN.n_bases, width0=_GNN.width0, quadrature=_GNN.quadrature,
                epochs=_GNN.epochs, seed=_GNN.seed, device=_GNN.device, init=None, progress=None, *,
                tol=_GNN.tol, widths=None, lr=DEFAULT_LR,
                lr_final=0.1, lsq_output=True, first_layer_std=DEFAULT_FIRST_LAYER_STD,
                output_solver=DEFAULT_OUTPUT_SOLVER,
                validation=VALIDATION_SHAPE):
    """Recover sigma_22 (per species) of a RecoveryProblem with a Galerkin neural network.

    quadrature: (ny, ngamma) Gauss-Legendre training rule or 'NYxNG'; validation: the finer
    rule (or None) on which energy and exact errors are measured; init: None (sigma_0 = 0)
    or any object with ``evaluate(y, gamma)`` / callable (y, gamma) -> (ns, *shape), e.g. a
    coarse FE solution, sampled into bicubic splines. tol: stop adding bases once the relative
    energy error of the current sum meets it (0: all n_bases). Returns a GNNResult whose report
    says where it stopped (``report["stopped"]``).
    """
    dev = _device(device)
    torch.manual_seed(int(seed))
    window = tuple(float(v) for v in problem.window)
    ns = len(problem.species)
    forms = RecoveryForms(problem, tensor_gauss_legendre(window, parse_shape(quadrature)), dev)
    vforms = None
    if validation is not None:
        vforms = RecoveryForms(problem, tensor_gauss_legendre(window, parse_shape(validation)), dev)
    spline = _as_spline(init, window, ns)
    exact = getattr(problem, "exact", None)
    schedule = Schedule(n_bases=n_bases, width0=width0, widths=widths, epochs=epochs, lr=lr, lr_final=lr_final,
                        lsq_output=lsq_output, first_layer_std=first_layer_std, output_solver=output_solver,
                        seed=seed)
    return galerkin_neural_network(
        forms, window, ns, schedule, init=spline, progress=progress, species=problem.species, kind="recovery",
        validation=vforms, exact=exact if callable(exact) else None, stop=relative_energy_stop(tol))


def _as_spline(init, window, ns):
    if init is None or isinstance(init, SplineField):
        return init
    fn = init.evaluate if hasattr(init, "evaluate") else init
    return SplineField.sample(fn, window, ns=ns)
