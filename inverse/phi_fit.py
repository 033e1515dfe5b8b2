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
