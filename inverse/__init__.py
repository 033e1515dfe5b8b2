"""inverse: torch methods on the continuum problems.

- ``inverse.quadrature``: Gauss-Legendre tensor rules on the recovery window (training 256 x 128,
  validation 384 x 192), composite and trapezoid rules.
- ``inverse.forms``: the least-squares forms a(s, t), L(t) of the stress recovery and of the
  L2 fit, written once in torch (checked against the scikit-fem assembly).
- ``inverse.gnn``: Galerkin neural networks, ``recover_gnn(problem, ...) -> GNNResult``.
- ``inverse.phi_fit``: phi^GNN, ``fit_phi(y, gamma, phi, ...)``, and the paper's phi^GNN route for
  Eq. 22, ``flux_from_phi_gnn``.
- ``inverse.calibration``: the balance model's closure parameters fitted to profiles, ``calibrate``.
- ``inverse.mor``: MOR-Physics operator learning u_z -> sigma22 (Eqs. 19-20), ``train``, ``MORModel``;
  its settings (no torch) in ``inverse.mor_settings``.
"""
