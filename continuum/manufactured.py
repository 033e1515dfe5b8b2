"""Manufactured recovery problems with closed-form solutions.

Choose smooth phi_a(y, gamma) and sigma_a(y, gamma) in closed form, then set the
flux to what the model implies, j_a = k_a(phi) sum_b E_ab d sigma_b/dy, and the
boundary stress g_a = sigma_a(y0, gamma).  The exact least-squares minimiser is
then sigma itself (docs/physics.md section 5), so every error is measurable.

The channel is the paper's: H_y = 40a, window y in [5, 35], gamma in [20, 200].
"""

from __future__ import annotations

import numpy as np

from . import closures
from .profiles import Profiles
from .recovery import RecoveryProblem, coupling_matrix

H_Y = 40.0
WINDOW = (5.0, 35.0, 20.0, 200.0)
F_D = 0.0288
SIGMA_W = F_D * H_Y / 2
KINDS = ("mono", "bi", "coupled")
RADII = {"all": 1.0, "large": 1.0, "small": 0.6}


def _shape(y, gamma):
    c = np.cos(np.pi * (y - 20.0) / 20.0)
    s = 1.0 - np.exp(-gamma / 120.0)
    return c, s


def phi_exact(species, y, gamma, phi_centre=0.0):
    """Closed-form volume fractions: migration toward the centreline with strain."""
    c, s = _shape(y, gamma)
    if species == "all":
        return 0.40 + 0.12 * s * c + phi_centre
    if species == "large":
        return 0.10 + 0.06 * s * c + 0.01 * np.sin(np.pi * y / 40.0)
    if species == "small":
        return 0.30 + 0.05 * s * c - 0.01 * np.sin(np.pi * y / 40.0)
    raise ValueError(species)


def sigma_exact(species, y, gamma):
    """Closed-form particle normal stress sigma_22 (negative, compressive), in mu/time units."""
    c, s = _shape(y, gamma)
    amp = {"all": 1.0, "large": 0.35, "small": 0.65}[species]
    return -SIGMA_W * amp * (0.6 + 0.3 * np.tanh(gamma / 150.0)) * (1.0 - 0.25 * s * c
                                                                    + 0.05 * np.sin(0.05 * y * (1 + gamma / 200.0)))


def dsigma_dy(species, y, gamma, h=None):
    """Analytic d sigma_22/dy."""
    c, s = _shape(y, gamma)
    dc = -np.pi / 20.0 * np.sin(np.pi * (y - 20.0) / 20.0)
    amp = {"all": 1.0, "large": 0.35, "small": 0.65}[species]
    k = 0.05 * (1 + gamma / 200.0)
    return -SIGMA_W * amp * (0.6 + 0.3 * np.tanh(gamma / 150.0)) * (-0.25 * s * dc + 0.05 * k * np.cos(k * y))


def species_of(kind):
    if kind not in KINDS:
        raise ValueError(f"unknown manufactured kind {kind!r}; allowed: {', '.join(KINDS)}")
    return ("all",) if kind == "mono" else ("large", "small")


def _k_fn(species, hindrance, phi_fn):
    lam = RADII["small"] / RADII["large"]

    def k(y, gamma):
        out = []
        for s in species:
            if len(species) == 2:
                f = closures.hindrance(hindrance, phi_fn(s, y, gamma), phi_L=phi_fn("large", y, gamma),
                                       phi_S=phi_fn("small", y, gamma), lam=lam)
            else:
                f = closures.hindrance(hindrance, phi_fn(s, y, gamma))
            out.append(closures.mobility_prefactor(RADII[s]) * f)
        return np.stack(out)

    return k


def manufactured_problem(kind="mono", C=0.1, phi_centre=0.0, window=WINDOW, hindrance=None):
    """A RecoveryProblem with ``exact`` set. kind in {"mono", "bi", "coupled"}.

    phi_centre shifts the monodisperse volume fraction (to push it toward phi_m);
    hindrance overrides the default (Richardson-Zaki mono, Shauly bidisperse).
    """
    species = species_of(kind)
    eps = (0.3, 0.1) if kind == "coupled" else (0.0, 0.0)
    E = coupling_matrix(species, *eps)
    if hindrance is None:
        hindrance = "richardson-zaki" if kind == "mono" else "shauly"

    def phi_fn(s, y, g):
        return phi_exact(s, y, g, phi_centre if s == "all" else 0.0)

    k = _k_fn(species, hindrance, phi_fn)

    def exact(y, gamma):
        y = np.asarray(y, dtype=float)
        gamma = np.broadcast_to(np.asarray(gamma, dtype=float), y.shape)
        return np.stack([sigma_exact(s, y, gamma) for s in species])

    def j(y, gamma):
        y = np.asarray(y, dtype=float)
        gamma = np.broadcast_to(np.asarray(gamma, dtype=float), y.shape)
        d = np.stack([dsigma_dy(s, y, gamma) for s in species])
        return k(y, gamma) * np.einsum("ab,b...->a...", E, d)

    y0 = window[0]

    def g(gamma):
        gamma = np.asarray(gamma, dtype=float)
        return exact(np.full_like(gamma, y0), gamma)

    return RecoveryProblem(species, window, k, j, g, E, C, exact,
                           meta={"kind": kind, "hindrance": hindrance, "eps_ab": eps[0], "eps_ba": eps[1]})


def manufactured_profiles(kind="mono", ny=201, ng=91, y_range=(0.0, H_Y), gamma_range=(WINDOW[2], WINDOW[3]),
                          noise=0.0, seed=0):
    """The manufactured fields sampled on a tensor grid, as Profiles (phi, flux, sigma22).

    noise: relative Gaussian noise added to the flux (its RMS times ``noise``).
    """
    prob = manufactured_problem(kind, window=(max(y_range[0], 5.0), min(y_range[1], 35.0), *gamma_range))
    y = np.linspace(*y_range, ny)
    gamma = np.linspace(*gamma_range, ng)
    Y, G = np.meshgrid(y, gamma, indexing="ij")
    # The flux formula is evaluated on the whole grid (also outside the window).
    J = prob.j(Y, G)
    S = prob.exact(Y, G)
    rng = np.random.default_rng(seed)
    fields = {}
    for i, s in enumerate(prob.species):
        jj = J[i]
        if noise:
            jj = jj + noise * np.sqrt(np.mean(jj**2)) * rng.standard_normal(jj.shape)
        fields[s] = {"phi": phi_exact(s, Y, G), "flux": jj, "sigma22": S[i]}
    if kind != "mono":
        fields["all"] = {"phi": fields["large"]["phi"] + fields["small"]["phi"]}
    attrs = {"H_y": H_Y, "f_D": F_D, "sigma_w": SIGMA_W, "radius_large": 1.0, "source": f"manufactured-{kind}",
             "hindrance": prob.meta["hindrance"], "eps_ab": prob.meta["eps_ab"], "eps_ba": prob.meta["eps_ba"]}
    if kind != "mono":
        attrs["radius_small"] = RADII["small"]
    return Profiles(y, gamma, fields, attrs)
