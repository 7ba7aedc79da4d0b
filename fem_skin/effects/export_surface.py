"""``export_surface``: the deformed boundary of a tet simulation after every frame, written as the
kinematic frame sequence of the next layer (muscle → flesh → skin; ``fem_skin.layering``)."""
from __future__ import annotations

from fem_skin.effects.base import Effect
from fem_skin.layering import FORMATS, SurfaceExporter
from fem_skin.output import gather_input_order
from fem_skin.schema import Table, choice, of_type


class ExportSurface(Effect):
    """Handles: ``exporter`` (the SurfaceExporter on rank 0, None elsewhere)."""
    NAME = "export_surface"
    SCHEMA = Table({"folder": of_type(str)}, {"format": choice(*FORMATS), "name": of_type(str)})
    ORDER = 90

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        self.mesh, self.problem = ctx.mesh, ctx.problem
        root = self.mesh.comm.rank == 0
        self.exporter = SurfaceExporter(self.mesh.data.cells, ctx.scene.resolve(cfg["folder"]),
                                        cfg.get("format", "obj"),
                                        cfg.get("name", ctx.scene.name)) if root else None
        self.after_frame(-1)         # frame 0 of the sequence is the rest surface

    def after_frame(self, frame):
        pts = gather_input_order(self.mesh, self.mesh.X + self.problem.u_blocks)
        if self.exporter is not None:
            self.exporter.write(pts)

    def checkpoint(self):
        return {"count": self.exporter.count if self.exporter is not None else 0}

    def restore(self, state):
        if self.exporter is not None:
            self.exporter.count = int(state["count"])


EFFECT = ExportSurface
