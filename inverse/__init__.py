"""inverse: torch methods on the continuum problems.

- ``inverse.quadrature``: Gauss-Legendre tensor rules on the recovery window (training 256 x 128,
  validation 384 x 192), composite and trapezoid rules.
- ``inverse.forms``: the least-squares forms a(s, t), L(t) of the stress recovery and of the
  L2 fit, written once in torch (checked against the scikit-fem assembly).
- ``inverse.gnn``: Galerkin neural networks, ``recover_gnn(problem, ...) -> GNNResult``.
- ``inverse.phi_fit``: phi^GNN, ``fit_phi(y, gamma, phi, ...)``.
"""
