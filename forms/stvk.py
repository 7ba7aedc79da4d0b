"""St. Venant–Kirchhoff [HOBAK STVK]: Ψ = μ ‖E‖² + λ/2 tr(E)², E = ½(FᵀF − I).

Reflection-invariant (depends on FᵀF only), so an inverted element is an equilibrium and stays
inverted; under compression the uniaxial stress peaks at s = 1/√3 and then softens (collapse).
"""
import ufl

from forms.lame import lame_parameters, never

NAME = "stvk"
CITATION = "Kim & Eberle 2022 course notes (HOBAK STVK)"


needs_svd = never


# Plain Lamé constants: the model linearises to linear elasticity with (μ, λ) as they are.
parameters = lame_parameters


def psi(k, p):
    E = k.green_strain
    return p["mu"] * ufl.inner(E, E) + p["lambda"] / 2 * ufl.tr(E) ** 2
