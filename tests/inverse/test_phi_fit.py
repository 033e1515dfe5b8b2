"""phi^GNN: the L2 fit of volume-fraction data, and its use as the smooth phi of the recovery."""

import numpy as np
import torch

from continuum import closures
from continuum.manufactured import manufactured_problem, phi_exact
from inverse.gnn import recover_gnn
from inverse.phi_fit import fit_phi, smooth_phi_problem

torch.set_num_threads(1)


def test_phi_fit_error_falls_and_estimate_bounds_it():
    y, g = np.linspace(5, 35, 41), np.linspace(20, 200, 31)
    Y, G = np.meshgrid(y, g, indexing="ij")
    phi = phi_exact("all", Y, G)
    res = fit_phi(y, g, phi, n_bases=3, epochs=150, species=("all",))
    assert all(b < a for a, b in zip(res.errors[:-1], res.errors[1:]))
    for r in res.report["bases"]:
        assert r["estimate"] <= r["error_before"] * (1 + 1e-10)
    Yt, Gt = np.meshgrid(np.linspace(6, 34, 13), np.linspace(25, 195, 7), indexing="ij")
    assert np.max(np.abs(res.evaluate(Yt, Gt)[0] - phi_exact("all", Yt, Gt))) < 2e-3
    # the fitted phi drives the recovery
    problem = smooth_phi_problem(
        manufactured_problem("mono"), res,
        lambda p: closures.mobility_prefactor(1.0) * closures.hindrance_richardson_zaki(p))
    k_true = manufactured_problem("mono").k(Yt, Gt)
    assert np.max(np.abs(problem.k(Yt, Gt) / k_true - 1)) < 2e-2
    rec = recover_gnn(problem, n_bases=1, quadrature=(32, 16), epochs=100, validation=None)
    assert rec.errors[1] < 1e-3 * rec.errors[0]
