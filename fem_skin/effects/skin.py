"""``skin``: a membrane sliding on an animated kinematic surface (``fem_skin.sliding``).

Scene keys (``[effects.skin]``)::

    surface = { generator = "raccoon_limb", params = {...} }  # or { folder = "..." }, { xdmf = "..." };
                                     # omitted: the generator of [mesh] (skin rest = kinematic rest)
    anchor_update = "raywalk"        # a name of fem_skin.sliding.anchor_updates.UPDATERS
    normal_stiffness = 1e5           # per unit rest area; number, "expr:<expression of x>",
    tangent_stiffness = 10.0         #   "point_data:NAME" or "file:map.npy" (one value per input vertex)
    relax_phi = 0.2                  # phi where normal springs start relaxing
    relaxation = true                # false: never relax (for comparisons)
    face_anchors = true              # a spring at every face barycenter too
    max_walk_faces = 10 × faces      # edge crossings one walk may take
"""
from __future__ import annotations

from fem_skin.config.schema import Table, choice, number, of_type
from fem_skin.sliding import sources, stiffness
from fem_skin.sliding.skin import Skin
from fem_skin.sliding.anchor_updates import UPDATERS


class SkinEffect(Skin):
    NAME = "skin"
    SCHEMA = Table({}, {"surface": of_type(dict), "anchor_update": choice(*UPDATERS),
                        "normal_stiffness": of_type(int, float, str),
                        "tangent_stiffness": of_type(int, float, str),
                        "relax_phi": number(0, 1, lo_open=True), "relaxation": of_type(bool),
                        "face_anchors": of_type(bool), "max_walk_faces": number(1, integer=True)})
    # Before elasticity: the skin provides the membrane reference normal that signs J.
    ORDER = 25

    @classmethod
    def check(cls, scene, cfg, file):
        sources.check_surface_config(scene, cfg, file, "effects.skin.surface")
        for key in ("normal_stiffness", "tangent_stiffness"):
            stiffness.check_spec(cfg.get(key), scene, file, f"effects.skin.{key}")


EFFECT = SkinEffect
