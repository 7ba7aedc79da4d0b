"""As-rigid-as-possible [Sorkine & Alexa 2007; HOBAK ARAP]: Ψ(F) = μ ‖F − R‖² = μ Σ(σ_i − 1)².

Co-rotated linear without its volume term: it linearises to linear elasticity with λ = 0, so it
matches the shear modulus and has ν_eff = 0 whatever ν the user gives.
"""
from forms.lame import shear_modulus

NAME = "arap"
CITATION = "Sorkine & Alexa 2007; Kim & Eberle 2022 course notes §5 (HOBAK ARAP)"


def needs_svd(dim: int) -> bool:
    return dim == 3


def parameters(E: float, nu: float, dim: int, **_) -> dict:
    return {"mu": shear_modulus(E, nu)}


def psi(k, p):
    return p["mu"] * (k.I_C - 2 * k.sum_sigma() + k.dim)
