"""Forward suspension balance model of the channel (docs/physics.md section 4).

Half channel (symmetry at y = h) or the full gap, y from the lower wall, a = 1, mu = 1:

    mixture momentum   eta_s(phi) gdot = f_D (h - y)
    normal stress      Sigma_22 = -lambda_2 eta_n(phi) (|gdot| + gdot_NL),  gdot_NL = xi a U_max / h^2
    phase split        Sigma_22,i = (phi_i / phi) Sigma_22                        (bidisperse)
    migration flux     j_a = (2 a_a^2 / 9) f_a (dSigma_22,a/dy + eps_ab dSigma_22,b/dy)   (Eqs. 10, 21)
    conservation       d phi_a / d gamma = -(h / U_z) dj_a/dy,   j_a = 0 at walls (and y = h)

with U_z = int phi u_z / int phi the bulk particle velocity, so that d gamma = U_z dt / h.

Discretisation (docs/sbm.md gives the reasons):

- y: continuous Lagrange elements P1/P2/P3 (scikit-fem; P3 with equispaced nodes, defined
  here) in the weak form M dPhi/dgamma = (h/U_z) int j dv/dy dy, which has the no-flux
  walls as its natural condition.  Sigma_22,i is represented by its nodal interpolant in the
  same space (a group-finite-element formulation), so j needs only the closures, not their
  derivatives.  The test function v = 1 lies in the space and its gradient is zero, hence
  d/dgamma int phi_a = 0 exactly for every iterate: species volume is conserved to round-off
  by construction.
- gamma: stiffly accurate, L-stable ESDIRK (Kennedy-Carpenter ESDIRK3(2)4L[2]SA, the default,
  or ESDIRK4(3)6L[2]SA, or TR-BDF2 with its 3rd-order companion) with an embedded max-norm
  error estimate on phi and a step controller.  Each stage is a simplified Newton solve: the
  Jacobian of the local terms (analytic closure derivatives for the monodisperse
  Morris-Boulay closure, central differences otherwise) is assembled into LAPACK band storage,
  the dependences on U_max (through gdot_NL) and on 1/U_z enter as exact rank-one terms
  (Woodbury); it is evaluated at the first stage's starting guess and kept for the next step
  while Newton contracts fast, with one band LU per step.  Starting guesses extrapolate the
  previous step and the earlier stages; stage derivatives come from the stage equations.
  Output strains are reached by cubic Hermite dense output, which preserves the conserved
  volumes.  ``integrate(..., steps=...)`` replays a step sequence (finite-difference
  sensitivities).

Layout: the problem (parameters, closures, discretisation, residual, Jacobian, evaluation) is
continuum.sbm_problem, its time stepper continuum.sbm_stepper; this module joins them
(ChannelSBM) and is the import point of the public names.
"""

from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np

from . import closures
from .sbm_problem import (COEFFICIENT_MAX, DOMAINS, KINDS, METHODS, SPECIES_BI, SPECIES_MONO, SBMError,
                          SBMNumerics, SBMParams, SBMProblem, SBMSolveError, SolveStats, lagrange_line_element)
from .sbm_stepper import NEWTON_MAXIT, REUSE_RATE, TABLEAUX, StrainStepper, Tableau

__all__ = ["COEFFICIENT_MAX", "DOMAINS", "KINDS", "METHODS", "NEWTON_MAXIT", "REUSE_RATE", "SPECIES_BI",
           "SPECIES_MONO", "TABLEAUX", "ChannelSBM", "SBMError", "SBMNumerics", "SBMParams", "SBMProblem",
           "SBMSolveError", "SolveStats", "StrainStepper", "Tableau", "default_y", "lagrange_line_element",
           "solve_forward", "to_profiles"]


class ChannelSBM(StrainStepper, SBMProblem):
    """The discretised forward problem (continuum.sbm_problem) with its time stepper in strain
    (continuum.sbm_stepper), one instance per run: ``integrate``, then ``fields`` of the states."""

    def __init__(self, params: SBMParams, numerics: SBMNumerics = SBMNumerics()):
        super().__init__(params, numerics)
        self.tableau = TABLEAUX[self.num.method]


# =========================================================================== library entry
def default_y(H_y, n=201):
    return np.linspace(0.0, H_y, n)


def solve_forward(params: SBMParams | None = None, numerics: SBMNumerics | None = None, *,
                  y=None, gamma=None, progress=False, steps=None, **overrides):
    """Integrate the forward SBM from the uniform state and return Profiles on the (y, gamma) grid.

    ``overrides`` are SBMParams or SBMNumerics fields (e.g. ``phi_B=0.45, n_y=128``).
    y defaults to 201 points across [0, H_y]; gamma to 0, 1, ..., 400 (41 values).
    ``steps`` replays a step sequence (``ChannelSBM.integrate``); the steps taken are in
    ``attrs["step_history"]``.
    """
    from .profiles import Profiles

    params = params or SBMParams()
    numerics = numerics or SBMNumerics()
    nkeys = set(SBMNumerics.__dataclass_fields__)
    pkeys = (set(SBMParams.__dataclass_fields__) | set(closures.parameters())) - {"extra"}
    unknown = set(overrides) - pkeys - nkeys
    if unknown:
        raise SBMError(f"sbm: unknown parameter(s) {', '.join(sorted(unknown))}")
    params = params.with_values(**{k: v for k, v in overrides.items() if k in pkeys})
    numerics = replace(numerics, **{k: v for k, v in overrides.items() if k in nkeys})
    params.validate()
    numerics.validate()
    y = default_y(params.H_y) if y is None else np.asarray(y, dtype=float)
    gamma = np.linspace(0.0, 400.0, 41) if gamma is None else np.asarray(gamma, dtype=float)
    solver = ChannelSBM(params, numerics)
    states, times, _ = solver.integrate(gamma, progress=progress, steps=steps)
    return to_profiles(solver, states, times, y, gamma)


def to_profiles(solver: ChannelSBM, states, times, y, gamma):
    """Pack integrated states into Profiles (fields per species, scalar series in attrs)."""
    from .profiles import Profiles

    p = solver.params
    per = [solver.fields(x, y) for x in states]
    names = per[0][0].keys()
    fields = {sp_name: {f: np.stack([pp[0][sp_name][f] for pp in per], axis=1) for f in per[0][0][sp_name]}
              for sp_name in names}
    attrs = {k: v for k, v in asdict(p).items() if v is not None and k != "extra"}
    attrs.update(p.extra)
    attrs.update({f"num_{k}": v for k, v in asdict(solver.num).items()})
    attrs["num_newton_tol"] = solver.num.newton_tolerance
    attrs.update(source="sbm", sigma_w=p.f_D * p.h, radius_large=1.0, phi_B=p.phi_B, H_y=p.H_y, f_D=p.f_D,
                 bulk_velocity=[pp[1]["U_z"] for pp in per], centreline_velocity=[pp[1]["U_max"] for pp in per],
                 gdot_nl=[pp[1]["gdot_nl"] for pp in per], time=[float(t) for t in times],
                 volumes=[solver.volumes(x).tolist() for x in states],
                 stats=asdict(solver.stats), step_history=[float(d) for d in solver.step_history])
    if p.bidisperse:
        attrs["radius_small"] = p.lam
        attrs["lambda"] = attrs.pop("lam")
    else:
        for k in ("lam", "beta", "eps_ab", "eps_ba", "phi_mono_c", "packing_c"):
            attrs.pop(k, None)
    return Profiles(y, gamma, fields, attrs)
