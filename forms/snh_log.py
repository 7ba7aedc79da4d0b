"""Stable Neo-Hookean with the log term [Smith, de Goes, Kim 2018, Eq. 14].

    Ψ(F) = μ/2 (I_C − d) + λ/2 (J − α)² − μ/2 log(I_C + 1)

The log term removes the local minimum of the simple form at F = 0, so a fully collapsed element
can escape; HOBAK's author notes production used the simple form (``forms.snh``).
"""
from forms.lame import lame

NAME = "snh_log"
CITATION = "Smith, de Goes, Kim 2018, Eq. 14, reparameterised as right before Eq. 16"


def needs_svd(dim: int) -> bool:
    return False


def parameters(E: float, nu: float, dim: int, **_) -> dict:
    """3D (paper, right before Eq. 16): μ' = 4/3 μ, λ' = λ + 5/6 μ, α = 1 + 3μ'/(4λ').

    2D (derived the same way, verified by the rest-Hessian test): at F = I, I_C = 2, so
    P(I) = 0 needs α = 1 + 2μ'/(3λ'), and matching μ(I + T) + λ vec(I)vec(I)ᵀ needs
    μ' = 3/2 μ and λ' = λ_2D + 2/3 μ.
    """
    mu, lam = lame(E, nu, dim)
    if dim == 3:
        return {"mu": 4.0 / 3.0 * mu, "lambda": lam + 5.0 / 6.0 * mu}
    return {"mu": 1.5 * mu, "lambda": lam + 2.0 / 3.0 * mu}


def _alpha(mu, lam, dim):
    return 1 + 3 * mu / (4 * lam) if dim == 3 else 1 + 2 * mu / (3 * lam)


# Eq. 14.
def psi(k, p):
    import ufl
    mu, lam = p["mu"], p["lambda"]
    alpha = _alpha(mu, lam, k.dim)
    return (mu / 2 * (k.I_C - k.dim) + lam / 2 * (k.J - alpha) ** 2
            - mu / 2 * ufl.ln(k.I_C + 1))
