"""Constitutive closures of the suspension balance model, in one place.

Every function takes volume fractions (scalars or numpy arrays) and returns the
dimensionless closure; viscosities are relative to the fluid viscosity mu. The
hindrance functions and viscosity laws are also registered objects (the end of this
module): value, derivative, parameters with bounds, and the suspensions they apply to.
Equation numbers refer to the paper (see ``docs/physics.md``).

Defaults are the values of docs/physics.md section 4: phi_m = 0.68, K_s = 0.1,
K_n = 0.75, Q = diag(1, 0.8, 0.5), alpha = 5, phi_mono^c = 0.59, c = 1.5.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from . import settings

PHI_M = 0.68
K_S = 0.1
K_N = 0.75
LAMBDA_2 = 0.8
LAMBDA_3 = 0.5
ALPHA = 5.0
PHI_MONO_C = 0.59
PACKING_C = 1.5


def _reduced(phi, phi_m):
    phi = np.asarray(phi, dtype=float)
    return phi / phi_m


# --------------------------------------------------------------------------- viscosities
def eta_s_morris_boulay(phi, phi_m=PHI_M, K_s=K_S):
    """Relative shear viscosity (Morris & Boulay 1999).

    eta_s = 1 + 2.5 phi (1 - phi/phi_m)^-1 + K_s (phi/phi_m)^2 (1 - phi/phi_m)^-2
    """
    r = _reduced(phi, phi_m)
    return 1.0 + 2.5 * np.asarray(phi) / (1.0 - r) + K_s * r**2 / (1.0 - r) ** 2


def eta_n_morris_boulay(phi, phi_m=PHI_M, K_n=K_N):
    """Relative normal viscosity (Morris & Boulay 1999).

    eta_n = K_n (phi/phi_m)^2 (1 - phi/phi_m)^-2
    """
    r = _reduced(phi, phi_m)
    return K_n * r**2 / (1.0 - r) ** 2


def stress_anisotropy(lambda_2=LAMBDA_2, lambda_3=LAMBDA_3):
    """Q = diag(1, lambda_2, lambda_3) in (flow, gradient, vorticity) = (z, y, x) order.

    Returned as the diagonal (Q_11, Q_22, Q_33) in the project's axis order
    x (spanwise, vorticity), y (gradient), z (flow): (lambda_3, lambda_2, 1).
    """
    return np.array([lambda_3, lambda_2, 1.0])


def packing_bidisperse(phi_L, phi_S, lam, phi_mono_c=PHI_MONO_C, c=PACKING_C):
    """Bidisperse maximum packing, Eq. 18.

    phi_c = phi_mono^c (1 + c |(a_L - a_S)/(a_L + a_S)|^(3/2)
            (phi_L/phi)^(3/2) (phi_S/phi)),  lam = a_S/a_L, phi = phi_L + phi_S.
    Where phi = 0 the composition is undefined and phi_mono^c is returned.
    """
    phi_L = np.asarray(phi_L, dtype=float)
    phi_S = np.asarray(phi_S, dtype=float)
    tot = phi_L + phi_S
    safe = np.where(tot > 0, tot, 1.0)
    xL = np.where(tot > 0, phi_L / safe, 0.0)
    xS = np.where(tot > 0, phi_S / safe, 0.0)
    size = abs((1.0 - lam) / (1.0 + lam)) ** 1.5
    return phi_mono_c * (1.0 + c * size * xL**1.5 * xS)


def eta_s_bidisperse(phi, phi_c):
    """Bidisperse relative shear viscosity, Eq. 17: eta_s = (1 - phi/phi_c)^-2."""
    return (1.0 - np.asarray(phi, dtype=float) / phi_c) ** -2


# --------------------------------------------------------------------------- hindrance
def hindrance_richardson_zaki(phi, alpha=ALPHA):
    """Richardson-Zaki sedimentation hindrance f = (1 - phi)^alpha (paper default alpha = 5)."""
    return (1.0 - np.asarray(phi, dtype=float)) ** alpha


def hindrance_miller_morris(phi, alpha=ALPHA, phi_m=PHI_M):
    """Miller & Morris 2006 hindrance f = (1 - phi/phi_m)(1 - phi)^(alpha - 1)."""
    phi = np.asarray(phi, dtype=float)
    return (1.0 - phi / phi_m) * (1.0 - phi) ** (alpha - 1.0)


def hindrance_shauly(phi_i, phi_L, phi_S, lam, total=False,
                     phi_mono_c=PHI_MONO_C, c=PACKING_C):
    """Bidisperse hindrance of species i, Eqs. 16-18 (Shauly et al. 1998).

    f_i = (1 - phi_i) / eta_s(phi),  eta_s = (1 - phi/phi_c)^-2,
    with phi_c from Eq. 18. The paper writes phi_i in the numerator (default);
    ``total=True`` uses the total volume fraction phi = phi_L + phi_S instead.
    """
    phi = np.asarray(phi_L, dtype=float) + np.asarray(phi_S, dtype=float)
    phi_c = packing_bidisperse(phi_L, phi_S, lam, phi_mono_c, c)
    num = 1.0 - (phi if total else np.asarray(phi_i, dtype=float))
    return num / eta_s_bidisperse(phi, phi_c)


def mobility_prefactor(radius, mu=1.0):
    """Stokes mobility prefactor 2 a^2 / (9 mu) of the migration flux (Eq. 10)."""
    return 2.0 * radius**2 / (9.0 * mu)


# --------------------------------------------------------------------------- Boyer et al. 2011
PHI_M_BOYER = 0.585
MU_1_BOYER = 0.32
MU_2_BOYER = 0.7
I_0_BOYER = 0.005


def viscous_number_boyer(phi, phi_m=PHI_M_BOYER):
    """Viscous number of dense suspensions, J = (phi_m/phi - 1)^2 (Boyer, Guazzelli & Pouliquen 2011)."""
    phi = np.asarray(phi, dtype=float)
    return (phi_m / phi - 1.0) ** 2


def friction_boyer(J, phi_m=PHI_M_BOYER, mu_1=MU_1_BOYER, mu_2=MU_2_BOYER, I_0=I_0_BOYER):
    """Macroscopic friction coefficient mu(J) = mu_1 + (mu_2 - mu_1)/(1 + I_0/J) + J + 2.5 phi_m J^(1/2)."""
    J = np.asarray(J, dtype=float)
    return mu_1 + (mu_2 - mu_1) / (1.0 + I_0 / J) + J + 2.5 * phi_m * np.sqrt(J)


def eta_s_boyer(phi, phi_m=PHI_M_BOYER, mu_1=MU_1_BOYER, mu_2=MU_2_BOYER, I_0=I_0_BOYER):
    """Relative shear viscosity eta_s = mu(J)/J of Boyer et al. 2011, J = (phi_m/phi - 1)^2.

    Written as eta_s = mu_1/J + (mu_2 - mu_1)/(J + I_0) + 1 + 2.5 phi (1 - phi/phi_m)^-1,
    which is the same expression and stays finite at phi = 0 (eta_s = 1).
    """
    phi = np.asarray(phi, dtype=float)
    inv_J = (phi / (phi_m - phi)) ** 2
    return (mu_1 * inv_J + (mu_2 - mu_1) * inv_J / (1.0 + I_0 * inv_J)
            + 1.0 + 2.5 * phi / (1.0 - phi / phi_m))


def eta_n_boyer(phi, phi_m=PHI_M_BOYER, K_n=1.0):
    """Relative normal viscosity of Boyer et al. 2011: eta_n = K_n (phi/phi_m)^2 (1 - phi/phi_m)^-2, K_n = 1.

    With K_n = 1 this is 1/J: the particle pressure is mu gdot / J.
    """
    r = _reduced(phi, phi_m)
    return K_n * r**2 / (1.0 - r) ** 2


# --------------------------------------------------------------------------- non-local shear rate
def shear_rate_nonlocal(U_max, h, a=1.0, xi=1.0):
    """Non-local shear rate gdot_NL = xi a U_max / h^2 (docs/physics.md section 4); xi = 0 switches it off.

    U_max is the centreline velocity, h the half height, a the particle (large) radius.
    It keeps the normal stress finite where the local shear rate vanishes (the centreline).
    """
    return xi * a * np.asarray(U_max, dtype=float) / h**2


# --------------------------------------------------------------------------- bidisperse stresses
def phase_stress_split(sigma, phi_i, phi):
    """Phase share of a particle stress in proportion to volume fraction: Sigma_i = (phi_i/phi) Sigma.

    Where phi = 0 the share is zero.
    """
    phi = np.asarray(phi, dtype=float)
    safe = np.where(phi > 0, phi, 1.0)
    return np.where(phi > 0, np.asarray(phi_i, dtype=float) / safe, 0.0) * sigma


def normal_stress_sbm(eta_n, gdot, gdot_nl=0.0, lambda_2=LAMBDA_2):
    """SBM wall-normal particle stress Sigma_22 = -mu lambda_2 eta_n (|gdot| + gdot_NL), mu = 1.

    The other normal components follow with Q: Sigma_ii = -Q_ii eta_n (|gdot| + gdot_NL).
    """
    return -lambda_2 * eta_n * (np.abs(gdot) + gdot_nl)


# =========================================================================== registered closures
# Hindrance functions and viscosity laws are classes registered by name. Each knows its value,
# its derivative d/dphi (the terms of the forward model's analytic Jacobian; None: central
# differences), its parameters with defaults and bounds, and the suspensions it applies to.
# The forward model (continuum.sbm), the recovery, the flux, the calibration and the scene
# schema read names, parameters, bounds and derivatives from here: a new hindrance is one class,
#
#     @register_hindrance
#     class Exponential(Hindrance):
#         name = "exponential"
#         parameters = (ALPHA_PARAMETER, Parameter("c", 1.0, "decay rate", fit_range=(0, 10)))
#         def value(self, phi, alpha, c, **_): ...
#         def derivative(self, phi, alpha, c): ...

MONO, BI = "monodisperse", "bidisperse"
#: Largest closure coefficient (K_s, K_n, lambda_2, ...: measured values are O(0.001) to O(10)); far
#: larger ones overflow the model's arithmetic and are refused as mistakes.
COEFFICIENT_MAX = 1e6
_SAME = object()


@dataclass(frozen=True)
class Parameter:
    """A closure parameter: default, bounds [lo, hi] (open with lo_open, hi_open) and meaning.

    fit_range: (lo, hi) of a calibration that fits the parameter itself; None: it is fitted in
    log scale (a positive coefficient).
    """

    name: str
    default: float
    doc: str
    lo: float | None = 0.0
    hi: float | None = COEFFICIENT_MAX
    lo_open: bool = False
    hi_open: bool = False
    fit_range: tuple | None = None

    def metadata(self, default=_SAME, doc=None, none=""):
        """The continuum.settings metadata of the parameter, with its 'default' (as settings.spec gives)."""
        md = settings.metadata(doc or self.doc, kind=float, lo=self.lo, hi=self.hi, lo_open=self.lo_open,
                               hi_open=self.hi_open, none=none)
        return dict(md, default=self.default if default is _SAME else default)

    def setting(self, default=_SAME, doc=None, none=""):
        """The dataclass field of the parameter (continuum.settings.setting), same bounds."""
        return settings.setting(self.default if default is _SAME else default, doc or self.doc, kind=float,
                                lo=self.lo, hi=self.hi, lo_open=self.lo_open, hi_open=self.hi_open, none=none)

    def allowed(self):
        """The allowed values in words, as the one-line errors print them."""
        return settings.allowed(self.metadata())

    def ok(self, value):
        return settings.value_ok(value, self.metadata())


ALPHA_PARAMETER = Parameter("alpha", ALPHA, "Richardson-Zaki exponent of the hindrance", lo_open=True)
PHI_M_PARAMETER = Parameter("phi_m", PHI_M, "maximum packing", hi=1.0, lo_open=True, hi_open=True,
                            fit_range=(0.05, 0.95))
K_S_PARAMETER = Parameter("K_s", K_S, "coefficient K_s of the particle shear viscosity eta_s")
K_N_PARAMETER = Parameter("K_n", K_N, "normal viscosity coefficient K_n", lo_open=True)
PHI_MONO_C_PARAMETER = Parameter("phi_mono_c", PHI_MONO_C, "Eq. 18 monodisperse packing (bidisperse)", hi=1.0,
                                 lo_open=True, hi_open=True, fit_range=(0.05, 0.95))
PACKING_C_PARAMETER = Parameter("packing_c", PACKING_C, "Eq. 18 coefficient c (bidisperse)")
MU_1_PARAMETER = Parameter("mu_1", MU_1_BOYER, "Boyer mu(J): mu_1")
MU_2_PARAMETER = Parameter("mu_2", MU_2_BOYER, "Boyer mu(J): mu_2")
I_0_PARAMETER = Parameter("I_0", I_0_BOYER, "Boyer mu(J): I_0")
#: The parameters of the bidisperse maximum packing phi_c of Eq. 18 (in eta_s, eta_n and Shauly).
PACKING_PARAMETERS = (PHI_MONO_C_PARAMETER, PACKING_C_PARAMETER)


class _Registry:
    """Registered closure objects of one kind, by name, in registration order."""

    def __init__(self, kind):
        self.kind = kind
        self.items = {}

    def register(self, cls):
        obj = cls()
        if not obj.name or obj.name == "auto":
            raise ValueError(f"a {self.kind} needs a name other than 'auto'")
        for par in obj.parameters:
            known = parameter(par.name)
            if known is not None and (known.lo, known.hi, known.lo_open, known.hi_open, known.fit_range) != (
                    par.lo, par.hi, par.lo_open, par.hi_open, par.fit_range):
                raise ValueError(f"{self.kind} {obj.name}: parameter {par.name} restates other bounds than "
                                 f"the registered one ({known.allowed()})")
        self.items[obj.name] = obj
        return cls

    def unregister(self, name):
        self.items.pop(name, None)

    def get(self, name):
        try:
            return self.items[name]
        except (KeyError, TypeError):
            raise ValueError(f"unknown {self.kind} {name!r}; allowed: {', '.join(self.items)}") from None

    def names(self, kind=None):
        return tuple(n for n, obj in self.items.items() if kind is None or kind in obj.applies)


class Names(Sequence):
    """The registered names of a registry (those applying to ``kind``), read when used: a class
    registered later is in it. ``("auto",) + names`` stays live."""

    live = True

    def __init__(self, registry, kind=None, prefix=()):
        self._registry, self._kind, self._prefix = registry, kind, tuple(prefix)

    def _names(self):
        return self._prefix + self._registry.names(self._kind)

    def __getitem__(self, i):
        return self._names()[i]

    def __len__(self):
        return len(self._names())

    def __radd__(self, other):
        return Names(self._registry, self._kind, tuple(other) + self._prefix)

    def __add__(self, other):
        return self._names() + tuple(other)

    def __eq__(self, other):
        return isinstance(other, (tuple, list, Names)) and self._names() == tuple(other)

    def __hash__(self):
        return hash((id(self._registry), self._kind, self._prefix))

    def __repr__(self):
        return repr(self._names())


_HINDRANCE_REGISTRY = _Registry("hindrance")
_LAW_REGISTRY = _Registry("closure")


def parameter(name):
    """The registered Parameter ``name`` (the first class that declares it), or None.

    Its bounds are the same wherever it is declared (registration checks); the default may be a
    closure's own (phi_m, K_n)."""
    for reg in (_HINDRANCE_REGISTRY, _LAW_REGISTRY):
        for obj in reg.items.values():
            for p in obj.parameters:
                if p.name == name:
                    return p
    return PACKING_PARAMETERS[0] if name == "phi_mono_c" else PACKING_PARAMETERS[1] if name == "packing_c" else None


def parameters(kind=None):
    """{name: Parameter} of every registered hindrance and closure (those applying to ``kind``)."""
    out = {}
    for reg in (_LAW_REGISTRY, _HINDRANCE_REGISTRY):
        for obj in reg.items.values():
            if kind is None or kind in obj.applies:
                for p in obj.parameters:
                    out.setdefault(p.name, p)
    return out



def own_values(obj, values):
    """{name: value} of the parameters of ``obj`` from ``values`` (their defaults where absent or None)."""
    return {p.name: (values[p.name] if values.get(p.name) is not None else p.default) for p in obj.parameters}


class Hindrance:
    """A hindrance function f(phi_i) of a species' migration flux (Eq. 10), dimensionless.

    Subclasses set ``name``, ``applies`` (the suspensions it is defined for), ``parameters``
    (Parameter records), ``default_for`` (the kinds whose default it is), write
    ``value(phi, *, phi_L, phi_S, lam, **parameters)`` and, for the forward model's analytic
    Jacobian, ``derivative(phi, **parameters)`` = df/dphi of the monodisperse form (left None,
    the Jacobian takes central differences of the value).
    """

    name = ""
    applies = (MONO, BI)
    parameters = ()
    default_for = ()
    derivative = None

    @property
    def analytic(self):
        return self.derivative is not None

    def value(self, phi, *, phi_L=None, phi_S=None, lam=None, **parameters):
        """f(phi) of the law; every registered Hindrance defines it (this base has no formula)."""
        raise NotImplementedError(f"{type(self).__name__} defines no value(); a Hindrance subclass must")

    def __call__(self, phi, values=None, *, phi_L=None, phi_S=None, lam=None):
        """f at species volume fraction ``phi`` with this hindrance's parameters taken from the dict
        ``values`` (defaults where absent; other keys are ignored: a caller may pass its whole closure set)."""
        return self.value(phi, phi_L=phi_L, phi_S=phi_S, lam=lam, **own_values(self, values or {}))


def register_hindrance(cls):
    """Register a Hindrance subclass by its name (class decorator)."""
    return _HINDRANCE_REGISTRY.register(cls)


def unregister_hindrance(name):
    _HINDRANCE_REGISTRY.unregister(name)


def hindrance_law(name):
    """The registered Hindrance ``name``; ValueError (one line, with the names) if there is none."""
    return _HINDRANCE_REGISTRY.get(name)


def hindrance_names(kind=None):
    """Live names of the hindrances that apply to ``kind`` (MONO, BI or None: all)."""
    return Names(_HINDRANCE_REGISTRY, kind)


def default_hindrance(kind):
    """The default hindrance of a ``kind`` of suspension (richardson-zaki mono, shauly bi)."""
    return next(n for n, h in _HINDRANCE_REGISTRY.items.items() if kind in h.default_for)


def hindrance(name, phi_i, *, phi_L=None, phi_S=None, lam=None, **parameters):
    """Evaluate the registered hindrance ``name`` for species volume fraction phi_i.

    Monodisperse forms use phi_i; the bidisperse ones (Shauly) also need phi_L, phi_S and lam.
    ``parameters`` (alpha, phi_m, phi_mono_c, packing_c, ...) default to the hindrance's own
    defaults; keys it does not have are ignored.
    """
    return hindrance_law(name)(phi_i, parameters, phi_L=phi_L, phi_S=phi_S, lam=lam)


@register_hindrance
class RichardsonZaki(Hindrance):
    """f = (1 - phi)^alpha (Richardson & Zaki; paper default alpha = 5)."""

    name = "richardson-zaki"
    parameters = (ALPHA_PARAMETER,)
    default_for = (MONO,)

    def value(self, phi, *, alpha, **_):
        return hindrance_richardson_zaki(phi, alpha)

    def derivative(self, phi, *, alpha):
        return -alpha * (1.0 - phi) ** (alpha - 1.0)


@register_hindrance
class MillerMorris(Hindrance):
    """f = (1 - phi/phi_m)(1 - phi)^(alpha - 1) (Miller & Morris 2006)."""

    name = "miller-morris"
    parameters = (ALPHA_PARAMETER, PHI_M_PARAMETER)

    def value(self, phi, *, alpha, phi_m, **_):
        return hindrance_miller_morris(phi, alpha, phi_m)

    def derivative(self, phi, *, alpha, phi_m):
        one = 1.0 - phi
        return -one ** (alpha - 1.0) / phi_m - (alpha - 1.0) * (1.0 - phi / phi_m) * one ** (alpha - 2.0)


@register_hindrance
class Shauly(Hindrance):
    """f_i = (1 - phi_i) / eta_s(phi), Eqs. 16-18 (Shauly et al. 1998); bidisperse only.

    Its Jacobian terms are central differences (the bidisperse forward model takes them for
    every closure).
    """

    name = "shauly"
    applies = (BI,)
    parameters = PACKING_PARAMETERS
    default_for = (BI,)
    total = False

    def value(self, phi, *, phi_L=None, phi_S=None, lam=None, phi_mono_c, packing_c, **_):
        if phi_L is None or phi_S is None or lam is None:
            raise ValueError("the Shauly hindrance needs phi_L, phi_S and lambda")
        return hindrance_shauly(phi, phi_L, phi_S, lam, self.total, phi_mono_c, packing_c)


@register_hindrance
class ShaulyTotal(Shauly):
    """Shauly with the total volume fraction in the numerator: f_i = (1 - phi) / eta_s(phi)."""

    name = "shauly-total"
    default_for = ()
    total = True


#: The hindrance names (live: a hindrance registered later is in it).
HINDRANCES = hindrance_names()


class ViscosityLaw:
    """A closure of the particle stress: relative shear and normal viscosities eta_s(phi), eta_n(phi).

    ``phi_m`` is the maximum packing the caller passes (its own for monodisperse suspensions, the
    Eq. 18 phi_c for bidisperse ones); the other ``parameters`` come by name. ``derivatives``
    (phi, phi_m, **parameters) -> (eta_s, d eta_s/dphi, eta_n, d eta_n/dphi) gives the forward
    model's analytic Jacobian terms; left None, it takes central differences.
    """

    name = ""
    applies = (MONO, BI)
    parameters = ()
    derivatives = None

    @property
    def analytic(self):
        return self.derivatives is not None

    def defaults(self):
        return {p.name: p.default for p in self.parameters}

    def coefficients(self, values):
        """{name: value} of the law's parameters but phi_m (defaults where absent or None)."""
        return {k: v for k, v in own_values(self, values).items() if k != "phi_m"}

    def eta_s(self, phi, phi_m, **parameters):
        """Relative shear viscosity; every registered ViscosityLaw defines it (this base has no formula)."""
        raise NotImplementedError(f"{type(self).__name__} defines no eta_s(); a ViscosityLaw subclass must")

    def eta_n(self, phi, phi_m, **parameters):
        """Relative normal viscosity; every registered ViscosityLaw defines it (this base has no formula)."""
        raise NotImplementedError(f"{type(self).__name__} defines no eta_n(); a ViscosityLaw subclass must")


def register_closure(cls):
    """Register a ViscosityLaw subclass by its name (class decorator)."""
    return _LAW_REGISTRY.register(cls)


def unregister_closure(name):
    _LAW_REGISTRY.unregister(name)


def closure_law(name):
    """The registered ViscosityLaw ``name``; ValueError (one line, with the names) if there is none."""
    return _LAW_REGISTRY.get(name)


@register_closure
class MorrisBoulay(ViscosityLaw):
    """Morris & Boulay 1999: eta_s = 1 + 2.5 phi/(1 - phi/phi_m) + K_s r^2/(1 - r)^2, eta_n = K_n r^2/(1 - r)^2."""

    name = "morris-boulay"
    parameters = (PHI_M_PARAMETER, K_S_PARAMETER, K_N_PARAMETER)

    def eta_s(self, phi, phi_m, *, K_s, **_):
        return eta_s_morris_boulay(phi, phi_m, K_s)

    def eta_n(self, phi, phi_m, *, K_n, **_):
        return eta_n_morris_boulay(phi, phi_m, K_n)

    def derivatives(self, phi, phi_m, *, K_s, K_n, **_):
        """(eta_s, d eta_s/dphi, eta_n, d eta_n/dphi), r = phi/phi_m."""
        r = phi / phi_m
        s = 1.0 - r
        d_eta_s = 2.5 / s + 2.5 * r / s**2 + 2.0 * K_s * r / (phi_m * s**3)
        return (eta_s_morris_boulay(phi, phi_m, K_s), d_eta_s, eta_n_morris_boulay(phi, phi_m, K_n),
                2.0 * K_n * r / (phi_m * s**3))


@register_closure
class Boyer(ViscosityLaw):
    """Boyer, Guazzelli & Pouliquen 2011: eta_s = mu(J)/J, eta_n = K_n/J, J = (phi_m/phi - 1)^2.

    No analytic derivatives: the forward model's Jacobian takes central differences.
    """

    name = "boyer"
    parameters = (replace(PHI_M_PARAMETER, default=PHI_M_BOYER), MU_1_PARAMETER, MU_2_PARAMETER, I_0_PARAMETER,
                  replace(K_N_PARAMETER, default=1.0))

    def eta_s(self, phi, phi_m, *, mu_1, mu_2, I_0, **_):
        return eta_s_boyer(phi, phi_m, mu_1, mu_2, I_0)

    def eta_n(self, phi, phi_m, *, K_n, **_):
        return eta_n_boyer(phi, phi_m, K_n)


#: The closure names (live).
CLOSURES = Names(_LAW_REGISTRY)
