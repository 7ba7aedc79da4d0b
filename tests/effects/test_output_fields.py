"""The per-cell fields the elasticity effect writes for ParaView, against closed forms."""
import numpy as np
import pytest

from fem_skin.run.simulation import Simulation
from tests.support.elastic import lame, uniaxial_closed_form
from tests.support.scenes import roller_stretch


def test_uniaxial_snh_fields_are_J_energy_and_cauchy_von_mises(scene_file):
    """Roller-supported unit cube stretched to s = 1.3: homogeneous, so every cell holds
    J = s t², Ψ(F), and von Mises = |σ₁₁| = P₁₁ s / J with P₁₁ = μ(s − J/s²) (SNH, λ' = λ + μ)."""
    s, E, nu = 1.3, 1.0, 0.3
    sim = Simulation(scene_file({"materials": [{"model": "snh", "youngs_modulus": E, "poisson_ratio": nu}],
                                 "effects": {"attachments": roller_stretch("0.3 * t")}}))
    for res in sim.frames():
        assert res.ok, res.failure
    X, U = sim.mesh.X, sim.problem.u_blocks
    t = 1 + U[X[:, 1] > 1 - 1e-9, 1].mean()
    J = s * t * t
    mu, lam = lame(E, nu, 3)
    lam += mu
    f = {k: v.x.array for k, v in sim.effects["elasticity"].fields.items()}
    assert np.allclose(f["J"], J, rtol=1e-10)
    I_C = s * s + 2 * t * t
    psi = mu / 2 * (I_C - 3) + lam / 2 * (J - 1 - mu / lam) ** 2
    assert np.allclose(f["energy_density"], psi, rtol=1e-9)
    P11 = mu * (s - J / s ** 2)
    assert np.allclose(f["von_mises"], P11 * s / J, rtol=1e-8)


def test_membrane_writes_its_area_ratio_and_no_von_mises(scene_file):
    """Plane-stress uniaxial stretch of a roller-supported sheet: every cell's J = s t with t the
    closed-form lateral stretch (a flat membrane has no out-of-plane stiffness: z is held)."""
    s = 1.2
    sim = Simulation(scene_file({
        "mesh": {"generator": "grid_sheet", "params": {"n": [3, 3]}},
        "materials": [{"model": "snh", "youngs_modulus": 1.0, "poisson_ratio": 0.3}],
        "effects": {"attachments": [{"where": "x[0] < 1e-9", "components": [0]},
                                    {"where": "x[1] < 1e-9", "components": [1]},
                                    {"where": "x[0] > -1", "components": [2]},
                                    {"where": "x[0] > 1 - 1e-9", "components": [0],
                                     "displacement": [f"{s - 1} * t"]}]}}))
    fields = sim.effects["elasticity"].fields
    assert set(fields) == {"J", "energy_density"}
    assert np.allclose(fields["J"].x.array, 1.0)          # at rest, before any frame
    for res in sim.frames():
        assert res.ok, res.failure
    t, _ = uniaxial_closed_form("snh", 2, s, 1.0, 0.3)
    assert np.allclose(fields["J"].x.array, s * t, rtol=1e-8)
