"""Penalty energies: zero-length springs to animated targets (soft constraints)."""
import ufl


def target_spring(k, u, u_target):
    """½ k |u − u_target|² — a soft attachment with per-point weight k (painted, P1)."""
    d = u - u_target
    return 0.5 * k * ufl.inner(d, d)
