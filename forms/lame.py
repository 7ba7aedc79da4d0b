"""Young's modulus and Poisson ratio → Lamé constants.

Membranes are thin sheets in plane stress: their 2D first Lamé constant is
``λ_2D = 2μλ/(λ + 2μ) = Eν/(1 − ν²)``, so a sheet and a block of the same (E, ν) agree on
in-plane small-strain response.
"""
from __future__ import annotations


def shear_modulus(E: float, nu: float) -> float:
    return E / (2.0 * (1.0 + nu))


def first_lame(E: float, nu: float, dim: int) -> float:
    if dim == 3:
        return E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    return E * nu / (1.0 - nu * nu)


def lame(E: float, nu: float, dim: int) -> tuple[float, float]:
    """(μ, λ) of linear elasticity for a tet (dim 3) or a plane-stress membrane (dim 2)."""
    return shear_modulus(E, nu), first_lame(E, nu, dim)


def lame_parameters(E: float, nu: float, dim: int, **_) -> dict:
    """Plain Lamé constants, for models that linearise to linear elasticity with (μ, λ) as they
    are (Bonet–Wood NH, co-rotated, StVK)."""
    mu, lam = lame(E, nu, dim)
    return {"mu": mu, "lambda": lam}


def never(dim: int) -> bool:
    """`needs_svd` of models written in invariants (I_C, J, E) only."""
    return False
