"""What effects share while they are built: the typed context.

Every field is declared here; effects do not hang attributes on it. Products that one effect makes
for another are the fields at the end: rest-state maps (retargeting, activation) that the
elasticity effect composes, the membrane reference normal the skin provides, and the USD stage
record (units, time codes) of a USD mesh or a skin's USD surface.

Two fields are typed by name only, to keep every import pointing down the layers: ``scene`` is
the ``fem_skin.run.scene.Scene`` being built (run/ sits above effects/), and ``effects`` holds
``fem_skin.effects.base.Effect`` instances (base.py imports this module).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dolfinx import fem
    from fem_skin.fem.mesh import SimMesh
    from fem_skin.fem.problem import Material, Problem


@dataclass
class BuildContext:
    scene: Any                               # fem_skin.run.scene.Scene
    mesh: "SimMesh"
    problem: "Problem"
    materials: list["Material"]
    dt: "fem.Constant"                       # substep length
    time: "fem.Constant"                     # time (dynamic) or load parameter (static)
    density: "fem.Function"                  # DG0 material density
    effects: dict[str, Any] = field(default_factory=dict)   # name → Effect, those built so far
    rest_maps: list = field(default_factory=list)     # 3×3 UFL rest maps, in build order
    reference_normal: Any = None             # membranes: UFL normal that signs J
    usd_input: dict | None = None            # the USD stage a run's time codes and units come
                                             # from (the mesh's, or the skin surface's), for export

    def where(self, key: str) -> str:
        """'scene.toml: key <key>' for error messages."""
        return f"{self.scene.path}: key '{key}'"
