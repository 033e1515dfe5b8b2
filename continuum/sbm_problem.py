"""The forward suspension balance model of the channel as a discretised problem (docs/physics.md section 4).

The physical system and its closures (SBMParams, the closures looked up in
continuum.closures), the discretisation (SBMNumerics; continuous Lagrange elements in y,
the group-finite-element stress), the residual F(Phi) of M dPhi/dgamma = F and its
Jacobian (element matrices in LAPACK band storage plus the rank-one terms of U_max and
1/U_z), and the evaluation of a state (probes, velocity, profile fields). The time
stepper in strain is continuum.sbm_stepper; continuum.sbm joins both (ChannelSBM) and is
the import point of the public names.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

from . import closures
from .settings import first_bad, setting, system_setting

SPECIES_MONO = ("all",)
SPECIES_BI = ("large", "small")
KINDS = ("monodisperse", "bidisperse")
DOMAINS = ("half", "full")
METHODS = ("esdirk3", "trbdf2", "esdirk4")


class SBMError(ValueError):
    """An impossible or inconsistent forward-model request; the message is one line.

    ``key``, ``value`` and ``allowed`` name the offending parameter when there is one.
    """

    def __init__(self, message, key=None, value=None, allowed=None):
        super().__init__(message)
        self.key, self.value, self.allowed = key, value, allowed


class SBMSolveError(RuntimeError):
    """The time integration could not continue (step size underflow, jamming)."""


# =========================================================================== model
COEFFICIENT_MAX = closures.COEFFICIENT_MAX

@dataclass(frozen=True)
class SBMParams:
    """Physical system and closures of the forward model (defaults: docs/physics.md section 4).

    phi_m and K_n default to the chosen closure's values (0.68 / 0.75 Morris-Boulay,
    0.585 / 1 Boyer). For bidisperse suspensions the maximum packing in eta_s, eta_n
    is Eq. 18 (phi_mono_c, packing_c) instead of phi_m. The hindrance defaults to
    Richardson-Zaki (monodisperse) and Shauly (bidisperse). The closure and hindrance are
    looked up by name in continuum.closures (their parameters' bounds live there);
    ``extra`` holds the parameters of registered closures that are no field here, as
    sorted (name, value) pairs (``with_values`` puts them there).
    """

    kind: str = system_setting("kind")
    H_y: float = system_setting("H_y")
    f_D: float = system_setting("f_D", lo_open=True)
    phi_B: float = system_setting("phi_B", lo_open=True)
    lam: float = system_setting("lam")
    beta: float = system_setting("beta")
    closure: str = setting("morris-boulay", "closure of the particle stress (docs/physics.md section 4)",
                           choices=closures.CLOSURES)
    phi_m: float | None = closures.PHI_M_PARAMETER.setting(None, "maximum packing (monodisperse)",
                                                           none="0.68 Morris-Boulay, 0.585 Boyer")
    K_s: float = closures.K_S_PARAMETER.setting()
    K_n: float | None = closures.K_N_PARAMETER.setting(None, none="0.75 Morris-Boulay, 1 Boyer")
    lambda_2: float = setting(closures.LAMBDA_2, "Q = diag(1, lambda_2, lambda_3): gradient-direction normal stress ratio", lo=0,
                              lo_open=True, hi=COEFFICIENT_MAX)
    lambda_3: float = setting(closures.LAMBDA_3, "Q = diag(1, lambda_2, lambda_3): vorticity-direction normal stress ratio", lo=0, lo_open=True, hi=COEFFICIENT_MAX)
    mu_1: float = closures.MU_1_PARAMETER.setting()
    mu_2: float = closures.MU_2_PARAMETER.setting()
    I_0: float = closures.I_0_PARAMETER.setting()
    phi_mono_c: float = closures.PHI_MONO_C_PARAMETER.setting()
    packing_c: float = closures.PACKING_C_PARAMETER.setting()
    hindrance: str | None = setting(None, "hindrance function of the flux", kind=str, choices=closures.HINDRANCES,
                                    none="richardson-zaki (mono), shauly (bi)")
    alpha: float = closures.ALPHA_PARAMETER.setting()
    xi: float = setting(1.0, "non-local shear rate coefficient (0: off)", lo=0, hi=COEFFICIENT_MAX)
    eps_ab: float = setting(0.0, "Eq. 21 coupling of the small-phase stress into the large flux", lo=0, hi=1)
    eps_ba: float = setting(0.0, "Eq. 21 coupling of the large-phase stress into the small flux", lo=0, hi=1)
    extra: tuple = setting((), "parameters of registered closures that are no field here, (name, value) pairs",
                           kind=list)

    def __post_init__(self):
        try:
            own = closures.closure_law(self.closure).defaults()
        except ValueError:  # validate() names the closure
            own = closures.closure_law("morris-boulay").defaults()
        for key in ("phi_m", "K_n"):
            if getattr(self, key) is None:
                object.__setattr__(self, key, own[key])
        if self.hindrance is None:
            object.__setattr__(self, "hindrance", closures.default_hindrance(self.kind))
        values = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "extra"}
        object.__setattr__(self, "_values", dict(values, **dict(self.extra)))

    def with_values(self, **values):
        """A copy with ``values`` replaced: fields by name, other registered closure parameters in ``extra``."""
        fields_ = {k: v for k, v in values.items() if k in self.__dataclass_fields__}
        extra = dict(self.extra, **{k: v for k, v in values.items() if k not in self.__dataclass_fields__})
        return replace(self, **fields_, extra=tuple(sorted(extra.items())))

    def value_of(self, name):
        """The value of a closure parameter: a field, an ``extra`` entry, or the registered default."""
        if name in self._values:
            return self._values[name]
        par = closures.parameter(name)
        return par.default if par is not None else None

    @property
    def closure_values(self):
        """{name: value} of every field and extra parameter (what the registered closures read)."""
        return self._values

    @property
    def viscosity_law(self):
        return closures.closure_law(self.closure)

    @property
    def hindrance_law(self):
        return closures.hindrance_law(self.hindrance)

    # ------------------------------------------------------------------ derived
    @property
    def h(self):
        return 0.5 * self.H_y

    @property
    def bidisperse(self):
        return self.kind == "bidisperse"

    @property
    def species(self):
        return SPECIES_BI if self.bidisperse else SPECIES_MONO

    @property
    def radii(self):
        return np.array([1.0, self.lam]) if self.bidisperse else np.array([1.0])

    @property
    def bulk(self):
        """Bulk volume fraction of each unknown species."""
        if self.bidisperse:
            return np.array([(1.0 - self.beta) * self.phi_B, self.beta * self.phi_B])
        return np.array([self.phi_B])

    @property
    def coupling(self):
        if self.bidisperse:
            return np.array([[1.0, self.eps_ab], [self.eps_ba, 1.0]])
        return np.ones((1, 1))

    def validate(self):
        """Raise SBMError (one line) for anything impossible, before any work."""
        def bad(key, value, allowed):
            raise SBMError(f"sbm: {key} = {value!r}; allowed: {allowed}", key, value, allowed)

        first = first_bad(self)
        if first is not None:
            bad(*first)
        if self.kind not in KINDS:
            bad("kind", self.kind, " | ".join(KINDS))
        if self.closure not in closures.CLOSURES:
            bad("closure", self.closure, " | ".join(closures.CLOSURES))
        for key in ("H_y", "f_D", "K_n", "lambda_2", "lambda_3", "alpha", "phi_m", "phi_mono_c"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                bad(key, v, "> 0")
        for key in ("K_s", "xi", "packing_c", "mu_1", "mu_2", "I_0"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v >= 0):
                bad(key, v, ">= 0")
        if not self.phi_m < 1:
            bad("phi_m", self.phi_m, "(0, 1)")
        allowed_h = closures.hindrance_names(self.kind)
        if self.hindrance not in allowed_h:
            bad("hindrance", self.hindrance, " | ".join(allowed_h))
        own = {p.name: p for law in (self.viscosity_law, self.hindrance_law) for p in law.parameters}
        for key, v in self.extra:
            if key not in own:
                bad(key, v, f"a parameter of closure {self.closure} or hindrance {self.hindrance}: "
                            + ", ".join(own))
            if not own[key].ok(v):
                bad(key, v, own[key].allowed())
        if self.bidisperse:
            if not 0 < self.lam <= 1:
                bad("lambda", self.lam, "(0, 1]")
            if not 0 < self.beta < 1:
                bad("beta", self.beta, "(0, 1)")
            for key in ("eps_ab", "eps_ba"):
                v = getattr(self, key)
                if not (np.isfinite(v) and 0 <= v <= 1):
                    bad(key, v, "[0, 1]")
            if self.eps_ab * self.eps_ba >= 1.0 - 1e-12:
                raise SBMError(f"sbm: eps_ab * eps_ba = {self.eps_ab * self.eps_ba:g} leaves the phase stresses "
                               "undetermined; allowed: eps_ab * eps_ba < 1", "eps_ba", self.eps_ba,
                               f"eps_ab * eps_ba < 1 (here eps_ab = {self.eps_ab:g}: the phase stresses "
                               "would not be separately determined)")
        elif self.eps_ab or self.eps_ba:
            bad("eps_ab", self.eps_ab if self.eps_ab else self.eps_ba, "0 for a monodisperse suspension")
        pmax = float(self.max_packing(self.bulk))
        if not (np.isfinite(self.phi_B) and 0 < self.phi_B < pmax):
            what = f"phi_m of the {self.closure} closure" if not self.bidisperse else \
                "phi_c of Eq. 18 at the bulk composition"
            bad("phi_B", self.phi_B, f"0 < phi_B < {pmax:.6g} ({what})")
        return self

    # ------------------------------------------------------------------ closures
    def max_packing(self, phis):
        """phi_m (monodisperse) or phi_c(phi_L, phi_S) of Eq. 18 (bidisperse)."""
        phis = np.asarray(phis, dtype=float)
        if self.bidisperse:
            return closures.packing_bidisperse(phis[0], phis[1], self.lam, self.phi_mono_c, self.packing_c)
        return np.full(phis.shape[1:], self.phi_m)

    def viscosities(self, phis):
        """(eta_s, eta_n) of the total volume fraction with the maximum packing of ``phis``."""
        phi = np.sum(phis, axis=0)
        pm = self.max_packing(phis)
        law = self.viscosity_law
        c = law.coefficients(self._values)
        return law.eta_s(phi, pm, **c), law.eta_n(phi, pm, **c)

    def shear_rate(self, phis, y):
        """Signed local shear rate gdot = f_D (h - y) / eta_s (mixture momentum, mu = 1)."""
        return self.f_D * (self.h - y) / self.viscosities(phis)[0]

    def nonlocal_rate(self, U_max):
        return closures.shear_rate_nonlocal(U_max, self.h, a=1.0, xi=self.xi)

    def normal_stress(self, phis, y, gdot_nl):
        """Phase wall-normal stresses Sigma_22,i, shape (ns, ...)."""
        phis = np.asarray(phis, dtype=float)
        eta_s, eta_n = self.viscosities(phis)
        gdot = self.f_D * (self.h - y) / eta_s
        total = closures.normal_stress_sbm(eta_n, gdot, gdot_nl, self.lambda_2)
        if not self.bidisperse:
            return total[None]
        phi = np.sum(phis, axis=0)
        return np.stack([closures.phase_stress_split(total, p, phi) for p in phis])

    def hindrances(self, phis):
        """Hindrance f_a of each species, shape (ns, ...) (closures.hindrance conventions)."""
        phis = np.asarray(phis, dtype=float)
        law = self.hindrance_law
        if self.bidisperse:
            return np.stack([law(p, self._values, phi_L=phis[0], phi_S=phis[1], lam=self.lam) for p in phis])
        return law(phis[0], self._values)[None]

    @property
    def mobility(self):
        return closures.mobility_prefactor(self.radii)


# =========================================================================== numerics
@dataclass(frozen=True)
class SBMNumerics:
    """Discretisation: n_y elements per half gap, Lagrange order (1, 2, 3), domain, time method and tolerance.

    tol is the local error tolerance on phi (max norm, absolute) per step. newton_tol is
    the tolerance on the (estimated) error of each stage's Newton iterate in phi; None
    means max(1e-3 tol, 1e-13). Replayed runs (``integrate(..., steps=...)``) for finite
    differences want it tight (1e-12 ... 1e-13). The defaults (P3, 64 elements, ESDIRK3,
    tol 5e-5) reach 7e-5 in phi on the paper channel (benchmarks/results/sbm.md).
    """

    n_y: int = setting(64, "elements per half gap (per gap with domain = \"full\": 2 n_y)", lo=2, hi=200000)
    order: int = setting(3, "Lagrange element order in y", choices=(1, 2, 3))
    domain: str = setting("half", "half gap with symmetry, or the full gap", choices=DOMAINS)
    tol: float = setting(5e-5, "local error tolerance on phi per strain step (max norm)", lo=1e-12, hi=0.1)
    method: str = setting("esdirk3", "time integrator in strain (L-stable ESDIRK3, TR-BDF2 or ESDIRK4)",
                          choices=METHODS)
    dt0: float = setting(1e-3, "first strain step", lo=0, lo_open=True)
    max_steps: int = setting(100000, "most accepted strain steps", lo=1)
    newton_tol: float | None = setting(None, "tolerance on each stage's Newton iterate in phi", kind=float,
                                       lo=1e-15, hi=0.1, none="max(1e-3 tol, 1e-13)")

    @property
    def newton_tolerance(self):
        return self.newton_tol if self.newton_tol is not None else max(1e-3 * self.tol, 1e-13)

    def validate(self):
        first = first_bad(self)
        if first is not None:
            raise SBMError(f"sbm: {first[0]} = {first[1]!r}; allowed: {first[2]}")
        if not (isinstance(self.n_y, (int, np.integer)) and self.n_y >= 2):
            raise SBMError(f"sbm: n_y = {self.n_y!r}; allowed: integer >= 2")
        if self.order not in (1, 2, 3):
            raise SBMError(f"sbm: order = {self.order!r}; allowed: 1 | 2 | 3")
        if self.domain not in DOMAINS:
            raise SBMError(f"sbm: domain = {self.domain!r}; allowed: {' | '.join(DOMAINS)}")
        if self.method not in METHODS:
            raise SBMError(f"sbm: method = {self.method!r}; allowed: {' | '.join(METHODS)}")
        if not (1e-12 <= self.tol <= 1e-1):
            raise SBMError(f"sbm: tol = {self.tol!r}; allowed: [1e-12, 0.1]")
        if self.newton_tol is not None and not (1e-15 <= self.newton_tol <= 1e-1):
            raise SBMError(f"sbm: newton_tol = {self.newton_tol!r}; allowed: None or [1e-15, 0.1]")
        return self


@dataclass
class SolveStats:
    steps: int = 0
    rejected: int = 0
    newton: int = 0
    lu: int = 0
    jacobians: int = 0
    rhs: int = 0
    wall: float = 0.0


def _fd_step(phis, pmax):
    room = np.clip(pmax - np.sum(phis, axis=0), 1e-14, None)
    return np.minimum(1e-6, 1e-3 * room)


_LAGRANGE = {}


def lagrange_line_element(p):
    """scikit-fem Lagrange element of order p on a line: nodes at both ends, then p - 1 equispaced interior nodes.

    (scikit-fem's own ElementLinePp is hierarchical; the group-FE stress needs nodal values.)
    """
    if p not in _LAGRANGE:
        from skfem.element import ElementH1
        from skfem.refdom import RefLine

        class ElementLineLagrange(ElementH1):
            nodal_dofs = 1
            interior_dofs = p - 1
            maxdeg = p
            dofnames = ["u"] * p
            doflocs = np.array([[0.0], [1.0]] + [[k / p] for k in range(1, p)])
            refdom = RefLine

            def lbasis(self, X, i):
                x = X[0]
                t = self.doflocs[:, 0]
                phi, dphi = np.ones_like(x), np.zeros_like(x)
                for m in range(t.size):
                    if m != i:
                        dphi = dphi * (x - t[m]) / (t[i] - t[m]) + phi / (t[i] - t[m])
                        phi = phi * (x - t[m]) / (t[i] - t[m])
                return phi, np.array([dphi])

        ElementLineLagrange.__name__ = f"ElementLineLagrange{p}"
        _LAGRANGE[p] = ElementLineLagrange
    return _LAGRANGE[p]()


try:  # scipy.sparse's per-call dispatch costs more than the products themselves at these sizes
    from scipy.sparse import _sparsetools
except ImportError:  # pragma: no cover
    _sparsetools = None


class _MatVec:
    """x -> A x (x of shape (n,) or (n, k)) for a fixed CSR matrix A, straight to scipy's kernel."""

    def __init__(self, A):
        A = sp.csr_matrix(A)
        A.sort_indices()
        self.A = A
        self.m, self.n = A.shape
        self.args = (A.indptr, A.indices, A.data)
        self.fast = True
        try:  # fall back to the public product if the private kernels ever change
            x = np.linspace(1.0, 2.0, self.n)
            X = np.stack([x, -x], axis=1)
            self.fast = bool(np.allclose(self(x), A @ x, rtol=1e-13, atol=0) and
                             np.allclose(self(X), A @ X, rtol=1e-13, atol=0))
        except Exception:  # noqa: BLE001
            self.fast = False

    def __call__(self, x):
        if not self.fast:
            return self.A @ x
        x = np.ascontiguousarray(x, dtype=float)
        if x.ndim == 1:
            y = np.zeros(self.m)
            _sparsetools.csr_matvec(self.m, self.n, *self.args, x, y)
        else:
            y = np.zeros((self.m, x.shape[1]))
            _sparsetools.csr_matvecs(self.m, self.n, x.shape[1], *self.args, x.ravel(), y.ravel())
        return y


@lru_cache(maxsize=16)
def _discretisation(order, nel, length, ns):
    """Mesh, shape functions at the Gauss points and the fixed operators of one (order, mesh, species count),
    shared by every solver on it (nothing here is modified after construction)."""
    d = SimpleNamespace(order=order, length=length, ns=ns)
    _mesh(d, nel)
    _point_operators(d)
    _mass_operators(d)
    _band_layout(d)
    _bulk_operators(d)
    for scratch in ("_Xq", "_R", "_C", "_Rm", "_Cm", "_Mloc"):
        delattr(d, scratch)
    return vars(d)


def _mesh(d, nel):
    """Vertices, basis, dofs numbered along y (element e holds dofs e p ... e p + p), Gauss points and weights."""
    from skfem import Basis, ElementLineP1, ElementLineP2, MeshLine

    order = d.order
    d.vertices = np.linspace(0.0, d.length, nel + 1)
    element = {1: ElementLineP1(), 2: ElementLineP2()}.get(order) or lagrange_line_element(order)
    d.element = element
    basis = Basis(MeshLine(d.vertices), element, intorder=2 * order + 3)
    d.basis = basis
    d.ndof = basis.N
    perm = np.argsort(basis.doflocs[0], kind="stable")
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    edofs = inv[basis.element_dofs]  # (nloc, ne)
    local = np.argsort(edofs[:, 0])
    edofs = edofs[local].T  # (ne, nloc)
    nloc = order + 1
    ne = nel
    if not np.array_equal(edofs, order * np.arange(ne)[:, None] + np.arange(nloc)[None]):
        raise AssertionError("sbm: unexpected dof layout")
    d._edofs = edofs
    d._local = local
    d.ydof = basis.doflocs[0][perm]
    Xq = basis.X[0]
    d._Xq = Xq
    he = np.diff(d.vertices)
    d._he = he
    d._inv_he = 1.0 / he
    lb = [element.lbasis(Xq[None], l) for l in local]
    d._Bv = np.stack([v for v, _ in lb], axis=1)        # (nq, nloc) values
    d._Bd = np.stack([g[0] for _, g in lb], axis=1)     # (nq, nloc) d/dX
    d._wq = basis.dx[0] / he[0]                         # reference weights
    d._Wq = he[:, None] * d._wq[None]                   # (ne, nq)
    d._yq = d.vertices[:-1, None] + he[:, None] * Xq[None]
    d.W = d._Wq.ravel()
    d.yq = d._yq.ravel()
    d.nq, d.ne, d.nloc = Xq.size, ne, nloc


def _point_operators(d):
    """Sparse value / derivative matrices (quadrature points x dofs), natural numbering."""
    ne, nq, nloc, edofs = d.ne, d.nq, d.nloc, d._edofs
    rows = np.arange(ne * nq).reshape(ne, nq)
    d._R = np.broadcast_to(rows[:, :, None], (ne, nq, nloc))
    d._C = np.broadcast_to(edofs[:, None, :], (ne, nq, nloc))
    R, C = d._R, d._C
    shape = (ne * nq, d.ndof)
    d.B = sp.csr_matrix((np.broadcast_to(d._Bv, (ne, nq, nloc)).ravel(), (R.ravel(), C.ravel())), shape=shape)
    d.D = sp.csr_matrix(((d._Bd[None] * d._inv_he[:, None, None]).ravel(), (R.ravel(), C.ravel())), shape=shape)


def _mass_operators(d):
    """Mass: element matrices, sparse (block diagonal over species) and the banded LU of one block."""
    ne, nloc, edofs, he, kb = d.ne, d.nloc, d._edofs, d._he, d.order
    d._Mref = (d._Bv.T * d._wq) @ d._Bv
    d._Rm = np.broadcast_to(edofs[:, :, None], (ne, nloc, nloc))
    d._Cm = np.broadcast_to(edofs[:, None, :], (ne, nloc, nloc))
    Rm, Cm = d._Rm, d._Cm
    d._Mloc = he[:, None, None] * d._Mref[None]
    d.M = sp.csc_matrix((d._Mloc.ravel(), (Rm.ravel(), Cm.ravel())), shape=(d.ndof, d.ndof))
    d.Mblk = sp.block_diag([d.M] * d.ns, format="csc")
    abm = np.zeros((3 * kb + 1, d.ndof))
    np.add.at(abm, (2 * kb + Rm - Cm, Cm), d._Mloc)
    d._Mlu = lapack.dgbtrf(abm, kb, kb)[:2]


def _band_layout(d):
    """Band storage of the Newton matrix, species interleaved: row/col index = dof * ns + species."""
    ns, edofs = d.ns, d._edofs
    d._kl = ns * (d.order + 1) - 1
    N = ns * d.ndof
    d._band_shape = (3 * d._kl + 1, N)
    a_ = np.arange(ns)
    I = edofs[None, None, :, :, None] * ns + a_[:, None, None, None, None]   # (a, 1, e, l, 1)
    J = edofs[None, None, :, None, :] * ns + a_[None, :, None, None, None]   # (1, k, e, 1, m)
    I, J = np.broadcast_arrays(I, J)
    d._band_idx = ((2 * d._kl + I - J) * N + J).ravel()
    diag = np.zeros((ns, ns, 1, 1, 1))
    diag[a_, a_] = 1.0
    d._band_M = np.bincount(d._band_idx, weights=(diag * d._Mloc[None, None]).ravel(),
                            minlength=N * d._band_shape[0])


def _bulk_operators(d):
    """Local antiderivatives int_{X_q}^{1} of each shape function (for the bulk velocity), element
    integrals, the fused products and the element-Jacobian shape products (nq, nloc * nloc)."""
    ne, nq, nloc, edofs, he, Xq = d.ne, d.nq, d.nloc, d._edofs, d._he, d._Xq
    gx, gw = np.polynomial.legendre.leggauss(8)
    Cloc = np.zeros((nq, nloc))
    for q, xq in enumerate(Xq):
        pts = xq + (1.0 - xq) * (gx + 1.0) / 2.0
        Cloc[q] = (1.0 - xq) / 2.0 * gw @ np.stack([d.element.lbasis(pts[None], l)[0] for l in d._local], axis=1)
    d._Cloc = Cloc
    d._DtW = (d.D.T @ sp.diags(d.W)).tocsr()
    Re = np.broadcast_to(np.arange(ne)[:, None], (ne, nloc))
    d._Ie = sp.csr_matrix(((he[:, None] * (d._wq @ d._Bv)[None]).ravel(), (Re.ravel(), edofs.ravel())),
                          shape=(ne, d.ndof))
    d._Ploc = sp.csr_matrix(((he[:, None, None] * Cloc[None]).ravel(), (d._R.ravel(), d._C.ravel())),
                            shape=(ne * nq, d.ndof))
    d._BPI = _MatVec(sp.vstack([d.B, d._Ploc, d._Ie]))  # values, local antiderivatives, element integrals
    d._Bop, d._Dop, d._DtWop = _MatVec(d.B), _MatVec(d.D), _MatVec(d._DtW)
    d._Mop = _MatVec(d.Mblk)
    d._DV = (d._Bd[:, :, None] * d._Bv[:, None, :]).reshape(nq, -1)
    d._DD = (d._Bd[:, :, None] * d._Bd[:, None, :]).reshape(nq, -1)


class SBMProblem:
    """The discretised forward problem: residual, Jacobian and evaluation (one instance per run).

    Unknowns: nodal values of each species' phi, numbered along y (natural order), species
    one after the other: x = [phi_0(y_0 ... y_N), phi_1(...)]. The element operators are
    small dense arrays (values and derivatives of the shape functions at the Gauss points),
    the Newton matrix is assembled straight into LAPACK band storage (species interleaved
    node by node, bandwidth ns (p + 1) - 1) and factorised by dgbtrf.
    """

    def __init__(self, params: SBMParams, numerics: SBMNumerics = SBMNumerics()):
        self.params = params.validate()
        self.num = numerics.validate()
        p = self.params
        length = p.h if self.num.domain == "half" else 2.0 * p.h
        nel = self.num.n_y if self.num.domain == "half" else 2 * self.num.n_y
        self.__dict__.update(_discretisation(self.num.order, nel, float(length), len(p.species)))
        self.U_weight = 1.0 if self.num.domain == "half" else 0.5
        self._m = np.asarray(p.mobility, dtype=float)
        self._E = p.coupling
        self._fy = p.f_D * (p.h - self._yq)                      # f_D (h - y) at the Gauss points
        self._Wfy = (self._Wq * self._fy).ravel()
        self._afy_nodes = np.abs(p.f_D * (p.h - self.ydof))
        self._law, self._hind = p.viscosity_law, p.hindrance_law
        self._law_c = self._law.coefficients(p.closure_values)
        self._hind_c = closures.own_values(self._hind, p.closure_values)
        #: the Jacobian's closure terms are analytic (the registered derivatives), else central differences
        self.analytic_jacobian = not p.bidisperse and self._law.analytic and self._hind.analytic
        self.stats = SolveStats()
        self.step_history = np.empty(0)

    # ------------------------------------------------------------------ element operations
    def split(self, x):
        return x.reshape(self.ns, self.ndof)

    def _gather(self, Phi):
        """(ns, ndof) nodal values -> (ns, ne, nloc) element values."""
        return Phi[:, self._edofs]

    def _grads(self, S):
        """(ns, ndof) -> d/dy at the Gauss points (ns, ne, nq)."""
        return (self._gather(S) @ self._Bd.T) * self._inv_he[:, None]

    def _scatter(self, Fe):
        """Sum element contributions (ns, ne, nloc) into nodes (ns, ndof)."""
        p = self.order
        out = np.empty((Fe.shape[0], self.ndof))
        out[:, :-1] = Fe[:, :, :p].reshape(Fe.shape[0], -1)
        out[:, -1] = 0.0
        out[:, p::p] += Fe[:, :, p]
        return out

    def _mass(self, x):
        return self._Mop(x)

    def _mass_solve(self, F):
        lu, piv = self._Mlu
        return lapack.dgbtrs(lu, self.order, self.order, self.split(F).T, piv)[0].T.ravel()

    def initial_state(self):
        return np.repeat(self.params.bulk, self.ndof).astype(float)

    def volumes(self, x):
        """int phi_a dy for each species (exact for the FE field)."""
        return self._at_q(self.split(x)) @ self.W

    def _at_q(self, Phi):
        """(ns, ndof) nodal values -> (ns, ne * nq) values at the Gauss points."""
        return self._Bop(Phi[0])[None] if self.ns == 1 else self._Bop(Phi.T).T

    def _admissible(self, Phi, Pq):
        p = self.params
        if self.ns == 1:  # comparisons with NaN are False: a non-finite state is not admissible
            return bool(Phi.min() >= 0.0 and Pq.min() >= 0.0 and Phi.max() < p.phi_m and Pq.max() < p.phi_m)
        for P in (Phi, Pq):
            if not (P.min() >= 0.0) or not np.all(np.isfinite(P)):
                return False
            if np.any(P.sum(axis=0) >= p.max_packing(P)):
                return False
        return True

    def admissible(self, x):
        Phi = self.split(x)
        return self._admissible(Phi, self._at_q(Phi))

    def _eta_s(self, phis):
        """eta_s of the total volume fraction (closure of docs/physics.md section 4), phis (ns, ...)."""
        p = self.params
        if p.bidisperse:
            return p.viscosities(phis)[0]
        return self._law.eta_s(phis[0], p.phi_m, **self._law_c)

    def _eta_n(self, phis):
        p = self.params
        if p.bidisperse:
            return p.viscosities(phis)[1]
        return self._law.eta_n(phis[0], p.phi_m, **self._law_c)

    def _bulk(self, eta_q, local, Ie, full=False):
        """(U_max, U_z) from eta_s at the Gauss points, the local antiderivatives (int of the total phi
        from each Gauss point to the right end of its element) and the element integrals Ie.

        U_max = int |gdot| dy (half of it over the full gap), U_z = int gdot upper dy / V with
        upper(y) = int_y^L phi dy' and V = int phi dy. ``full`` adds (gdot, upper, V).
        """
        g = self._Wfy / eta_q                        # W gdot at the Gauss points
        U_max = self.U_weight * (g.sum() if self.num.domain == "half" else np.abs(g).sum())
        cum = np.cumsum(Ie)
        V = cum[-1]
        tail = V - cum                               # int phi over the elements to the right
        G = g.reshape(self.ne, self.nq).sum(axis=1)
        U_z = (local @ g + G @ tail) / V
        if full:
            upper = local.reshape(self.ne, self.nq) + tail[:, None]
            return U_max, U_z, self._fy / eta_q.reshape(self.ne, self.nq), upper, V
        return U_max, U_z

    def _project(self, Phi):
        """(values at the Gauss points (ns, nQ), local antiderivatives (nQ,), element integrals (ne,)) of phi."""
        nQ = self.B.shape[0]
        if self.ns == 1:
            r = self._BPI(Phi[0])
            return r[None, :nQ], r[nQ:2 * nQ], r[2 * nQ:]
        r = self._BPI(Phi.T)
        return r[:nQ].T, r[nQ:2 * nQ].sum(axis=1), r[2 * nQ:].sum(axis=1)

    def _scales(self, Phi):
        Pq, local, Ie = self._project(Phi)
        U_max, U_z = self._bulk(self._eta_s(Pq), local, Ie)
        return Pq, U_max, U_z

    def _stress(self, Phi, gnl):
        """Sigma_22,i at the nodes (docs/physics.md section 4), (ns, ndof)."""
        p = self.params
        if p.bidisperse:
            return p.normal_stress(Phi, self.ydof, gnl)
        return (-p.lambda_2 * self._eta_n(Phi) * (self._afy_nodes / self._eta_s(Phi) + gnl))[None]

    def _flux_divergence(self, c, f, G):
        """c * int j_a dv/dy dy for every test function (ns * ndof,), j_a = m_a f_a (E G)_a at the Gauss points."""
        if self.ns == 1:
            return (c * self._m[0]) * self._DtWop(f[0] * G[0])
        j = (self._m[:, None] * f) * (self._E @ G)
        return c * self._DtWop(j.T).T.ravel()

    def _evaluate(self, x, check=False):
        """(F, U_z) with M dPhi/dgamma = F; None if ``check`` and phi leaves [0, phi_max)."""
        p = self.params
        self.stats.rhs += 1
        Phi = self.split(x)
        Pq, local, Ie = self._project(Phi)
        if check and not self._admissible(Phi, Pq):
            return None
        U_max, U_z = self._bulk(self._eta_s(Pq), local, Ie)
        S = self._stress(Phi, p.nonlocal_rate(U_max))
        G = self._Dop(S[0])[None] if self.ns == 1 else self._Dop(S.T).T
        return self._flux_divergence(p.h / U_z, p.hindrances(Pq), G), U_z

    def rhs(self, x):
        """F(Phi) with M dPhi/dgamma = F; returns (F, U_z)."""
        return self._evaluate(x)

    # ------------------------------------------------------------------ Jacobian
    def _closure_derivatives(self, Phi, Pq, gnl):
        """Pointwise derivatives with gdot_NL fixed: S, dS[k, i] = dSigma_22,i/dphi_k (nodes),
        f, df[k, a] = df_a/dphi_k and dinv[k] = d(1/eta_s)/dphi_k (Gauss points), dS_dg = dSigma/dgdot_NL.

        Analytic (the registered closures' derivatives) for a monodisperse suspension whose closure
        and hindrance both have them, central differences otherwise.
        """
        p = self.params
        if self.analytic_jacobian:
            def visc(phi):
                return self._law.derivatives(phi, p.phi_m, **self._law_c)

            phi = Phi[0]
            eta_s, d_eta_s, eta_n, d_eta_n = visc(phi)
            ag = self._afy_nodes / eta_s
            S = -p.lambda_2 * eta_n * (ag + gnl)
            dS = (-p.lambda_2 * (d_eta_n * (ag + gnl) - eta_n * ag * d_eta_s / eta_s))[None, None]
            dS_dg = (-p.lambda_2 * eta_n)[None]
            phq = Pq[0]
            eq, deq, _, _ = visc(phq)
            dinv = (-deq / eq**2)[None]
            f = self._hind.value(phq, **self._hind_c)
            df = self._hind.derivative(phq, **self._hind_c)
            return S[None], dS, f[None], df[None, None], dinv, dS_dg
        ns = self.ns
        eye = np.eye(ns)[:, :, None]

        def stacked(P, d):  # (ns, 2 ns, ...): component i of perturbation k (+d for k < ns, -d after)
            shift = eye.reshape(ns, ns, *([1] * (P.ndim - 1))) * d
            return np.concatenate([P[:, None] + shift, P[:, None] - shift], axis=1)

        dn = _fd_step(Phi, p.max_packing(Phi))
        dq = _fd_step(Pq, p.max_packing(Pq))
        St = p.normal_stress(stacked(Phi, dn), self.ydof, gnl)            # (i, 2 ns, ndof)
        dS = ((St[:, :ns] - St[:, ns:]) / (2 * dn)).transpose(1, 0, 2)    # (k, i, ndof)
        Pst = stacked(Pq, dq)
        ft = p.hindrances(Pst)                                            # (a, 2 ns, ne, nq)
        df = ((ft[:, :ns] - ft[:, ns:]) / (2 * dq)).transpose(1, 0, 2, 3)
        it = 1.0 / self._eta_s(Pst)                                       # (2 ns, ne, nq)
        dinv = (it[:ns] - it[ns:]) / (2 * dq)
        S = p.normal_stress(Phi, self.ydof, gnl)
        dS_dg = p.normal_stress(Phi, self.ydof, 1.0) - p.normal_stress(Phi, self.ydof, 0.0)
        return S, dS, p.hindrances(Pq), df, dinv, dS_dg

    def _local_jacobian(self, x, bulk=True):
        """Element matrices K[a, k, e, l, m] of dF_a/dphi_k and low-rank terms [(u, v), ...]:
        dF/dPhi = J_local + sum u v^T, the first from gdot_NL(U_max), the second (``bulk``)
        from the factor 1/U_z (without it 1/U_z is frozen)."""
        p = self.params
        self.stats.jacobians += 1
        Phi = self.split(x)
        Pq, local, Ie = self._project(Phi)
        U_max, U_z, gdot, upper, V = self._bulk(self._eta_s(Pq), local, Ie, full=True)
        gnl = p.nonlocal_rate(U_max)
        c = p.h / U_z
        S, dS, f, df, dinv, dS_dg = self._closure_derivatives(Phi, Pq.reshape(self.ns, self.ne, self.nq), gnl)
        E, m, wq = self._E, self._m, self._wq
        G = self._grads(S)
        EG = G if self.ns == 1 else np.einsum("ai,ieq->aeq", E, G)
        flat = (self.ns, -1)
        ns, ne, nl = self.ns, self.ne, self.nloc
        A1 = (c * wq) * (m[:, None, None, None] * df.transpose(1, 0, 2, 3) * EG[:, None])   # (a, k, e, q)
        K = (A1 @ self._DV).reshape(ns, ns, ne, nl, nl)
        A2 = (c * wq) * (m[:, None, None, None] * f[:, None] * E[:, :, None, None]) * self._inv_he[:, None]
        T = (A2 @ self._DD).reshape(ns, ns, ne, nl, nl)                                    # (a, i, e, l, m)
        dSe = dS[:, :, self._edofs]                                                        # (k, i, e, m)
        if ns == 1:
            K += T * dSe[:, :, :, None, :]
        else:
            K += np.einsum("aielm,kiem->akelm", T, dSe)
        low = []
        if p.xi != 0.0:
            u = self._flux_divergence(c, f.reshape(flat), self._grads(dS_dg).reshape(flat))
            scale = p.xi / p.h**2 * self.U_weight
            v = scale * self._scatter((self._Wq * np.abs(self._fy) * dinv) @ self._Bv).ravel()
            low.append((u, v))
        if bulk:
            # U_z = N / V, N = int gdot upper dy: F = c Ft with c = h / U_z gives dF = ... - F dU_z / U_z
            he, W = self._he, self._Wq
            g = W * gdot
            Gs = g.sum(axis=1)
            before = np.cumsum(Gs) - Gs
            wl = self._wq @ self._Bv
            common = he[:, None] * (g @ self._Cloc) + ((before - U_z) * he)[:, None] * wl[None]
            dN = (W * upper * self._fy * dinv) @ self._Bv + common[None]
            dU = self._scatter(dN / V).ravel()
            F = self._flux_divergence(c, f.reshape(flat), G.reshape(flat))
            low.append((F, -dU / U_z))
        return K, low

    def jacobian(self, x):
        """(J_local, u, v): dF/dPhi = J_local + u v^T with the 1/U_z factor frozen (J_local sparse)."""
        K, low = self._local_jacobian(x, bulk=False)
        u, v = low[0] if low else (None, None)
        ns, nd = self.ns, self.ndof
        a_ = np.arange(ns)
        e = self._edofs
        R = np.broadcast_to(a_[:, None, None, None, None] * nd + e[None, None, :, :, None], K.shape)
        C = np.broadcast_to(a_[None, :, None, None, None] * nd + e[None, None, :, None, :], K.shape)
        J = sp.csc_matrix((K.ravel(), (R.ravel(), C.ravel())), shape=(ns * nd, ns * nd))
        return J, u, v

    def _newton_solver(self, jac, theta):
        """Factorise M - theta (J_local + u v^T); returns solve(b) or None if singular."""
        K, low = jac
        ab = (self._band_M - theta * np.bincount(self._band_idx, weights=K.ravel(),
                                                 minlength=self._band_M.size)).reshape(self._band_shape)
        kl = self._kl
        lu, piv, info = lapack.dgbtrf(ab, kl, kl, overwrite_ab=1)
        self.stats.lu += 1
        if info != 0:
            return None
        ns, nd = self.ns, self.ndof

        def band_solve(b):
            r = b.reshape(ns, nd).T.reshape(-1, 1) if ns > 1 else b.reshape(-1, 1)
            y = lapack.dgbtrs(lu, kl, kl, r, piv)[0]
            return y.reshape(nd, ns).T.ravel() if ns > 1 else y.ravel()

        if not low:
            return band_solve
        # Woodbury: (A0 - theta U V^T)^-1 b = y0 + Z (I - V^T Z)^-1 V^T y0, y0 = A0^-1 b, Z = A0^-1 theta U
        Vt = np.array([v for _, v in low])
        Z = np.array([band_solve(theta * u) for u, _ in low]).T
        C = np.linalg.inv(np.eye(len(low)) - Vt @ Z)
        ZC = Z @ C

        def solve(b):
            y0 = band_solve(b)
            return y0 + ZC @ (Vt @ y0)
        return solve

    # ------------------------------------------------------------------ evaluation
    def probes(self, y):
        """Sparse (value, derivative) evaluation matrices at points y of the computational domain.

        The derivative at a vertex is the mean of the two one-sided derivatives.
        """
        y = np.asarray(y, dtype=float)
        v = self.vertices
        if y.min() < v[0] - 1e-12 or y.max() > v[-1] + 1e-12:
            raise SBMError(f"sbm: probe points leave the domain [0, {v[-1]:g}]")
        rows, cols, vals, ders = [], [], [], []
        for side in (0, 1):
            e = np.searchsorted(v, y, side="right" if side == 0 else "left") - 1
            e = np.clip(e, 0, self.ne - 1)
            he = v[e + 1] - v[e]
            X = np.clip((y - v[e]) / he, 0.0, 1.0)
            for ll, l in enumerate(self._local):
                phi, dphi = self.element.lbasis(X[None], l)
                rows.append(np.arange(y.size))
                cols.append(self._edofs[e, ll])
                vals.append(0.5 * phi)
                ders.append(0.5 * dphi[0] / he)
        r, c = np.concatenate(rows), np.concatenate(cols)
        shape = (y.size, self.ndof)
        return (sp.csr_matrix((np.concatenate(vals), (r, c)), shape=shape),
                sp.csr_matrix((np.concatenate(ders), (r, c)), shape=shape))

    def velocity(self, x, y):
        """Streamwise velocity u_z(y) = int_0^y gdot dy' (8-point Gauss between breakpoints)."""
        p = self.params
        y = np.asarray(y, dtype=float)
        brk = np.unique(np.concatenate([self.vertices, y]))
        a, b = brk[:-1], brk[1:]
        gx, gw = np.polynomial.legendre.leggauss(8)
        pts = (a[:, None] + (b - a)[:, None] * (gx + 1) / 2).ravel()
        Pv, _ = self.probes(pts)
        Phi = self.split(x)
        gd = p.shear_rate(np.stack([Pv @ ph for ph in Phi]), pts).reshape(a.size, 8)
        cum = np.concatenate([[0.0], np.cumsum((gd @ gw) * (b - a) / 2)])
        return np.interp(y, brk, cum)

    def fields(self, x, y):
        """Profiles fields per species at points y in [0, H_y] (mirrored for the half domain)."""
        p = self.params
        y = np.asarray(y, dtype=float)
        if self.num.domain == "half":
            yc = np.where(y > p.h, 2 * p.h - y, y)
            parity = np.where(y > p.h, -1.0, 1.0)
        else:
            yc, parity = y, np.ones_like(y)
        Pv, Pd = self.probes(yc)
        Phi = self.split(x)
        Pq, U_max, U_z = self._scales(Phi)
        gnl = p.nonlocal_rate(U_max)
        phis = np.stack([Pv @ ph for ph in Phi])
        S_nodal = p.normal_stress(Phi, self.ydof, gnl)
        dS = np.stack([Pd @ s for s in S_nodal])
        if self.num.domain == "half":  # mean of the one-sided derivative and its mirror image
            dS[:, np.abs(yc - p.h) < 1e-12 * p.h] = 0.0
        flux = (p.mobility[:, None] * p.hindrances(phis)) * (p.coupling @ dS) * parity
        eta_s, eta_n = p.viscosities(phis)
        gdot = p.f_D * (p.h - yc) / eta_s
        total22 = closures.normal_stress_sbm(eta_n, gdot, gnl, p.lambda_2)
        shear = (eta_s - 1.0) * gdot * parity
        u = self.velocity(x, yc)
        phi_tot = phis.sum(axis=0)
        out = {}
        names = list(p.species) + (["all"] if p.bidisperse else [])
        for a, sp_name in enumerate(names):
            if sp_name == "all" and p.bidisperse:
                share = np.ones_like(phi_tot)
                ph = phi_tot
                fl = flux.sum(axis=0)
            else:
                share = phis[a] / np.where(phi_tot > 0, phi_tot, 1.0)
                ph = phis[a]
                fl = flux[a]
            s22 = share * total22
            s11 = s22 * p.lambda_3 / p.lambda_2
            s33 = s22 / p.lambda_2
            out[sp_name] = {
                "phi": ph, "flux": fl, "u_z": u.copy(),
                "sigma11": s11, "sigma22": s22, "sigma33": s33,
                "sigma12": np.zeros_like(ph), "sigma13": np.zeros_like(ph), "sigma23": share * shear,
                "pressure": -(s11 + s22 + s33) / 3.0,
                "shear_rate": gdot * parity,
            }
        return out, dict(U_max=float(U_max), U_z=float(U_z), gdot_nl=float(gnl))
