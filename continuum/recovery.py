"""Least-squares variational stress recovery: flux and volume fraction -> sigma_22.

The problem (paper Eqs. 13, 15, 21 and Appendix A.2; docs/physics.md section 5), on
Omega = (y0, y1) x (gamma0, gamma1) with species a, b, ...:

    (B s)_a = k_a sum_b E_ab ds_b/dy,     k_a = 2 a_a^2 / (9 mu) f_a(phi)

    a(s, t) = sum_a int_Omega (B s)_a (B t)_a dOmega + C sum_a int_Gamma s_a t_a dgamma
    L(t)    = sum_a int_Omega j_a (B t)_a dOmega     + C sum_a int_Gamma g_a t_a dgamma

with Gamma the line y = y0, g the boundary stress, E the coupling matrix (ones on
the diagonal, E_ab = eps_ab). The exact minimiser satisfies B s = j and s = g on
Gamma: ds/dy = E^-1 (j / k).  Its energy norm is ||e||_a = a(e, e)^(1/2).

How data reaches the quadrature points: the (y, gamma) grid data of phi and j
are interpolated by tensor-product splines (scipy ``RectBivariateSpline``,
cubic when the grid has at least 4 points in a direction, else linear); k is
then evaluated from the interpolated phi through the hindrance function at each
quadrature point (interpolating phi rather than k keeps k positive).  The cubic
spline adds an O(h^4) data error for smooth data on a grid of spacing h, far
below the Q1/Q2 discretisation error at the default meshes; for noisy data the
spline interpolates the noise, which the least-squares problem then averages
over each element.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import closures
from .settings import setting

DEFAULT_C = 0.1
WALL_OFFSET = 5.0  # eps_w in units of a: the recovery window starts 5a from each wall
COND_WARN = 1e-2   # warn when 1 - eps_ab eps_ba falls below this


class RecoveryError(ValueError):
    """Ill-posed recovery request; the message is one line."""


class ConditioningWarning(UserWarning):
    """The coupling matrix is close to singular."""


def coupling_matrix(species, eps_ab=0.0, eps_ba=0.0):
    """E = [[1, eps_ab], [eps_ba, 1]] for two species, [[1]] for one.

    eps_ab eps_ba = 1 makes E singular: the phase stresses are then not
    separately determined, and this is a RecoveryError.
    """
    ns = len(species)
    if ns == 1:
        if eps_ab or eps_ba:
            raise RecoveryError("coupling eps_ab/eps_ba needs two species (bidisperse data)")
        return np.ones((1, 1))
    if ns != 2:
        raise RecoveryError(f"recovery handles one or two species, got {ns}")
    det = 1.0 - eps_ab * eps_ba
    if abs(det) <= 1e-12:
        raise RecoveryError(
            f"eps_ab * eps_ba = {eps_ab * eps_ba:g} makes the coupled problem singular; allowed: product != 1")
    if abs(det) < COND_WARN:
        warnings.warn(f"1 - eps_ab*eps_ba = {det:.3g}: the coupled recovery is ill-conditioned "
                      f"(condition number of E ~ {np.linalg.cond([[1, eps_ab], [eps_ba, 1]]):.3g})",
                      ConditioningWarning, stacklevel=2)
    return np.array([[1.0, eps_ab], [eps_ba, 1.0]])


@dataclass(frozen=True)
class RecoverySettings:
    """Settings of the least-squares recovery (the problem's closures and the FE solve); the
    [recover] scene keys and the ``recover`` flags are made from these fields."""

    window: tuple | None = setting(None, "[y0, y1, gamma0, gamma1] of the data recovered", kind=list, item=float,
                                   length=4, none="the data's range, y clipped to [5a, H_y - 5a]")
    C: float = setting(DEFAULT_C, "weight C of the boundary term at y0", lo=0, lo_open=True)
    hindrance: str | None = setting(None, "hindrance function f(phi) of the flux", kind=str,
                                    choices=closures.HINDRANCES, none="richardson-zaki (mono), shauly (bi)")
    alpha: float = closures.ALPHA_PARAMETER.setting()
    phi_m: float = closures.PHI_M_PARAMETER.setting(doc="maximum packing of the hindrance")
    eps_ab: float = setting(0.0, "Eq. 21 coupling of the small-phase stress into the large flux (bidisperse)",
                            lo=0, hi=1)
    eps_ba: float = setting(0.0, "Eq. 21 coupling of the large-phase stress into the small flux (bidisperse)",
                            lo=0, hi=1)
    phi_field: str = setting("auto", "volume fraction in k f(phi): auto takes phi_smoothed when present",
                             choices=("auto", "phi", "phi_smoothed"))
    order: int = setting(2, "FE element order (Q1 or Q2)", choices=(1, 2))
    mesh: tuple = setting((64, 32), "FE cells in y and gamma", item=int, length=2, lo=1, hi=2048)


_REC = RecoverySettings()


@dataclass
class RecoveryProblem:
    """The least-squares recovery problem: coefficients as callables of (y, gamma).

    ``k(y, gamma)``, ``j(y, gamma)`` return arrays (ns, *y.shape); ``g(gamma)``
    returns (ns, *gamma.shape); ``exact`` (optional) returns the exact sigma.
    """

    species: tuple
    window: tuple
    k: Callable
    j: Callable
    g: Callable
    coupling: np.ndarray = field(default_factory=lambda: np.ones((1, 1)))
    C: float = DEFAULT_C
    exact: Optional[Callable] = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        y0, y1, g0, g1 = map(float, self.window)
        if not (y1 > y0 and g1 > g0):
            raise RecoveryError(f"empty recovery window y in [{y0:g}, {y1:g}], gamma in [{g0:g}, {g1:g}]")
        self.window = (y0, y1, g0, g1)
        self.coupling = np.asarray(self.coupling, dtype=float)
        if self.coupling.shape != (len(self.species),) * 2:
            raise RecoveryError("coupling matrix does not match the number of species")
        if not (np.isfinite(self.C) and self.C > 0):
            raise RecoveryError(f"boundary weight C = {self.C!r}; allowed: C > 0")

    @property
    def ns(self):
        return len(self.species)

    def sigma_derivative(self, y, gamma):
        """ds/dy of the exact minimiser, E^-1 (j / k), shape (ns, *shape)."""
        q = self.j(y, gamma) / self.k(y, gamma)
        Einv = np.linalg.inv(self.coupling)
        return np.einsum("ab,b...->a...", Einv, q)

    def exact_minimiser(self, y, gamma, n=64):
        """sigma = g + int_{y0}^{y} E^-1 j/k dy' by Gauss-Legendre quadrature (n points).

        Independent of any mesh: the reference for data given on a grid.
        """
        y = np.asarray(y, dtype=float)
        gamma = np.broadcast_to(np.asarray(gamma, dtype=float), y.shape)
        y0 = self.window[0]
        xi, wi = np.polynomial.legendre.leggauss(n)
        half = 0.5 * (y - y0)
        ys = y0 + half[..., None] * (xi + 1.0)
        gs = np.broadcast_to(gamma[..., None], ys.shape)
        d = self.sigma_derivative(ys, gs)
        integral = np.sum(d * wi, axis=-1) * half
        return self.g(gamma) + integral

    # ------------------------------------------------------------------ data
    @classmethod
    def from_profiles(cls, profiles, species=None, window=None, hindrance=None, alpha=_REC.alpha,
                      phi_m=_REC.phi_m, coupling=(_REC.eps_ab, _REC.eps_ba), C=_REC.C, boundary_stress=None,
                      mu=1.0, phi_field=_REC.phi_field, packing=(closures.PHI_MONO_C, closures.PACKING_C),
                      parameters=None):
        """Build the problem from Profiles data (phi and flux per species).

        species: None picks ("all",) for monodisperse data and ("large", "small")
        for bidisperse data. window: (y0, y1, gamma0, gamma1); None gives the
        data's y-range clipped to [5a, H_y - 5a] when H_y is known, and its whole
        strain range. A window may reach up to one grid step beyond the data (a
        Gauss-Legendre grid on (a, b) holds neither a nor b). boundary_stress: g at
        y = y0, a number, or values on the data's strains (ng,) or (ns, ng); None
        takes it from the data's sigma22 at y0. phi_field: the volume fraction that
        sets k ("phi", "phi_smoothed", or "auto": the smoothed one when present).
        hindrance: a registered name (continuum.closures); alpha, phi_m, packing =
        (phi_mono_c, c) of Eq. 18, and ``parameters`` ({name: value}, those of other
        registered hindrances) are its parameters.
        """
        if species is None:
            species = ("large", "small") if profiles.bidisperse() else ("all",)
        species = tuple(species)
        if phi_field == "auto":
            phi_field = "phi_smoothed" if all(profiles.has("phi_smoothed", s) for s in species) else "phi"
        if phi_field not in ("phi", "phi_smoothed"):
            raise RecoveryError(f"phi_field {phi_field!r}; allowed: auto, phi, phi_smoothed")
        for sp_ in species:
            for name in (phi_field, "flux"):
                profiles.field(name, sp_)
        values = dict(parameters or {}, alpha=alpha, phi_m=phi_m, phi_mono_c=packing[0], packing_c=packing[1])
        law, hindrance = _hindrance_of(hindrance, species, values)
        y, gm = profiles.y, profiles.gamma
        if window is None:
            window = default_window(profiles)
        y0, y1, g0, g1 = map(float, window)
        problem = window_problem(window, y, gm)
        if problem:
            raise RecoveryError(problem)
        if len(species) == 1:
            pmax_data = float(profiles.field(phi_field, species[0]).max())
            if pmax_data >= phi_m:
                raise RecoveryError(f"volume fraction reaches {pmax_data:.4g} >= phi_m = {phi_m:g}; "
                                    "allowed: phi < phi_m")
        radii = {s: profiles.radius(s) for s in species}
        k = _mobility(law, values, species, radii, mu, {s: GridInterpolant(y, gm, profiles.field(phi_field, s))
                                                         for s in species})
        flux_i = {s: GridInterpolant(y, gm, profiles.field("flux", s)) for s in species}

        def j(yq, gq):
            return np.stack([flux_i[s](yq, gq) for s in species])

        g = _boundary(profiles, species, y0, boundary_stress)
        E = coupling_matrix(species, *coupling)
        return cls(species, (y0, y1, g0, g1), k, j, g, E, C,
                   meta={"hindrance": hindrance, "alpha": alpha, "phi_m": phi_m, "radii": radii,
                         "eps_ab": coupling[0], "eps_ba": coupling[1], "phi_field": phi_field})


def _hindrance_of(name, species, values):
    """(registered Hindrance, its name) of a recovery of ``species`` (None: the kind's default);
    a RecoveryError for an unknown name, one that does not apply, or a parameter out of bounds."""
    kind = closures.BI if len(species) == 2 else closures.MONO
    if name is None:
        name = closures.default_hindrance(kind)
    if name not in closures.HINDRANCES:
        raise RecoveryError(f"unknown hindrance {name!r}; allowed: {', '.join(closures.HINDRANCES)}")
    law = closures.hindrance_law(name)
    if kind not in law.applies:
        raise RecoveryError(f"the {name} hindrance needs {' or '.join(law.applies)} data; "
                            f"allowed for these: {', '.join(closures.hindrance_names(kind))}")
    for par in law.parameters:
        v = values.get(par.name, par.default)
        if not par.ok(v):
            raise RecoveryError(f"hindrance {name}: {par.name} = {v!r}; allowed: {par.allowed()}")
    return law, name


def _mobility(law, values, species, radii, mu, phi_i):
    """k(y, gamma) = 2 a^2 / (9 mu) f(phi) per species, with phi from the interpolants ``phi_i``."""
    lam = radii.get("small", 1.0) / radii.get("large", 1.0)

    def k(yq, gq):
        phis = {s: np.clip(phi_i[s](yq, gq), 0.0, None) for s in species}
        mix = dict(phi_L=phis["large"], phi_S=phis["small"], lam=lam) if len(species) == 2 else {}
        return np.stack([closures.mobility_prefactor(radii[s], mu) * law(phis[s], values, **mix) for s in species])
    return k


def _boundary(profiles, species, y0, boundary_stress):
    """g(gamma) at y = y0, (ns, ...): the data's sigma22 (None), a number per species, or a series."""
    y, gm = profiles.y, profiles.gamma
    if boundary_stress is None:
        if not all(profiles.has("sigma22", s) for s in species):
            raise RecoveryError("the data has no sigma22 for the boundary value at y0; "
                                "give --boundary-stress (a number)")
        sig_i = {s: GridInterpolant(y, gm, profiles.field("sigma22", s)) for s in species}

        def g(gq):
            gq = np.asarray(gq, dtype=float)
            return np.stack([sig_i[s](np.full_like(gq, y0), gq) for s in species])
        return g
    if np.ndim(boundary_stress) == 0 or np.size(boundary_stress) == len(species):
        gval = np.broadcast_to(np.asarray(boundary_stress, dtype=float), (len(species),)).copy()
        if not np.all(np.isfinite(gval)):
            raise RecoveryError("boundary stress is not finite")

        def g(gq):
            gq = np.asarray(gq, dtype=float)
            return np.stack([np.full_like(gq, v) for v in gval])
        return g
    gser = np.asarray(boundary_stress, dtype=float)
    if gser.ndim == 1:
        gser = np.broadcast_to(gser, (len(species), gser.size))
    if gser.shape != (len(species), gm.size):
        raise RecoveryError(f"boundary stress series has shape {gser.shape}; allowed: one value per strain "
                            f"of the data ({gm.size}) for each of {len(species)} species")
    if not np.all(np.isfinite(gser)):
        raise RecoveryError("boundary stress series has NaN or inf values")
    from scipy.interpolate import CubicSpline

    gspl = CubicSpline(gm, gser, axis=1) if gm.size >= 4 else None

    def g(gq):
        gq = np.clip(np.asarray(gq, dtype=float), gm[0], gm[-1])
        if gspl is None:
            return np.stack([np.interp(gq, gm, row) for row in gser])
        return gspl(gq)
    return g


def window_problem(window, y, gamma):
    """Why the recovery window [y0, y1, gamma0, gamma1] does not fit data on the grid ``y``, ``gamma``
    (empty; leaving the data by more than one grid step; fewer than 2 data points in y or gamma), as
    a one-line message naming what is allowed, or None. The recovery's own rule, which scene checks
    apply before any work."""
    y0, y1, g0, g1 = map(float, window)
    if not (y1 > y0 and g1 > g0):
        return f"empty recovery window y in [{y0:g}, {y1:g}], gamma in [{g0:g}, {g1:g}]; allowed: y0 < y1, gamma0 < gamma1"
    y, gamma = np.asarray(y, float), np.asarray(gamma, float)
    if y.size < 2 or gamma.size < 2:
        return None
    tol = 1e-9 * max(1.0, abs(y[-1]), abs(gamma[-1]))
    ty0, ty1 = y[1] - y[0] + tol, y[-1] - y[-2] + tol
    tg0, tg1 = gamma[1] - gamma[0] + tol, gamma[-1] - gamma[-2] + tol
    if y0 < y[0] - ty0 or y1 > y[-1] + ty1 or g0 < gamma[0] - tg0 or g1 > gamma[-1] + tg1:
        return (f"window y in [{y0:g}, {y1:g}], gamma in [{g0:g}, {g1:g}] leaves the data range "
                f"y in [{y[0]:g}, {y[-1]:g}], gamma in [{gamma[0]:g}, {gamma[-1]:g}] (by more than one grid step); "
                "allowed: a window inside the data")
    ny_in = int(np.sum((y >= y0 - tol) & (y <= y1 + tol)))
    ng_in = int(np.sum((gamma >= g0 - tol) & (gamma <= g1 + tol)))
    if ny_in < 2 or ng_in < 2:
        return (f"window y in [{y0:g}, {y1:g}], gamma in [{g0:g}, {g1:g}] holds {ny_in} x {ng_in} data points; "
                "allowed: a window with at least 2 data points in y and in gamma")
    return None


def default_window(profiles):
    """The data's range, y clipped to [5a, H_y - 5a] when H_y is known."""
    y, gm = profiles.y, profiles.gamma
    lo, hi = y[0], y[-1]
    if "H_y" in profiles.attrs:
        H = float(profiles.attrs["H_y"])
        lo, hi = max(lo, WALL_OFFSET), min(hi, H - WALL_OFFSET)
    return (float(lo), float(hi), float(gm[0]), float(gm[-1]))


class GridInterpolant:
    """Tensor-product spline through grid data f(y_i, gamma_k); evaluates at any points."""

    def __init__(self, y, gamma, values):
        from scipy.interpolate import RectBivariateSpline

        ky = 3 if len(y) >= 4 else 1
        kg = 3 if len(gamma) >= 4 else 1
        self.spline = RectBivariateSpline(y, gamma, values, kx=ky, ky=kg, s=0)
        self.y_range = (y[0], y[-1])
        self.g_range = (gamma[0], gamma[-1])

    def __call__(self, y, gamma):
        y = np.asarray(y, dtype=float)
        gamma = np.broadcast_to(np.asarray(gamma, dtype=float), y.shape)
        yc = np.clip(y, *self.y_range)
        gc = np.clip(gamma, *self.g_range)
        return self.spline.ev(yc.ravel(), gc.ravel()).reshape(y.shape)


# ---------------------------------------------------------------------- finite elements
def _forms():
    from skfem import BilinearForm, LinearForm

    @BilinearForm
    def lsq_stiffness(u, v, w):
        """(k E ds/dy, k E dt/dy) block: w.c = sum_a k_a^2 E_ab E_ac."""
        return w["c"] * u.grad[0] * v.grad[0]

    @LinearForm
    def lsq_load(v, w):
        """(j, k E dt/dy) block: w.r = sum_a j_a k_a E_ac."""
        return w["r"] * v.grad[0]

    @BilinearForm
    def boundary_mass(u, v, w):
        return w["C"] * u * v

    @LinearForm
    def boundary_load(v, w):
        return w["C"] * w["g"] * v

    return lsq_stiffness, lsq_load, boundary_mass, boundary_load


ELEMENTS = {1: "ElementQuad1", 2: "ElementQuad2"}


def make_mesh(window, shape, grading=None):
    """Tensor quad mesh of (ny, ngamma) cells on the window (x-coordinate = y).

    grading: None for uniform spacing, or a callable mapping [0, 1] -> [0, 1]
    (monotone) that places the y nodes (e.g. clustering near y0).
    """
    from skfem import MeshQuad

    y0, y1, g0, g1 = window
    ny, ng = shape
    if ny < 1 or ng < 1:
        raise RecoveryError(f"mesh shape {shape}; allowed: at least 1 x 1 cells")
    t = np.linspace(0.0, 1.0, ny + 1)
    if grading is not None:
        t = np.asarray(grading(t), dtype=float)
        if np.any(np.diff(t) <= 0) or abs(t[0]) > 1e-14 or abs(t[-1] - 1) > 1e-14:
            raise RecoveryError("mesh grading must map [0, 1] monotonically onto [0, 1]")
    ys = y0 + (y1 - y0) * t
    gs = np.linspace(g0, g1, ng + 1)
    return MeshQuad.init_tensor(ys, gs)


def make_basis(mesh, order=2, intorder=None):
    import skfem

    if order not in ELEMENTS:
        raise RecoveryError(f"element order {order}; allowed: {', '.join(map(str, ELEMENTS))}")
    elem = getattr(skfem, ELEMENTS[order])()
    return skfem.Basis(mesh, elem, intorder=intorder or 2 * order + 2)


def assemble_fe(problem, basis):
    """Assemble the block system (A, b) of the least-squares problem on ``basis``.

    Returns sparse A (ns*N x ns*N) and b (ns*N,), species-major ordering.
    """
    from skfem import FacetBasis, asm

    lsq_stiffness, lsq_load, boundary_mass, boundary_load = _forms()
    mesh = basis.mesh
    X = np.asarray(basis.global_coordinates())
    yq, gq = X[0], X[1]
    K = problem.k(yq, gq)  # (ns, nel, nqp)
    J = problem.j(yq, gq)
    if not (np.all(np.isfinite(K)) and np.all(K > 0)):
        raise RecoveryError("the hindrance k f(phi) is not positive and finite on the window "
                            "(volume fraction at or beyond its maximum?)")
    if not np.all(np.isfinite(J)):
        raise RecoveryError("the flux data is not finite on the window")
    E = problem.coupling
    ns = problem.ns
    y0 = problem.window[0]
    facets = mesh.facets_satisfying(lambda x: np.isclose(x[0], y0, atol=1e-12 * max(1.0, abs(y0))))
    fb = FacetBasis(mesh, basis.elem, facets=facets, intorder=basis.intorder if hasattr(basis, "intorder") else 6)
    gf = problem.g(np.asarray(fb.global_coordinates())[1])
    M = asm(boundary_mass, fb, C=problem.C)
    blocks = [[None] * ns for _ in range(ns)]
    rhs = []
    for b in range(ns):
        for c in range(ns):
            coef = np.einsum("a...,a,a->...", K**2, E[:, b], E[:, c])
            Abc = asm(lsq_stiffness, basis, c=coef)
            if b == c:
                Abc = Abc + M
            blocks[b][c] = Abc
        r = np.einsum("a...,a...,a->...", J, K, E[:, b])
        rhs.append(asm(lsq_load, basis, r=r) + asm(boundary_load, fb, C=problem.C, g=gf[b]))
    return sp.bmat(blocks, format="csr"), np.concatenate(rhs)


@dataclass
class FESolution:
    """Finite-element solution of the recovery: one scalar field per species."""

    problem: RecoveryProblem
    basis: object
    coefficients: np.ndarray  # (ns, N)
    timings: dict

    def _locate(self, pts):
        """Element index and reference coordinates of points on the tensor mesh.

        The mesh is a tensor grid of rectangles, so the element is found by
        bisection in each direction and the reference coordinates by the
        element's affine map (exact for rectangles); much cheaper than a
        general element finder and inverse mapping.
        """
        if not hasattr(self, "_cellmap"):
            mesh, mapping = self.basis.mesh, self.basis.mapping
            self._ys = np.unique(mesh.p[0])
            self._gs = np.unique(mesh.p[1])
            cen = mesh.p[:, mesh.t].mean(axis=1)
            ci = np.searchsorted(self._ys, cen[0]) - 1
            cj = np.searchsorted(self._gs, cen[1]) - 1
            self._cellmap = np.empty((self._ys.size - 1, self._gs.size - 1), dtype=np.int64)
            self._cellmap[ci, cj] = np.arange(mesh.t.shape[1])
            F = mapping.F(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))  # (2, nel, 3)
            self._origin = F[:, :, 0]
            self._edges = np.stack([F[:, :, 1] - F[:, :, 0], F[:, :, 2] - F[:, :, 0]], axis=-1)  # (2, nel, 2)
        i = np.clip(np.searchsorted(self._ys, pts[0], side="right") - 1, 0, self._ys.size - 2)
        j = np.clip(np.searchsorted(self._gs, pts[1], side="right") - 1, 0, self._gs.size - 2)
        cells = self._cellmap[i, j]
        M = np.moveaxis(self._edges[:, cells, :], 1, 0)  # (n, 2, 2)
        rhs = (pts - self._origin[:, cells]).T[..., None]
        loc = np.linalg.solve(M, rhs)[..., 0].T  # (2, n)
        return cells, loc[:, :, None]

    def _probe(self, y, gamma, grad=False):
        y = np.asarray(y, dtype=float)
        gamma = np.broadcast_to(np.asarray(gamma, dtype=float), y.shape)
        y0, y1, g0, g1 = self.problem.window
        pts = np.vstack([np.clip(y.ravel(), y0, y1), np.clip(gamma.ravel(), g0, g1)])
        b = self.basis
        cells, loc = self._locate(pts)
        rows, cols, vals = [], [], []
        n = pts.shape[1]
        for i in range(b.Nbfun):
            df = b.elem.gbasis(b.mapping, loc, i, tind=cells)[0]
            v = df.grad[0] if grad else np.asarray(df)
            rows.append(np.arange(n))
            cols.append(b.element_dofs[i, cells])
            vals.append(np.asarray(v).reshape(n))
        P = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(n, b.N)).tocsr()
        return P, y.shape

    def evaluate(self, y, gamma):
        """sigma at points (y, gamma): array (ns, *y.shape)."""
        P, shape = self._probe(y, gamma)
        return np.stack([(P @ c).reshape(shape) for c in self.coefficients])

    def derivative(self, y, gamma):
        """d sigma/dy at points, (ns, *shape)."""
        P, shape = self._probe(y, gamma, grad=True)
        return np.stack([(P @ c).reshape(shape) for c in self.coefficients])

    def implied_flux(self, y, gamma):
        """The flux the recovered stress implies, j_a = k_a sum_b E_ab ds_b/dy."""
        y = np.asarray(y, dtype=float)
        gamma = np.broadcast_to(np.asarray(gamma, dtype=float), y.shape)
        d = self.derivative(y, gamma)
        return self.problem.k(y, gamma) * np.einsum("ab,b...->a...", self.problem.coupling, d)

    @property
    def ndofs(self):
        return self.coefficients.size


DIRECT_MAX_DOFS = 20000
SOLVERS = ("auto", "direct", "pcg")


def strain_lumped_preconditioner(A, basis, ns):
    """Factorised preconditioner: A with its couplings in gamma lumped onto the diagonal.

    The operator has no gamma-derivatives, so the only coupling between strain
    levels is the (consistent) mass of the gamma basis functions. Moving every
    entry A[(s,i,m),(s',j,n)] to column (s',j,m) (row-sum lumping in gamma only)
    leaves one banded y-problem per gamma node; spectrally equivalent to A with
    constants independent of the mesh (those of lumped versus consistent mass),
    so preconditioned CG converges in a mesh-independent number of iterations,
    each costing O(dofs).
    """
    locs = basis.doflocs
    iy = np.unique(np.round(locs[0], 12), return_inverse=True)[1]
    ig = np.unique(np.round(locs[1], 12), return_inverse=True)[1]
    N = basis.N
    ny_nodes = iy.max() + 1
    ng_nodes = ig.max() + 1
    s_of = np.repeat(np.arange(ns), N)
    iy_all = np.tile(iy, ns)
    ig_all = np.tile(ig, ns)
    key = (ig_all * ny_nodes + iy_all) * ns + s_of  # gamma-major blocks, species interleaved: narrow bands
    lookup = np.full(ns * ny_nodes * ng_nodes, -1, dtype=np.int64)
    lookup[key] = np.arange(ns * N)
    C = A.tocoo()
    cols = lookup[(ig_all[C.row] * ny_nodes + iy_all[C.col]) * ns + s_of[C.col]]
    P = sp.coo_matrix((C.data, (key[C.row], key[cols])), shape=A.shape).tocsc()
    lu = spla.splu(P, permc_spec="NATURAL")  # block diagonal with banded blocks: no fill beyond the bands

    return spla.LinearOperator(A.shape, matvec=lambda r: _perm_solve(lu, key, r))


def _perm_solve(lu, key, r):
    z = np.empty_like(r)
    z[key] = r
    return lu.solve(z)[key]


def solve_system(A, b, basis, ns, solver="auto", rtol=1e-12):
    """Solve the SPD least-squares system; returns (x, info dict)."""
    if solver not in SOLVERS:
        raise RecoveryError(f"solver {solver!r}; allowed: {', '.join(SOLVERS)}")
    if solver == "direct" or (solver == "auto" and A.shape[0] <= DIRECT_MAX_DOFS):
        lu = spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
        return lu.solve(b), {"solver": "direct", "iterations": 0}
    M = strain_lumped_preconditioner(A, basis, ns)
    it = [0]

    def count(_):
        it[0] += 1

    x, info = spla.cg(A.tocsr(), b, M=M, rtol=rtol, atol=0.0, maxiter=2000, callback=count)
    if info != 0:
        res = float(np.linalg.norm(b - A @ x) / max(np.linalg.norm(b), 1e-300))
        warnings.warn(f"preconditioned CG stopped after {it[0]} iterations at relative residual {res:.3g}, "
                      f"above rtol {rtol:g}", RuntimeWarning, stacklevel=2)
        return x, {"solver": "pcg", "iterations": it[0], "residual": res, "converged": False}
    return x, {"solver": "pcg", "iterations": it[0]}


def recover_fe(problem, shape=_REC.mesh, order=_REC.order, grading=None, intorder=None, solver="auto"):
    """Solve the least-squares recovery with Q``order`` elements on a ``shape`` mesh.

    solver: "direct" (SuperLU, symmetric minimum-degree ordering), "pcg"
    (conjugate gradients preconditioned by the gamma-lumped operator,
    ``strain_lumped_preconditioner``), or "auto" (direct up to 20000 dofs).
    """
    t0 = time.perf_counter()
    mesh = make_mesh(problem.window, shape, grading)
    basis = make_basis(mesh, order, intorder)
    t1 = time.perf_counter()
    A, b = assemble_fe(problem, basis)
    t2 = time.perf_counter()
    x, info = solve_system(A, b, basis, problem.ns, solver)
    t3 = time.perf_counter()
    if not np.all(np.isfinite(x)):
        raise RecoveryError("the finite-element system could not be solved (non-finite solution)")
    return FESolution(problem, basis, x.reshape(problem.ns, basis.N),
                      {"mesh": t1 - t0, "assemble": t2 - t1, "solve": t3 - t2, **info})


# ---------------------------------------------------------------------- errors
def l2_error(problem, fn, ref=None, n=(96, 48)):
    """Relative and absolute L2 errors of fn against the exact minimiser (or ``ref``).

    Gauss-Legendre tensor quadrature with n points, mapped to the window; a
    quadrature independent of any mesh.
    """
    Y, G, W = gauss_grid(problem.window, n)
    ref_fn = ref or problem.exact or problem.exact_minimiser
    e = fn(Y, G) - ref_fn(Y, G)
    r = ref_fn(Y, G)
    abs_err = np.sqrt(np.sum(W * e**2))
    norm = np.sqrt(np.sum(W * r**2))
    return abs_err / norm, abs_err


def gauss_grid(window, n):
    y0, y1, g0, g1 = window
    xy, wy = np.polynomial.legendre.leggauss(n[0])
    xg, wg = np.polynomial.legendre.leggauss(n[1])
    ys = y0 + 0.5 * (y1 - y0) * (xy + 1)
    gs = g0 + 0.5 * (g1 - g0) * (xg + 1)
    Y, G = np.meshgrid(ys, gs, indexing="ij")
    W = np.outer(wy, wg) * 0.25 * (y1 - y0) * (g1 - g0)
    return Y, G, W


def rmse(a, b):
    """Root-mean-square difference over all points (paper Eq. 12)."""
    a, b = np.asarray(a), np.asarray(b)
    return float(np.sqrt(np.mean((a - b) ** 2)))
