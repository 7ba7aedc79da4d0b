"""Biphasic material of *Brave* [Kautzman, Chong, Coleman 2012; US 9,251,618 B2] — a reconstruction.

The public record gives only its three parameters (soft stiffness, stiff stiffness, stretch
threshold); the formula below is the reference's proposal, not Pixar's:

    Ψ_bi(F) = Ψ_base(F; E₁) + Σ_i g(σ_i − s*),     Δk = E₂ − E₁ ≥ 0

* C1 hinge: g(x) = Δk/2 · max(x, 0)²  (stress continuous, tangent jumps by Δk at s*);
* C2 ramp of width w: g = Δk x³/(6w) on (0, w), Δk (x²/2 − wx/2 + w²/6) beyond, so g'' ramps
  linearly from 0 to Δk and Newton sees a continuous tangent.

σ are signed singular values; with s* > 1 an inverted direction never reaches the stiff phase.
"""
import ufl

from forms import corotated, snh
from forms.parameters import Parameter

NAME = "biphasic"
CITATION = "Kautzman, Chong, Coleman 2012 (Brave); US 9,251,618 B2 claims 1-2; reconstruction"
BASES = {"snh": snh, "corotated": corotated}
TRANSITIONS = ("C1", "C2")
PARAMETERS = {
    "stiff_youngs_modulus": Parameter("Young's modulus E₂ of the stiff phase (≥ youngs_modulus)",
                                      required=True, low=0.0),
    "stretch_threshold": Parameter("principal stretch s* where the stiff phase starts (> 1)",
                                   required=True, low=1.0),
    "transition": Parameter("C1 hinge or C2 ramp between the phases", choices=TRANSITIONS,
                            default="C2"),
    "ramp_width": Parameter("width w of the C2 ramp in stretch", low=0.0, default=0.05),
    "base": Parameter("the soft phase's model", choices=tuple(BASES), default="snh"),
}


def needs_svd(dim: int) -> bool:
    return True


def parameters(E: float, nu: float, dim: int, *, stiff_youngs_modulus: float,
               stretch_threshold: float, transition: str = "C2", ramp_width: float = 0.05,
               base: str = "snh", **_) -> dict:
    if base not in BASES:
        raise ValueError(f"biphasic base must be one of {sorted(BASES)}, got {base!r}")
    if transition not in TRANSITIONS:
        raise ValueError(f"biphasic transition must be one of {TRANSITIONS}, got {transition!r}")
    if stiff_youngs_modulus < E:
        raise ValueError("biphasic stiff_youngs_modulus must be >= youngs_modulus")
    p = BASES[base].parameters(E, nu, dim)
    p.update({"delta_k": stiff_youngs_modulus - E, "threshold": stretch_threshold,
              "width": ramp_width, "base": base, "transition": transition})
    return p


def hinge(x, delta_k, transition, width):
    """g(x) for one principal stretch excess x = σ − s*."""
    if transition == "C1":
        return delta_k / 2 * ufl.max_value(x, 0) ** 2
    w = width
    ramp = delta_k * x ** 3 / (6 * w)
    beyond = delta_k * (x ** 2 / 2 - w * x / 2 + w ** 2 / 6)
    return ufl.conditional(ufl.le(x, 0), 0, ufl.conditional(ufl.lt(x, w), ramp, beyond))


def psi(k, p):
    base = BASES[p["base"]].psi(k, p)
    stiff = sum(hinge(k.sigma(i) - p["threshold"], p["delta_k"], p["transition"], p["width"])
                for i in range(k.dim))
    return base + stiff
