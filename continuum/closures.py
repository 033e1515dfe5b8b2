"""Constitutive closures of the suspension balance model, in one place.

Every function takes volume fractions (scalars or numpy arrays) and returns the
dimensionless closure; viscosities are relative to the fluid viscosity mu.
Equation numbers refer to the paper (see ``docs/physics.md``).

Defaults are the values of docs/physics.md section 4: phi_m = 0.68, K_s = 0.1,
K_n = 0.75, Q = diag(1, 0.8, 0.5), alpha = 5, phi_mono^c = 0.59, c = 1.5.
"""

from __future__ import annotations

import numpy as np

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


HINDRANCES = ("richardson-zaki", "miller-morris", "shauly", "shauly-total")


def mobility_prefactor(radius, mu=1.0):
    """Stokes mobility prefactor 2 a^2 / (9 mu) of the migration flux (Eq. 10)."""
    return 2.0 * radius**2 / (9.0 * mu)


def hindrance(name, phi_i, *, phi_L=None, phi_S=None, lam=None,
              alpha=ALPHA, phi_m=PHI_M):
    """Evaluate the hindrance ``name`` (one of HINDRANCES) for species volume fraction phi_i.

    Monodisperse forms use phi_i; the Shauly forms need phi_L, phi_S and lam.
    """
    if name == "richardson-zaki":
        return hindrance_richardson_zaki(phi_i, alpha)
    if name == "miller-morris":
        return hindrance_miller_morris(phi_i, alpha, phi_m)
    if name in ("shauly", "shauly-total"):
        if phi_L is None or phi_S is None or lam is None:
            raise ValueError("the Shauly hindrance needs phi_L, phi_S and lambda")
        return hindrance_shauly(phi_i, phi_L, phi_S, lam, total=(name == "shauly-total"))
    raise ValueError(f"unknown hindrance {name!r}; allowed: {', '.join(HINDRANCES)}")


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


CLOSURES = ("morris-boulay", "boyer")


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
