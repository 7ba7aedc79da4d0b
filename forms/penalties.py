"""Penalty energies: zero-length springs to animated targets (soft constraints)."""
import ufl


def target_spring(k, u, u_target):
    """½ k |u − u_target|² — a soft attachment with per-point weight k (painted, P1)."""
    d = u - u_target
    return 0.5 * k * ufl.inner(d, d)


def anisotropic_spring(k_normal, k_tangent, n, offset):
    """½ k_n (n·δ)² + ½ k_t |δ − (n·δ)n|²: stiff along the normal n, weak in its tangent plane."""
    dn = ufl.dot(n, offset)
    dt = offset - dn * n
    return 0.5 * k_normal * dn ** 2 + 0.5 * k_tangent * ufl.inner(dt, dt)
