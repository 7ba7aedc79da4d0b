"""Muscle activation as a rest-state change along the fiber (active strain, F = F_e F_a).

The energy per reference volume is W(F) = J_a Ψ(F F_a⁻¹): the activated rest state is the image
of the mesh under F_a, so the contracted state is stress-free and the passive model's inversion
handling carries over to F_e = F F_a⁻¹ unchanged (Ambrosi & Pezzuto 2012, J. Elasticity,
active stress vs. active strain; FEBio "prestrain elastic" + "in-situ stretch",
FEInSituStretchGradient.cpp, with λ = 1/s). Rest-state retargeting uses the same machinery with a
general per-cell map F_r = D_target D_bind⁻¹ (muscle-and-flesh.md §3).

Pure UFL: every argument may be a UFL expression (DG0 fields of d and a) or a number.
"""
import ufl

MODES = ("volume_preserving", "no_lateral")


def fiber_stretch(a, contraction_limit=0.0):
    """Target fiber stretch s = 1 − a(1 − c): a ∈ [0, 1) the activation, c the stretch left at
    a = 1 (c = 0: s = 1 − a, the issue's definition; Ziva zFiber's ``contractionLimit`` is c)."""
    return 1 - a * (1 - contraction_limit)


def transverse_stretch(s, mode="volume_preserving"):
    """s^(−1/2) across the fiber keeps det F_a = 1 (isochoric in-situ stretch, FEBio
    ``isochoric = true``); 1 gives the variant without lateral expansion, det F_a = s."""
    if mode == "volume_preserving":
        return s ** (-0.5)
    if mode == "no_lateral":
        return 1.0
    raise ValueError(f"unknown activation mode {mode!r}; known: {', '.join(MODES)}")


# muscle-and-flesh.md §2.2: F_a = s d⊗d + s^(−1/2)(I − d⊗d), d a unit fiber.
def activation_rest_map(d, s, mode="volume_preserving"):
    """F_a = s d⊗d + t (I − d⊗d), t from :func:`transverse_stretch`."""
    D = ufl.outer(d, d)
    return s * D + transverse_stretch(s, mode) * (ufl.Identity(3) - D)


def push_forward_fiber(F_r, d):
    """Unit fiber in a rest state mapped by F_r: F_r d / |F_r d| (fibers are material lines)."""
    w = F_r * d
    return w / ufl.sqrt(ufl.dot(w, w))
