"""Stable Neo-Hookean, simple form [Smith, de Goes, Kim 2018] — the form Pixar used in production.

    Ψ(F) = μ/2 (I_C − d) + λ/2 (J − α)²,   α = 1 + μ/λ

The α shift makes the rest state stress-free (P(I) = μI + λ(1 − α)I = 0); the energy is smooth
through inversion because J enters as a polynomial. The rest energy is μ²/(2λ), not zero.
"""
from forms.lame import lame

NAME = "snh"
CITATION = "Smith, de Goes, Kim 2018, Stable Neo-Hookean Flesh Simulation, Eq. 12 with the §3.4 reparameterisation"


def needs_svd(dim: int) -> bool:
    return False


def parameters(E: float, nu: float, dim: int, **_) -> dict:
    """§3.4, end of the first paragraph: μ_snh = μ, λ_snh = λ + μ reproduces linear elasticity at
    small strain (rest Hessian eigenvalues [0,0,0, 2μ×5, 2μ+3λ]). The 2D shift is the same
    (rest eigenvalues [0, 2μ, 2μ, 2μ+2λ_2D])."""
    mu, lam = lame(E, nu, dim)
    return {"mu": mu, "lambda": lam + mu}


# Eq. 12 (simple form, no log term), d = 3 for tets and 2 for membranes.
def psi(k, p):
    mu, lam = p["mu"], p["lambda"]
    alpha = 1 + mu / lam
    return mu / 2 * (k.I_C - k.dim) + lam / 2 * (k.J - alpha) ** 2
