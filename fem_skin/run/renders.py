"""Scene renders (``[output] png_frames``): PNGs of chosen frames, coloured by one field
(``png_field``) on one colour bar and in one set of axes for the whole run, fibers as glyphs where
the scene activates muscle.

Every render needs the range of all rendered frames, so a frame is *kept* when it completes
(``DIR/checkpoint/png/NNNN.npz``: deformed points and the field, input order) and all are *drawn*
when the run ends (completed or failed). A resumed run finds the frames kept before the interruption
beside its checkpoints, so it draws the same colour range and axes as an uninterrupted run; an
interrupted run draws nothing until it is resumed; a completed run drops them with the checkpoints.
``png_range = [lo, hi]`` fixes the bar instead of the run's min/max. Each PNG names its field and
range in its metadata (``Description``).
"""
from __future__ import annotations

import json

import numpy as np

from fem_skin.muscle.fibers import fiber_glyph_overlay
from fem_skin.io.output import gather_input_order, write_npz
from fem_skin.io.png import FIELDS, render_png
from fem_skin.trimesh.topology import boundary_faces
from fem_skin.io.run_folder import field_layout, gather_field
from fem_skin.config.schema import SceneError

KEPT = "png"                 # the folder of kept frames inside the run's checkpoint folder


def cell_gradients(X_cells: np.ndarray, x_cells: np.ndarray) -> np.ndarray:
    """Deformation gradient per P1 tet from rest and current vertex positions (n, 4, 3)."""
    Dm = np.transpose(X_cells[:, 1:] - X_cells[:, :1], (0, 2, 1))
    Ds = np.transpose(x_cells[:, 1:] - x_cells[:, :1], (0, 2, 1))
    return Ds @ np.linalg.inv(Dm)


class FrameRenders:
    """The renders of one run. Built before the first frame: an unavailable ``png_field`` is a
    SceneError naming the key. ``keep(frame)`` is collective; drawing happens on rank 0."""

    def __init__(self, sim, folder):
        sc, self.comm, self.mesh = sim.scene, sim.comm, sim.mesh
        cfg = sc.output
        frames = sc.time["frames"]
        # Negative entries count from the end (-1: the last frame); frames past the run's end
        # are not drawn (a shortened run, e.g. --set time.frames=8, must not wrap 9 to 1).
        self.frames = {f % frames for f in cfg["png_frames"] if -frames <= f < frames}
        self.name, self.view = sc.name, tuple(cfg.get("png_view", (25.0, -60.0)))
        self.out, self.dir = folder.dir, folder.ckpt_dir / KEPT    # a fresh run's open() clears it
        self.field = cfg.get("png_field")
        self.range = cfg.get("png_range")
        self.sim = sim
        self._fn, self._label = self._field_function(sim) if self.field else (None, "")
        self._fiber = getattr(sim.effects.get("activation"), "fiber", None)

    def _field_function(self, sim):
        effect, fname, label = FIELDS[self.field]
        where = f"{sim.scene.path}: key 'output.png_field'"
        if effect is None:
            return sim.problem.u, label
        if effect not in sim.effects:
            raise SceneError(f"{where}: {self.field!r} needs [effects.{effect}] in the scene")
        found = [f for f in sim.effects[effect].output_fields() if f.name == fname]
        if not found:
            raise SceneError(f"{where}: {self.field!r} is not available on this mesh "
                             f"({sim.mesh.dim}D cells; {effect} writes "
                             f"{', '.join(f.name for f in sim.effects[effect].output_fields())})")
        return found[0], label

    def outputs(self) -> list:
        """The PNGs ``finish`` may draw (one per rendered frame)."""
        return [self.out / f"{self.name}_frame{f:04d}.png" for f in sorted(self.frames)]

    def kept_files(self, frame: int) -> list:
        """What ``keep(frame)`` writes."""
        return [self.dir / f"{frame:04d}.npz"] if frame in self.frames else []

    def _gather(self, f):
        lay = field_layout(self.mesh, f)
        n = len(self.mesh.data.cells if lay.center == "Cell" else self.mesh.data.points) \
            if self.comm.rank == 0 else 0
        return lay.center, gather_field(lay, f, self.comm, n)

    def keep(self, frame: int) -> None:
        """Collective: store the frame's deformed points and field if it is to be rendered."""
        if frame not in self.frames:
            return
        pts = gather_input_order(self.mesh, self.mesh.X + self.sim.problem.u_blocks)
        data = {"points": pts}
        if self._fn is not None:
            center, v = self._gather(self._fn)
            if self.comm.rank == 0:
                data["value"] = np.linalg.norm(v, axis=1) if v.ndim == 2 else v
                data["center"] = np.array(center)
        if self._fiber is not None:
            data["fiber"] = self._gather(self._fiber)[1]
        if self.comm.rank == 0:
            self.dir.mkdir(parents=True, exist_ok=True)
            write_npz(self.dir / f"{frame:04d}.npz", data)

    def finish(self) -> list:
        """Rank 0: draw every kept frame on the run's shared colour range and axes."""
        if self.comm.rank != 0 or not self.dir.is_dir():
            return []
        kept = {int(p.stem): dict(np.load(p)) for p in sorted(self.dir.glob("[0-9]*.npz"))}
        kept = {f: v for f, v in kept.items() if f in self.frames}
        if not kept:
            return []
        cells = self.mesh.data.cells
        tris, cell_of = boundary_faces(cells)
        X0 = self.mesh.data.points
        lo, hi = self.shared_range(kept)
        box = np.concatenate([v["points"] for v in kept.values()])
        meta = {"Description": json.dumps({"field": self.field, "range": [lo, hi], "frames": sorted(kept)})}
        paths = []
        for f, v in kept.items():
            color = None
            if self.field:
                val = v["value"]
                color = val[cell_of] if str(v["center"]) == "Cell" else val[tris].mean(axis=1)
            overlays = ([self._glyphs(X0, v["points"], cells, tris, cell_of, v["fiber"], self.view)]
                        if "fiber" in v else [])
            p = self.out / f"{self.name}_frame{f:04d}.png"
            render_png(p, v["points"], tris, f"{self.name}: frame {f}", face_color=color,
                       color_range=(lo, hi), label=self._label, view=self.view, overlays=overlays,
                       bounds=box, metadata=meta)
            paths.append(p)
        return paths

    def shared_range(self, kept: dict) -> tuple[float, float]:
        """``png_range``, or min … max of the field over every rendered frame."""
        if self.range is not None:
            return float(self.range[0]), float(self.range[1])
        if not self.field:
            return 0.0, 1.0
        vals = np.concatenate([v["value"] for v in kept.values()])
        lo, hi = float(np.nanmin(vals)), float(np.nanmax(vals))
        return (lo, hi) if hi > lo else (lo - 0.5 * max(abs(lo), 1e-12), hi + 0.5 * max(abs(hi), 1e-12))

    @staticmethod
    def _glyphs(X0, x, cells, tris, cell_of, fiber, view):
        """Fibers pushed forward (F d / |F d|) in the cells under the surface, drawn at the centroids
        of the surface faces that face the camera (drawn over the surface, so those behind it and
        inside the body are left out)."""
        if cells.shape[1] == 4:
            F = cell_gradients(X0[cells[cell_of]], x[cells[cell_of]])
            d = np.einsum("nij,nj->ni", F, fiber[cell_of])
            elev, azim = np.radians(view)
            eye = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
            t = x[tris]
            front = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]) @ eye > 0   # outward tet faces
            tris, d = tris[front], d[front]
        else:
            d = fiber[cell_of]
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        edge = np.linalg.norm(x[tris[:, 1]] - x[tris[:, 0]], axis=1).mean()
        return fiber_glyph_overlay(x[tris].mean(axis=1), d, 1.2 * edge, max_glyphs=250)
