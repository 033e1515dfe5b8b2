"""phi^GNN: Galerkin-neural-network L2 fit of volume-fraction data (paper Fig. 15).

a(u, v) = (u, v)_Omega, L(v) = (phi_data, v)_Omega, with the same basis-by-basis
machinery as the stress recovery (inverse.gnn). Gridded data are used at their
own points with tensor trapezoid weights (no interpolation of the data), so
the estimate eta_i bounds the discrete L2 error ||phi_data - phi_{i-1}||.
The fitted phi is smooth and can replace the data's phi in the recovery
(``smooth_phi_problem``).
"""

from __future__ import annotations

import numpy as np

from continuum.conservation import STRAIN_SCALE

from .forms import L2Forms
from .gnn import galerkin_neural_network
from .quadrature import trapezoid_grid


def fit_phi(y, gamma, phi, *, window=None, n_bases=4, width0=20, widths=None, epochs=300,
            seed=0, device="cpu", lr=1e-2, lsq_output=True, progress=None, species=None):
    """Fit phi data on a (y, gamma) grid; phi of shape (ny, ng) or (ns, ny, ng). Returns a GNNResult.

    ``window`` (y0, y1, g0, g1) restricts the fit to the grid points inside it (default: all).
    """
    y = np.asarray(y, dtype=float)
    gamma = np.asarray(gamma, dtype=float)
    phi = np.asarray(phi, dtype=float)
    if phi.ndim == 2:
        phi = phi[None]
    if window is not None:
        iy = (y >= window[0] - 1e-12) & (y <= window[1] + 1e-12)
        ig = (gamma >= window[2] - 1e-12) & (gamma <= window[3] + 1e-12)
        y, gamma, phi = y[iy], gamma[ig], phi[:, iy][:, :, ig]
    win = (y[0], y[-1], gamma[0], gamma[-1])
    quad = trapezoid_grid(y, gamma)
    forms = L2Forms(quad, phi.reshape(phi.shape[0], -1), device=device)
    species = tuple(species) if species is not None else tuple(f"phi{i}" for i in range(len(phi)))
    return galerkin_neural_network(forms, win, phi.shape[0], n_bases=n_bases, width0=width0,
                                   widths=widths, epochs=epochs, lr=lr, lsq_output=lsq_output,
                                   seed=seed, progress=progress, species=species, kind="l2")


def smooth_phi_problem(problem, phi_fit, k_of_phi):
    """A copy of a RecoveryProblem whose mobility uses the fitted phi: k(y, g) = k_of_phi(phi^GNN(y, g)).

    ``k_of_phi(phi) -> (ns, *shape)`` maps the fitted volume fractions (ns_fit, *shape) to
    the mobilities 2 a_a^2 f_a / (9 mu), e.g. through continuum.closures.
    """
    import dataclasses

    def k(y, gamma):
        y = np.asarray(y, dtype=float)
        return np.asarray(k_of_phi(phi_fit.evaluate(y, np.broadcast_to(gamma, y.shape))))

    return dataclasses.replace(problem, k=k)


def value_and_strain_derivative(res, y, s):
    """phi^GNN and its derivative in the second input (autograd), both (ns, *y.shape)."""
    import torch

    y = np.asarray(y, dtype=float)
    s = np.broadcast_to(np.asarray(s, dtype=float), y.shape)
    yt = torch.tensor(y.ravel(), dtype=torch.float64)
    st = torch.tensor(s.ravel(), dtype=torch.float64, requires_grad=True)
    c = res.coefficients
    with torch.enable_grad():
        total = sum(ci * net.cpu()(yt, st)[0] for ci, net in zip(c, res.networks))
        if res.init is not None:
            raise ValueError("phi^GNN with an initial field is not supported here")
        grads = [torch.autograd.grad(total[a].sum(), st, retain_graph=True)[0] for a in range(total.shape[0])]
    shape = (total.shape[0],) + y.shape
    return total.detach().numpy().reshape(shape), torch.stack(grads).numpy().reshape(shape)


def flux_from_phi_gnn(y, gamma, phi, *, H_y, bulk_velocity, anchor="auto", symmetric=True, symmetrize=None,
                      noise=None, strain_variable="log", strain_scale=STRAIN_SCALE, max_bases=6, width0=20, epochs=300,
                      seed=0, device="cpu", discrepancy=1.0, progress=None, prior=None,
                      wall_reach=None):
    """Eq. 22 by the paper's route: fit phi by a Galerkin network (phi^GNN, Fig. 15), differentiate it.

    phi^GNN is the L2 fit of the data in (y, s), s the strain coordinate of
    ``continuum.conservation.strain_coordinate``; bases are added until the fit's residual
    falls to ``discrepancy`` times the noise level (Morozov's discrepancy principle, the
    noise estimated from the data unless given) or ``max_bases`` is reached. d phi^GNN/d gamma
    comes from automatic differentiation; the y-integral from the anchor is the same as for
    the spline smoother. Returns a continuum.conservation.PhiFlux (info also holds the
    GNN's per-basis record).
    """
    from continuum import conservation as cons
    from continuum.smoothing import NoiseModel, estimate_noise

    y = np.asarray(y, dtype=float)
    gamma = np.asarray(gamma, dtype=float)
    phi = np.asarray(phi, dtype=float)
    if phi.shape != (y.size, gamma.size):
        raise cons.FluxError(f"phi has shape {phi.shape}, the grid needs {(y.size, gamma.size)}")
    if not np.all(np.isfinite(phi)):
        raise cons.FluxError("phi has NaN or inf values")
    U = np.broadcast_to(np.asarray(bulk_velocity, dtype=float), gamma.shape)
    H = float(H_y)
    kw = {} if wall_reach is None else {"wall_reach": wall_reach}
    anchor = cons.resolve_anchor(y, H, anchor, symmetric, **kw)
    Sym = cons.mirror_operator(y, H) if symmetric else None
    if symmetrize is None:
        symmetrize = anchor == "symmetry" and Sym is not None
    if symmetrize and Sym is None:
        raise cons.FluxError("symmetrize: the mirror image of the data leaves the data; allowed: symmetrize = false")
    base_phi = base_flux = 0.0
    if prior is not None:
        base_phi, base_flux = (np.asarray(a, dtype=float) for a in prior)
    D = phi - base_phi
    model = noise if isinstance(noise, NoiseModel) else estimate_noise(y, gamma, D)
    if symmetrize:
        D = Sym @ D
    s, ds = cons.strain_coordinate(gamma, strain_variable, strain_scale)
    quad = trapezoid_grid(y, s)
    # noise left after mirror averaging: rms of the averaging operator's rows
    shrink = float(np.sqrt(np.mean(np.sum(Sym**2, axis=1)))) if symmetrize else 1.0
    level = discrepancy * model.rms * shrink * np.sqrt(quad.weights.sum())
    forms = L2Forms(quad, D.reshape(1, -1), device=device)

    def stop(rec):
        return rec["error_after"] <= level

    res = galerkin_neural_network(forms, (y[0], y[-1], s[0], s[-1]), 1, n_bases=max_bases, width0=width0,
                                  epochs=epochs, seed=seed, progress=progress, stop=stop,
                                  species=("phi",), kind="l2")
    Y, S = np.meshgrid(y, s, indexing="ij")
    val, dval = value_and_strain_derivative(res, Y, S)
    W = cons.mass_operator(y, H, anchor)
    dM = W @ (dval[0] * ds[None, :])
    flux = (U / (0.5 * H))[None, :] * dM + base_flux
    errs = [float(e) for e in res.errors]
    info = {"anchor": anchor, "symmetrized": bool(symmetrize), "smoother": "gnn",
            "strain_variable": strain_variable, "noise": model.describe(), "noise_rms": model.rms,
            "route": "model-regularised (calibrated model as prior)" if prior is not None else "data-driven",
            "n_bases": res.n_bases, "fit_residuals": errs, "noise_level": float(level),
            "stopped": "discrepancy" if errs[-1] <= level else f"max_bases {max_bases}"}
    return cons.PhiFlux(flux, val[0] + base_phi, info)
