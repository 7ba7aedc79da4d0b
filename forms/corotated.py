"""Co-rotated linear elasticity, invertible [McAdams et al. 2011; Irving, Teran, Fedkiw 2004].

    Ψ(F) = μ ‖F − R‖² + λ/2 tr(S − I)² = μ Σ(σ_i − 1)² + λ/2 (Σσ_i − d)²

with F = RS the polar decomposition and σ the signed singular values (ITF04 convention: U, V
rotations, a reflection carried by the smallest σ), so an inverted element is pushed back.
Volume preservation does not improve as ν → ½ (the volume term is linear in σ).
"""
from forms.lame import lame_parameters

NAME = "corotated"
CITATION = "McAdams et al. 2011 (hyperelastic co-rotated form); signed SVD of Irving et al. 2004"


def needs_svd(dim: int) -> bool:
    # On a membrane Σσ = sqrt(I_C + 2J) is closed form (see Kinematics.sum_sigma).
    return dim == 3


# Plain Lamé constants: the model linearises to linear elasticity with (μ, λ) as they are.
parameters = lame_parameters


# μ‖F − R‖² = μ(I_C − 2 tr(S) + d): only I_C and Σσ are needed.
def psi(k, p):
    mu, lam = p["mu"], p["lambda"]
    s = k.sum_sigma()
    return mu * (k.I_C - 2 * s + k.dim) + lam / 2 * (s - k.dim) ** 2
