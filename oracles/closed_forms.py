"""Independent numpy statements of every constitutive model in signed principal stretches, written
from the reference formulas (constitutive-models.md §1–4), not from ``forms/``, so a wrong UFL
energy cannot agree with them. The tests and the studies both measure against these.

``CLOSED_FORMS`` holds one Ψ(σ) per model of ``forms.models.MODELS`` (tests/test_architecture.py
checks that none is missing): a new model adds its function and its line there. ``psi_sigma``
evaluates one; the uniaxial and shear closed forms are derived from it numerically."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq

# The biphasic keys the studies and tests run with (README, "Studies"): stiff phase E₂ = 5 E above
# σ = 1.2. The oracle assumes them for the biphasic model when it is given no keys.
BIPHASIC = dict(stiff_youngs_modulus=5.0, stretch_threshold=1.2)


def extra_of(model, biphasic=BIPHASIC) -> dict:
    """The extra keys a model is run with: `biphasic`'s for the biphasic model, none otherwise."""
    return biphasic if model == "biphasic" else {}


def lame(E, nu, dim):
    """(μ, λ); membranes are plane stress, λ₂D = Eν/(1 − ν²)."""
    mu = E / (2 * (1 + nu))
    lam = E * nu / ((1 + nu) * (1 - 2 * nu)) if dim == 3 else E * nu / (1 - nu ** 2)
    return mu, lam


class Stretches(NamedTuple):
    """What a closed form reads: the signed principal stretches σ (2 for a membrane, 3 for a
    tet), their count d, the material (E, ν, μ, λ) and the invariants I_C = Σσ², J = Πσ."""
    sig: np.ndarray
    d: int
    E: float
    nu: float
    mu: float
    lam: float
    I_C: float
    J: float

    @classmethod
    def of(cls, sig, E, nu) -> "Stretches":
        sig = np.asarray(sig, float)
        d = len(sig)
        mu, lam = lame(E, nu, d)
        return cls(sig, d, E, nu, mu, lam, np.sum(sig ** 2), np.prod(sig))


def _hinge(x, dk, transition, width):
    """Biphasic stiff-phase energy of one stretch excess x = σ − s* (C1 hinge or C2 ramp)."""
    x = np.asarray(x, float)
    if transition == "C1":
        return dk / 2 * np.maximum(x, 0) ** 2
    w = width
    return np.where(x <= 0, 0.0, np.where(x < w, dk * x ** 3 / (6 * w),
                                          dk * (x ** 2 / 2 - w * x / 2 + w ** 2 / 6)))


# -- one closed form per model: Ψ(s: Stretches, extra: the model's extra keys or None) ------------

def _snh(s, extra):
    l2 = s.lam + s.mu
    return s.mu / 2 * (s.I_C - s.d) + l2 / 2 * (s.J - 1 - s.mu / l2) ** 2


def _snh_log(s, extra):
    if s.d == 3:
        m2, l2 = 4 / 3 * s.mu, s.lam + 5 / 6 * s.mu
        a = 1 + 3 * m2 / (4 * l2)
    else:
        m2, l2 = 1.5 * s.mu, s.lam + 2 / 3 * s.mu
        a = 1 + 2 * m2 / (3 * l2)
    return m2 / 2 * (s.I_C - s.d) + l2 / 2 * (s.J - a) ** 2 - m2 / 2 * np.log(s.I_C + 1)


def _neohookean(s, extra):
    return s.mu / 2 * (s.I_C - s.d) - s.mu * np.log(s.J) + s.lam / 2 * np.log(s.J) ** 2


def _corotated(s, extra):
    return s.mu * np.sum((s.sig - 1) ** 2) + s.lam / 2 * (np.sum(s.sig) - s.d) ** 2


def _arap(s, extra):
    return s.mu * np.sum((s.sig - 1) ** 2)


def _stvk(s, extra):
    e = (s.sig ** 2 - 1) / 2
    return s.mu * np.sum(e ** 2) + s.lam / 2 * np.sum(e) ** 2


def _biphasic(s, extra):
    """The base model plus a stiff phase per principal stretch past the threshold."""
    e = {"transition": "C2", "ramp_width": 0.05, "base": "snh", **(extra or BIPHASIC)}
    stiff = np.sum(_hinge(s.sig - e["stretch_threshold"], e["stiff_youngs_modulus"] - s.E,
                          e["transition"], e["ramp_width"]))
    return CLOSED_FORMS[e["base"]](s, None) + stiff


# Model name (as in forms.models.MODELS) → its closed form. A new model adds its line here.
CLOSED_FORMS = {
    "snh": _snh,
    "snh_log": _snh_log,
    "neohookean": _neohookean,
    "corotated": _corotated,
    "arap": _arap,
    "stvk": _stvk,
    "biphasic": _biphasic,
}


def psi_sigma(model, sig, E, nu, extra=None):
    """Ψ(σ) from the reference, σ the signed principal stretches (2 for a membrane, 3 for a tet)."""
    return CLOSED_FORMS[model](Stretches.of(sig, E, nu), extra)


def rest_energy(model, dim, E, nu, extra=None) -> float:
    """Ψ(I): μ²/(2λ') for SNH, negative for SNH-log, 0 for the others."""
    return float(psi_sigma(model, np.ones(dim), E, nu, extra))


def uniaxial_closed_form(model, dim, s, E, nu, extra=None):
    """Traction-free lateral stretch t and P₁₁ = ∂Ψ/∂s for F = diag(s, t, t) (or diag(s, t)).
    (nan, nan) where no traction-free t > 0 exists (StVK once ν(s² − 1) ≥ 1)."""
    h = 1e-6

    def psi(s_, t_):
        return psi_sigma(model, [s_] + [t_] * (dim - 1), E, nu, extra)

    def dpsi_dt(t_):
        return (psi(s, t_ + h) - psi(s, t_ - h)) / (2 * h)

    # Bracket every − → + sign change of ∂Ψ/∂t on a fine grid (a minimum), keep the lowest Ψ.
    ts = np.geomspace(1e-3, 5.0, 400)
    with np.errstate(all="ignore"):
        g = np.array([dpsi_dt(t) for t in ts])
    roots = [brentq(dpsi_dt, ts[i], ts[i + 1], xtol=1e-14)
             for i in np.flatnonzero((g[:-1] < 0) & (g[1:] >= 0))]
    if not roots:
        return float("nan"), float("nan")
    t = min(roots, key=lambda r: psi(s, r))
    P11 = (psi(s + h, t) - psi(s - h, t)) / (2 * h)
    return t, P11


def shear_closed_form(model, dim, gamma, E, nu, extra=None):
    """Simple shear F = I + γ e₁e₂ᵀ: (Ψ − Ψ(I), P₁₂ = dΨ/dγ) from the signed singular values."""
    def psi(g):
        F = np.eye(dim)
        F[0, 1] = g
        return psi_sigma(model, np.linalg.svd(F, compute_uv=False), E, nu, extra)

    h = 1e-6
    return float(psi(gamma) - psi(0.0)), float((psi(gamma + h) - psi(gamma - h)) / (2 * h))
