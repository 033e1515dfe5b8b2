"""Forward suspension balance model of the channel (physics.md section 4).

Half channel (symmetry at y = h) or the full gap, y from the lower wall, a = 1, mu = 1:

    mixture momentum   eta_s(phi) gdot = f_D (h - y)
    normal stress      Sigma_22 = -lambda_2 eta_n(phi) (|gdot| + gdot_NL),  gdot_NL = xi a U_max / h^2
    phase split        Sigma_22,i = (phi_i / phi) Sigma_22                        (bidisperse)
    migration flux     j_a = (2 a_a^2 / 9) f_a (dSigma_22,a/dy + eps_ab dSigma_22,b/dy)   (Eqs. 10, 21)
    conservation       d phi_a / d gamma = -(h / U_z) dj_a/dy,   j_a = 0 at walls (and y = h)

with U_z = int phi u_z / int phi the bulk particle velocity, so that d gamma = U_z dt / h.

Discretisation (docs/sbm.md gives the reasons):

- y: continuous Lagrange elements P1/P2 (scikit-fem) in the weak form
  M dPhi/dgamma = (h/U_z) int j dv/dy dy, which has the no-flux walls as its natural
  condition.  Sigma_22,i is represented by its nodal interpolant in the same space (a
  group-finite-element formulation), so j needs only the closures, not their
  derivatives.  The test function v = 1 lies in the space and its gradient is zero,
  hence d/dgamma int phi_a = 0 exactly for every iterate: species volume is conserved
  to round-off by construction.
- gamma: stiffly accurate, L-stable ESDIRK (Kennedy-Carpenter ESDIRK3(2)4L[2]SA, or
  TR-BDF2 with its 3rd-order companion) with an embedded max-norm error estimate on
  phi and a step controller; each stage is a Newton solve (Jacobian of the local
  terms, the gdot_NL dependence on U_max as an exact rank-one Sherman-Morrison update,
  the 1/U_z factor lagged), one LU per step.  Output strains are reached by cubic
  Hermite dense output, which preserves the conserved volumes.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import closures

SPECIES_MONO = ("all",)
SPECIES_BI = ("large", "small")
KINDS = ("monodisperse", "bidisperse")
DOMAINS = ("half", "full")
METHODS = ("esdirk3", "trbdf2")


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
@dataclass(frozen=True)
class SBMParams:
    """Physical system and closures of the forward model (defaults: physics.md section 4).

    phi_m and K_n default to the chosen closure's values (0.68 / 0.75 Morris-Boulay,
    0.585 / 1 Boyer). For bidisperse suspensions the maximum packing in eta_s, eta_n
    is Eq. 18 (phi_mono_c, packing_c) instead of phi_m. The hindrance defaults to
    Richardson-Zaki (monodisperse) and Shauly (bidisperse).
    """

    kind: str = "monodisperse"
    H_y: float = 40.0
    f_D: float = 0.0288
    phi_B: float = 0.4
    lam: float = 0.6
    beta: float = 0.5
    closure: str = "morris-boulay"
    phi_m: float | None = None
    K_s: float = closures.K_S
    K_n: float | None = None
    lambda_2: float = closures.LAMBDA_2
    lambda_3: float = closures.LAMBDA_3
    mu_1: float = closures.MU_1_BOYER
    mu_2: float = closures.MU_2_BOYER
    I_0: float = closures.I_0_BOYER
    phi_mono_c: float = closures.PHI_MONO_C
    packing_c: float = closures.PACKING_C
    hindrance: str | None = None
    alpha: float = closures.ALPHA
    xi: float = 1.0
    eps_ab: float = 0.0
    eps_ba: float = 0.0

    def __post_init__(self):
        if self.phi_m is None:
            object.__setattr__(self, "phi_m", closures.PHI_M if self.closure != "boyer" else closures.PHI_M_BOYER)
        if self.K_n is None:
            object.__setattr__(self, "K_n", closures.K_N if self.closure != "boyer" else 1.0)
        if self.hindrance is None:
            object.__setattr__(self, "hindrance", "shauly" if self.kind == "bidisperse" else "richardson-zaki")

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
        allowed_h = closures.HINDRANCES if self.bidisperse else ("richardson-zaki", "miller-morris")
        if self.hindrance not in allowed_h:
            bad("hindrance", self.hindrance, " | ".join(allowed_h))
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
        if self.closure == "boyer":
            return (closures.eta_s_boyer(phi, pm, self.mu_1, self.mu_2, self.I_0),
                    closures.eta_n_boyer(phi, pm, self.K_n))
        return (closures.eta_s_morris_boulay(phi, pm, self.K_s),
                closures.eta_n_morris_boulay(phi, pm, self.K_n))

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
        if self.bidisperse:
            if self.hindrance.startswith("shauly"):
                tot = self.hindrance == "shauly-total"
                return np.stack([closures.hindrance_shauly(p, phis[0], phis[1], self.lam, tot,
                                                           self.phi_mono_c, self.packing_c) for p in phis])
            return np.stack([closures.hindrance(self.hindrance, p, alpha=self.alpha, phi_m=self.phi_m)
                             for p in phis])
        return closures.hindrance(self.hindrance, phis[0], alpha=self.alpha, phi_m=self.phi_m)[None]

    @property
    def mobility(self):
        return closures.mobility_prefactor(self.radii)


# =========================================================================== numerics
@dataclass(frozen=True)
class SBMNumerics:
    """Discretisation: n_y elements per half gap, Lagrange order, domain, time tolerance.

    tol is the local error tolerance on phi (max norm, absolute) per step.
    """

    n_y: int = 128
    order: int = 2
    domain: str = "half"
    tol: float = 1e-4
    method: str = "esdirk3"
    dt0: float = 1e-3
    max_steps: int = 100000

    def validate(self):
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
        return self


@dataclass(frozen=True)
class Tableau:
    """Stiffly accurate ESDIRK tableau (explicit first stage); b = last row of A."""

    name: str
    A: np.ndarray
    bhat: np.ndarray
    order: int

    @property
    def c(self):
        return self.A.sum(axis=1)

    @property
    def gamma(self):
        return self.A[-1, -1]


def _esdirk3():
    g = 1767732205903 / 4055673282236
    A = np.array([
        [0.0, 0.0, 0.0, 0.0],
        [g, g, 0.0, 0.0],
        [2746238789719 / 10658868560708, -640167445237 / 6845629431997, g, 0.0],
        [1471266399579 / 7840856788654, -4482444167858 / 7529755066697, 11266239266428 / 11593286722821, g],
    ])
    bhat = np.array([2756255671327 / 12835298489170, -10771552573575 / 22201958757719,
                     9247589265047 / 10645013368117, 2193209047091 / 5459859503100])
    return Tableau("esdirk3", A, bhat, 3)


def _trbdf2():
    d = 1.0 - math.sqrt(2.0) / 2.0
    w = math.sqrt(2.0) / 4.0
    A = np.array([[0.0, 0.0, 0.0], [d, d, 0.0], [w, w, d]])
    bhat = np.array([(1.0 - w) / 3.0, (3.0 * w + 1.0) / 3.0, d / 3.0])
    return Tableau("trbdf2", A, bhat, 2)


TABLEAUX = {"esdirk3": _esdirk3(), "trbdf2": _trbdf2()}


def _fd_step(phis, pmax):
    room = np.clip(pmax - np.sum(phis, axis=0), 1e-14, None)
    return np.minimum(1e-6, 1e-3 * room)


@dataclass
class SolveStats:
    steps: int = 0
    rejected: int = 0
    newton: int = 0
    lu: int = 0
    rhs: int = 0
    wall: float = 0.0


class ChannelSBM:
    """The discretised forward problem and its integrator (one instance per run)."""

    def __init__(self, params: SBMParams, numerics: SBMNumerics = SBMNumerics()):
        from skfem import Basis, BilinearForm, ElementLineP1, ElementLineP2, MeshLine, asm
        from skfem.element import ElementLinePp

        self.params = params.validate()
        self.num = numerics.validate()
        self.tableau = TABLEAUX[self.num.method]
        p = self.params
        h = p.h
        n = self.num.n_y
        length = h if self.num.domain == "half" else 2.0 * h
        self.length = length
        nel = n if self.num.domain == "half" else 2 * n
        self.vertices = np.linspace(0.0, length, nel + 1)
        mesh = MeshLine(self.vertices)
        element = {1: ElementLineP1(), 2: ElementLineP2()}.get(self.num.order) or ElementLinePp(self.num.order)
        self.element = element
        basis = Basis(mesh, element, intorder=2 * self.num.order + 3)
        self.basis = basis
        self.ndof = basis.N
        self.ns = len(p.species)
        dofs = basis.element_dofs  # (nloc, nel)
        nloc, ne = dofs.shape
        nq = basis.X.shape[1]
        rows = np.arange(ne * nq).reshape(ne, nq)
        R = np.broadcast_to(rows[None], (nloc, ne, nq))
        C = np.broadcast_to(dofs[:, :, None], (nloc, ne, nq))
        val = np.stack([np.asarray(basis.basis[l][0]) for l in range(nloc)])
        grd = np.stack([basis.basis[l][0].grad[0] for l in range(nloc)])
        shape = (ne * nq, self.ndof)
        self.B = sp.csr_matrix((val.ravel(), (R.ravel(), C.ravel())), shape=shape)
        self.D = sp.csr_matrix((grd.ravel(), (R.ravel(), C.ravel())), shape=shape)
        self.W = basis.dx.ravel()
        self.yq = np.asarray(basis.global_coordinates())[0].ravel()
        self.ydof = basis.doflocs[0]
        self.nq, self.ne = nq, ne
        self.Bt, self.Dt = self.B.T.tocsr(), self.D.T.tocsr()

        @BilinearForm
        def mass(u, v, _):
            return u * v

        M = asm(mass, basis).tocsc()
        self.M = M
        self.Mblk = sp.block_diag([M] * self.ns, format="csc")
        self._Mlu = spla.splu(self.Mblk)
        # local antiderivative int_{y_q}^{y_R} phi_h dy for the bulk velocity
        X = basis.X[0]
        gx, gw = np.polynomial.legendre.leggauss(8)
        Cloc = np.zeros((nq, nloc))
        for q, xq in enumerate(X):
            pts = xq + (1.0 - xq) * (gx + 1.0) / 2.0
            wts = (1.0 - xq) / 2.0 * gw
            for l in range(nloc):
                Cloc[q, l] = wts @ element.lbasis(pts[None], l)[0]
        he = np.diff(self.vertices)
        Pv = he[None, :, None] * np.broadcast_to(Cloc.T[:, None, :], (nloc, ne, nq))
        self.Ploc = sp.csr_matrix((Pv.ravel(), (R.ravel(), C.ravel())), shape=shape)
        self.qelem = np.repeat(np.arange(ne), nq)
        self.U_weight = 1.0 if self.num.domain == "half" else 0.5
        self.stats = SolveStats()

    # ------------------------------------------------------------------ state helpers
    def split(self, x):
        return x.reshape(self.ns, self.ndof)

    def initial_state(self):
        return np.repeat(self.params.bulk, self.ndof).astype(float)

    def volumes(self, x):
        """int phi_a dy for each species (exact for the FE field)."""
        return np.array([self.W @ (self.B @ ph) for ph in self.split(x)])

    def admissible(self, x):
        Phi = self.split(x)
        Pq = np.stack([self.B @ ph for ph in Phi])
        for P in (Phi, Pq):
            if not np.all(np.isfinite(P)) or P.min() < 0.0:
                return False
            if np.any(np.sum(P, axis=0) >= self.params.max_packing(P)):
                return False
        return True

    def _scales(self, Phi):
        p = self.params
        Pq = np.stack([self.B @ ph for ph in Phi])
        gdot = p.shear_rate(Pq, self.yq)
        U_max = self.U_weight * (self.W @ np.abs(gdot))
        phi_tot_nodal = Phi.sum(axis=0)
        phi_q = Pq.sum(axis=0)
        Ie = (self.W * phi_q).reshape(self.ne, self.nq).sum(axis=1)
        tail = np.concatenate([np.cumsum(Ie[::-1])[::-1][1:], [0.0]])
        upper = self.Ploc @ phi_tot_nodal + tail[self.qelem]
        U_z = (self.W @ (gdot * upper)) / Ie.sum()
        return Pq, U_max, U_z

    def rhs(self, x):
        """F(Phi) with M dPhi/dgamma = F; returns (F, U_z)."""
        p = self.params
        self.stats.rhs += 1
        Phi = self.split(x)
        Pq, U_max, U_z = self._scales(Phi)
        gnl = p.nonlocal_rate(U_max)
        S = p.normal_stress(Phi, self.ydof, gnl)
        G = np.stack([self.D @ s for s in S])
        f = p.hindrances(Pq)
        j = (p.mobility[:, None] * f) * (p.coupling @ G)
        c = p.h / U_z
        F = np.concatenate([c * (self.Dt @ (self.W * ja)) for ja in j])
        return F, U_z

    def jacobian(self, x):
        """(J_local, u, v): dF/dPhi = J_local + u v^T with the 1/U_z factor frozen."""
        p = self.params
        Phi = self.split(x)
        Pq, U_max, U_z = self._scales(Phi)
        gnl = p.nonlocal_rate(U_max)
        c = p.h / U_z
        S = p.normal_stress(Phi, self.ydof, gnl)
        G = np.stack([self.D @ s for s in S])
        f = p.hindrances(Pq)
        m = p.mobility
        E = p.coupling
        EG = E @ G
        pm_n = p.max_packing(Phi)
        pm_q = p.max_packing(Pq)
        dn = _fd_step(Phi, pm_n)
        dq = _fd_step(Pq, pm_q)
        ns = self.ns
        blocks = [[None] * ns for _ in range(ns)]
        dS = []
        dfq = []
        dinv_eta = []
        for k in range(ns):
            e = np.zeros((ns, 1))
            e[k] = 1.0
            dS.append((p.normal_stress(Phi + e * dn, self.ydof, gnl)
                       - p.normal_stress(Phi - e * dn, self.ydof, gnl)) / (2 * dn))
            dfq.append((p.hindrances(Pq + e * dq) - p.hindrances(Pq - e * dq)) / (2 * dq))
            dinv_eta.append((1.0 / p.viscosities(Pq + e * dq)[0] - 1.0 / p.viscosities(Pq - e * dq)[0]) / (2 * dq))
        for a in range(ns):
            for k in range(ns):
                Jak = self.Dt @ sp.diags(c * self.W * m[a] * dfq[k][a] * EG[a]) @ self.B
                for i in range(ns):
                    if E[a, i] != 0.0:
                        Jak = Jak + self.Dt @ sp.diags(c * self.W * m[a] * f[a] * E[a, i]) @ self.D @ sp.diags(dS[k][i])
                blocks[a][k] = Jak
        J = sp.bmat(blocks, format="csc")
        if p.xi == 0.0:
            return J, None, None
        dS_dg = p.normal_stress(Phi, self.ydof, 1.0) - p.normal_stress(Phi, self.ydof, 0.0)
        dG = np.stack([self.D @ s for s in dS_dg])
        u = np.concatenate([c * (self.Dt @ (self.W * m[a] * f[a] * (E @ dG)[a])) for a in range(ns)])
        scale = p.xi / p.h**2 * self.U_weight
        absfy = np.abs(p.f_D * (p.h - self.yq))
        v = np.concatenate([scale * (self.Bt @ (self.W * absfy * dinv_eta[k])) for k in range(ns)])
        return J, u, v

    # ------------------------------------------------------------------ integrator
    def _newton_matrix(self, x, theta):
        J, u, v = self.jacobian(x)
        lu = spla.splu((self.Mblk - theta * J).tocsc())
        self.stats.lu += 1
        if u is None:
            return lambda b: lu.solve(b)
        z = lu.solve(theta * u)
        denom = 1.0 - v @ z

        def solve(b):
            y0 = lu.solve(b)
            return y0 + z * (v @ y0) / denom
        return solve

    def _stage(self, base, theta, guess, solve, xtol):
        """Solve M Y - theta F(Y) = base by (simplified) Newton; returns (Y, F, U_z) or None."""
        Y = guess.copy()
        prev = np.inf
        for it in range(12):
            F, U_z = self.rhs(Y)
            R = self.M_apply(Y) - theta * F - base
            dY = -solve(R)
            self.stats.newton += 1
            for _ in range(8):  # damp the update until phi stays in [0, phi_max)
                if self.admissible(Y + dY):
                    break
                dY = 0.5 * dY
            else:
                return None
            Y = Y + dY
            nrm = np.max(np.abs(dY))
            if nrm <= xtol:
                F, U_z = self.rhs(Y)
                return Y, F, U_z
            if it >= 2 and nrm > 0.9 * prev:
                return None
            prev = nrm
        return None

    def M_apply(self, x):
        return self.Mblk @ x

    def integrate(self, gamma_out, progress=False, callback=None):
        """Integrate from the uniform state at gamma = 0 to max(gamma_out).

        Returns (states (ngo, ns*ndof), times t(gamma_out), U_z(gamma_out)).
        """
        gamma_out = np.asarray(gamma_out, dtype=float)
        if gamma_out.ndim != 1 or gamma_out.size == 0 or gamma_out.min() < 0 or np.any(np.diff(gamma_out) < 0):
            raise SBMError("sbm: output strains must be a non-empty increasing list of values >= 0")
        tab = self.tableau
        tol = self.num.tol
        xtol = max(1e-3 * tol, 1e-13)
        g_end = float(gamma_out[-1])
        t0 = _time.perf_counter()
        x = self.initial_state()
        F0, U0 = self.rhs(x)
        xdot = self._Mlu.solve(F0)
        gam, tim = 0.0, 0.0
        out = np.empty((gamma_out.size, x.size))
        out_t = np.empty(gamma_out.size)
        out_U = np.empty(gamma_out.size)
        k_out = 0
        while k_out < gamma_out.size and gamma_out[k_out] <= 0.0:
            out[k_out], out_t[k_out], out_U[k_out] = x, 0.0, U0
            k_out += 1
        dt = min(self.num.dt0, g_end) if g_end > 0 else 0.0
        bar = None
        if progress and g_end > 0:
            from tqdm import tqdm
            bar = tqdm(total=g_end, unit="strain", desc="sbm", leave=False,
                       bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} [{elapsed}<{remaining}, {rate_fmt}]")
        s = tab.A.shape[0]
        Fs = [None] * s
        Us = [None] * s
        while gam < g_end * (1 - 1e-14) and k_out < gamma_out.size:
            if self.stats.steps + self.stats.rejected >= self.num.max_steps:
                raise SBMSolveError(f"sbm: more than {self.num.max_steps} steps before gamma = {g_end:g}")
            dt = min(dt, g_end - gam)
            theta = dt * tab.gamma
            solve = self._newton_matrix(x, theta)
            Fs[0], Us[0] = F0, U0
            ok = True
            fresh = False
            for i in range(1, s):
                base = self.Mblk @ x + dt * sum(tab.A[i, jj] * Fs[jj] for jj in range(i))
                guess = x + dt * tab.c[i] * xdot
                if not self.admissible(guess):
                    guess = x.copy()
                res = self._stage(base, theta, guess, solve, xtol)
                if res is None and not fresh:
                    solve = self._newton_matrix(x if i == 1 else Ys, theta)
                    fresh = True
                    res = self._stage(base, theta, guess, solve, xtol)
                if res is None:
                    ok = False
                    break
                Ys, Fs[i], Us[i] = res
            if not ok:
                self.stats.rejected += 1
                dt *= 0.25
                if dt < 1e-12 * max(1.0, gam):
                    raise SBMSolveError(
                        f"sbm: step size underflow at gamma = {gam:.6g}: the state left [0, phi_max) "
                        f"(max phi = {self.split(x).sum(axis=0).max():.6g}); the local model jams without xi > 0")
                continue
            b = tab.A[-1]
            errv = self._Mlu.solve(dt * sum((b[jj] - tab.bhat[jj]) * Fs[jj] for jj in range(s)))
            err = np.max(np.abs(errv)) / tol
            if err > 1.0:
                self.stats.rejected += 1
                dt *= max(0.2, 0.9 * err ** (-1.0 / 3.0))
                continue
            x_new = Ys
            xdot_new = self._Mlu.solve(Fs[-1])
            t_new = tim + dt * sum(b[jj] * self.params.h / Us[jj] for jj in range(s))
            g_new = gam + dt
            while k_out < gamma_out.size and gamma_out[k_out] <= g_new * (1 + 1e-14):
                th = (gamma_out[k_out] - gam) / dt
                h00, h10 = 2 * th**3 - 3 * th**2 + 1, th**3 - 2 * th**2 + th
                h01, h11 = -2 * th**3 + 3 * th**2, th**3 - th**2
                out[k_out] = h00 * x + h10 * dt * xdot + h01 * x_new + h11 * dt * xdot_new
                tp = self.params.h / U0
                tq = self.params.h / Us[-1]
                out_t[k_out] = h00 * tim + h10 * dt * tp + h01 * t_new + h11 * dt * tq
                out_U[k_out] = (1 - th) * U0 + th * Us[-1]
                k_out += 1
            if bar is not None:
                bar.update(min(g_new, g_end) - bar.n)
            x, xdot, F0, U0, gam, tim = x_new, xdot_new, Fs[-1], Us[-1], g_new, t_new
            self.stats.steps += 1
            if callback is not None:
                callback(gam, x)
            dt *= min(5.0, max(0.2, 0.9 * max(err, 1e-10) ** (-1.0 / 3.0)))
        if bar is not None:
            bar.close()
        self.stats.wall += _time.perf_counter() - t0
        return out, out_t, out_U

    # ------------------------------------------------------------------ evaluation
    def probes(self, y):
        """Sparse (value, derivative) evaluation matrices at points y of the computational domain.

        The derivative at a vertex is the mean of the two one-sided derivatives.
        """
        y = np.asarray(y, dtype=float)
        v = self.vertices
        if y.min() < v[0] - 1e-12 or y.max() > v[-1] + 1e-12:
            raise SBMError(f"sbm: probe points leave the domain [0, {v[-1]:g}]")
        dofs = self.basis.element_dofs
        nloc = dofs.shape[0]
        rows, cols, vals, ders = [], [], [], []
        for side in (0, 1):
            e = np.searchsorted(v, y, side="right" if side == 0 else "left") - 1
            e = np.clip(e, 0, self.ne - 1)
            he = v[e + 1] - v[e]
            X = np.clip((y - v[e]) / he, 0.0, 1.0)
            for l in range(nloc):
                phi, dphi = self.element.lbasis(X[None], l)
                rows.append(np.arange(y.size))
                cols.append(dofs[l, e])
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


# =========================================================================== library entry
def default_y(H_y, n=201):
    return np.linspace(0.0, H_y, n)


def solve_forward(params: SBMParams | None = None, numerics: SBMNumerics | None = None, *,
                  y=None, gamma=None, progress=False, **overrides):
    """Integrate the forward SBM from the uniform state and return Profiles on the (y, gamma) grid.

    ``overrides`` are SBMParams or SBMNumerics fields (e.g. ``phi_B=0.45, n_y=128``).
    y defaults to 201 points across [0, H_y]; gamma to 0, 1, ..., 400 (41 values).
    """
    from .profiles import Profiles

    params = params or SBMParams()
    numerics = numerics or SBMNumerics()
    pkeys = set(SBMParams.__dataclass_fields__)
    nkeys = set(SBMNumerics.__dataclass_fields__)
    unknown = set(overrides) - pkeys - nkeys
    if unknown:
        raise SBMError(f"sbm: unknown parameter(s) {', '.join(sorted(unknown))}")
    params = replace(params, **{k: v for k, v in overrides.items() if k in pkeys})
    numerics = replace(numerics, **{k: v for k, v in overrides.items() if k in nkeys})
    params.validate()
    numerics.validate()
    y = default_y(params.H_y) if y is None else np.asarray(y, dtype=float)
    gamma = np.linspace(0.0, 400.0, 41) if gamma is None else np.asarray(gamma, dtype=float)
    solver = ChannelSBM(params, numerics)
    states, times, _ = solver.integrate(gamma, progress=progress)
    return to_profiles(solver, states, times, y, gamma)


def to_profiles(solver: ChannelSBM, states, times, y, gamma):
    """Pack integrated states into Profiles (fields per species, scalar series in attrs)."""
    from .profiles import Profiles

    p = solver.params
    per = [solver.fields(x, y) for x in states]
    names = per[0][0].keys()
    fields = {sp_name: {f: np.stack([pp[0][sp_name][f] for pp in per], axis=1) for f in per[0][0][sp_name]}
              for sp_name in names}
    attrs = {k: v for k, v in asdict(p).items() if v is not None}
    attrs.update({f"num_{k}": v for k, v in asdict(solver.num).items()})
    attrs.update(source="sbm", sigma_w=p.f_D * p.h, radius_large=1.0, phi_B=p.phi_B, H_y=p.H_y, f_D=p.f_D,
                 bulk_velocity=[pp[1]["U_z"] for pp in per], centreline_velocity=[pp[1]["U_max"] for pp in per],
                 gdot_nl=[pp[1]["gdot_nl"] for pp in per], time=[float(t) for t in times],
                 volumes=[solver.volumes(x).tolist() for x in states],
                 stats=asdict(solver.stats))
    if p.bidisperse:
        attrs["radius_small"] = p.lam
        attrs["lambda"] = attrs.pop("lam")
    else:
        for k in ("lam", "beta", "eps_ab", "eps_ba", "phi_mono_c", "packing_c"):
            attrs.pop(k, None)
    return Profiles(y, gamma, fields, attrs)
