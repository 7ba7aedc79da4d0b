"""Classical compressible Neo-Hookean [Bonet & Wood, Nonlinear Continuum Mechanics, Eq. 6.27].

    Ψ(F) = μ/2 (I_C − d) − μ log J + λ/2 (log J)²

Undefined for J ≤ 0: an inverted element gives a NaN energy, which the solver reports as an
error naming the cells (it never returns a NaN state).
"""
import ufl

from forms.lame import lame_parameters, never

NAME = "neohookean"
CITATION = "Bonet & Wood 2008, Eq. 6.27 (HOBAK NEO_HOOKEAN_BW)"


needs_svd = never


# Plain Lamé constants: the model linearises to linear elasticity with (μ, λ) as they are.
parameters = lame_parameters


def psi(k, p):
    mu, lam = p["mu"], p["lambda"]
    logJ = ufl.ln(k.J)
    return mu / 2 * (k.I_C - k.dim) - mu * logJ + lam / 2 * logJ ** 2
