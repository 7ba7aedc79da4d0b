"""Backward Euler as an incremental potential [Martin et al. 2011; Kim & Eberle 2022 §8].

Minimising  ρ/(2h²) ‖u − u_n − h v_n‖²_M + Ψ(u) − W_ext(u)  over u is one implicit-Euler step of
M ü + ∂Ψ/∂u = f; the mass norm uses whatever measure the caller passes (vertex quadrature on P1
gives the lumped mass, a degree-2 rule the consistent one).
"""
import ufl


def incremental_inertia(rho, u, u_prev, v_prev, dt):
    """ρ/(2h²)|u − (u_n + h v_n)|² per unit rest volume (or area)."""
    d = u - u_prev - dt * v_prev
    return rho / (2 * dt ** 2) * ufl.inner(d, d)


def gravity(rho, g, u):
    """Potential energy density of a uniform field g: −ρ g·u."""
    return -rho * ufl.dot(g, u)
