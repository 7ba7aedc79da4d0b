"""``elasticity``: the hyperelastic energy of every material over its region.

Built after the rest-state maps (retargeting, activation), which it composes into one
J_r Ψ(F F_r⁻¹), and after the skin, whose anchor normals sign J on membranes.
"""
from __future__ import annotations

from fem_skin.effects.base import Effect
from fem_skin.schema import Table


def compose_rest_maps(maps):
    """F_r = M_k ⋯ M_1 for maps appended in build order (later maps act on earlier rest states)."""
    total = None
    for m in maps:
        total = m if total is None else m * total
    return total


class Elasticity(Effect):
    NAME = "elasticity"
    SCHEMA = Table({}, {})
    ORDER = 30

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        ctx.problem.add_elasticity(ctx.materials, rest_map=compose_rest_maps(ctx.rest_maps),
                                   reference_normal=ctx.reference_normal)


EFFECT = Elasticity
