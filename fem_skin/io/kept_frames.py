"""A run folder read back (``fem_skin.io.run_folder`` writes it): stats.json, the mesh and the frames
stats.json names. A failed, interrupted or resumed run reads exactly the frames it kept, since
stats.json never names a frame whose file is incomplete. Every problem is a ``RunFolderError``
naming the folder and the file."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fem_skin.config.schema import SceneError
from fem_skin.io.run_folder import STATS, read_json


class RunFolderError(SceneError):
    pass


@dataclass
class KeptMesh:
    points: np.ndarray
    cells: np.ndarray
    cell_tags: np.ndarray
    names: dict
    polygons: dict | None        # face_vertex_counts, face_vertex_indices, triangle_face, left_handed


class KeptRun:
    """``stats`` (stats.json), ``records`` (the kept frames' records), ``mesh`` (KeptMesh),
    ``frame(record)`` (its fields in input order)."""

    def __init__(self, run_dir):
        self.dir = d = Path(run_dir)
        if not d.is_dir():
            raise RunFolderError(f"{d}: no such run folder")
        path = d / STATS
        if not path.is_file():
            raise RunFolderError(f"{d}: not a run folder (no {STATS})")
        try:
            self.stats = read_json(path)
        except ValueError as e:
            raise RunFolderError(f"{path}: {e}") from None
        missing = [k for k in ("name", "frames", "frames_completed", "scene_config", "time")
                   if k not in self.stats]
        if missing:
            raise RunFolderError(f"{path}: has no {missing[0]!r} (a folder of an older fem_skin, or "
                                 f"not a run's stats.json): run the scene again to export it")
        self.name = self.stats["name"]
        self.records = list(self.stats["frames"][: int(self.stats["frames_completed"])])
        if not self.records:
            raise RunFolderError(f"{d}: the run kept no completed frame (status "
                                 f"{self.stats.get('status')!r}): nothing to export")
        self.mesh_file = d / f"{self.name}.h5"
        for p in [self.mesh_file] + [self.frame_file(r) for r in self.records]:
            if not p.is_file():
                raise RunFolderError(f"{d}: {p.relative_to(d)} is missing (the run wrote no frame "
                                     f"files: [output] xdmf or usd must be true)")
        self.mesh = self._read_mesh()

    def frame_file(self, record) -> Path:
        return self.dir / "frames" / f"{int(record['frame']):04d}.h5"

    def _read_mesh(self) -> KeptMesh:
        import h5py
        try:
            with h5py.File(self.mesh_file, "r") as h:
                points, cells = h["geometry"][()], h["topology"][()]
                tags = h["cell_tags"][()] if "cell_tags" in h else np.ones(len(cells), np.int64)
                names = json.loads(h.attrs.get("names", "{}"))
                poly = None
                if "face_vertex_counts" in h:
                    poly = {k: h[k][()] for k in ("face_vertex_counts", "face_vertex_indices", "triangle_face")}
                    poly["left_handed"] = bool(h.attrs.get("left_handed", False))
        except (OSError, KeyError) as e:
            raise RunFolderError(f"{self.mesh_file}: not a run's mesh file ({e})") from None
        return KeptMesh(points, cells, tags, names, poly)

    def frame(self, record) -> tuple[dict, dict]:
        """(name → array, name → "Node" | "Cell") of every field in the frame's file, in input
        vertex or cell order."""
        import h5py
        p = self.frame_file(record)
        try:
            with h5py.File(p, "r") as h:
                arrays = {k: h[k][()] for k in h.keys()}
                centers = json.loads(h.attrs.get("centers", "{}"))
        except OSError as e:
            raise RunFolderError(f"{p}: not readable ({e})") from None
        n = len(self.mesh.points)
        for k, v in arrays.items():
            centers.setdefault(k, "Node" if len(v) == n else "Cell")
        return arrays, centers
