"""``export_surface``: the deformed boundary of a tet simulation after every frame, written as the
kinematic frame sequence of the next layer (muscle → flesh → skin; ``fem_skin.io.surface_export``)."""
from __future__ import annotations

import numpy as np

from fem_skin.effects.base import Effect
from fem_skin.io.surface_export import FORMATS, SurfaceExporter
from fem_skin.io.output import gather_input_order
from fem_skin.config.schema import Table, choice, of_type, plain_name


class ExportSurface(Effect):
    """Handles: ``exporter`` (the SurfaceExporter on rank 0, None elsewhere)."""
    NAME = "export_surface"
    SCHEMA = Table({"folder": of_type(str)}, {"format": choice(*FORMATS), "name": plain_name})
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
        ex = self.exporter
        state = {"count": ex.count if ex is not None else 0}
        if ex is not None and ex.fmt == "xdmf":
            # The XDMF series is one growing file (inline data) that a new build restarts with the
            # rest surface: a resume puts the frames exported so far back from here.
            state["series"] = np.frombuffer(ex.path.read_bytes(), np.uint8)
        return state

    def restore(self, state):
        ex = self.exporter
        if ex is None:
            return
        if "series" in state:
            import meshio
            ex.path.write_bytes(state["series"].tobytes())
            with meshio.xdmf.TimeSeriesReader(ex.path) as r:
                r.read_points_cells()
                frames = [r.read_data(k)[1]["position"] for k in range(r.num_steps)]
            ex = self.exporter = SurfaceExporter(self.mesh.data.cells, ex.folder, ex.fmt, ex.name)
            full = np.zeros((ex.vertex_ids.max() + 1, 3))
            for pts in frames:
                full[ex.vertex_ids] = pts
                ex.write(full)
        ex.count = int(state["count"])

EFFECT = ExportSurface
