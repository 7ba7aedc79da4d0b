"""Layering (muscle → flesh → skin): the boundary surface of a volumetric simulation, exported
as a kinematic frame sequence that a skin simulation reads with
``KinematicSurface.from_folder`` (numbered OBJ/PLY files) or ``KinematicSurface.from_xdmf``
(a meshio XDMF time series with point data ``position``).

Frame 0 is the rest surface (the skin's rest frame); frame k + 1 is the surface after simulation
frame k. The surface keeps one topology for the whole sequence: the boundary triangles of the
input tets, outward oriented, with vertices renumbered compactly (``vertex_ids`` maps them back
to the tet mesh's input vertices).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fem_skin.trimesh.topology import boundary_triangles

FORMATS = ("obj", "ply", "xdmf")


def boundary_surface(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(faces over compact vertex ids, input vertex id of each surface vertex)."""
    tris = boundary_triangles(cells)
    vertex_ids, faces = np.unique(tris, return_inverse=True)
    return faces.reshape(-1, 3).astype(np.int64), vertex_ids


class SurfaceExporter:
    """Writes the boundary surface of a tet mesh frame by frame (rank 0 writes)."""

    def __init__(self, cells: np.ndarray, folder: str | Path, fmt: str = "obj", name: str = "surface"):
        if fmt not in FORMATS:
            raise ValueError(f"unknown surface format {fmt!r}; known: {', '.join(FORMATS)}")
        self.faces, self.vertex_ids = boundary_surface(cells)
        self.folder, self.fmt, self.name = Path(folder), fmt, name
        self.folder.mkdir(parents=True, exist_ok=True)
        self.count = 0
        self._writer = None

    @property
    def path(self) -> Path:
        """What a KinematicSurface reads: the folder (OBJ/PLY) or the .xdmf file."""
        return self.folder / f"{self.name}.xdmf" if self.fmt == "xdmf" else self.folder

    def write(self, points_input: np.ndarray):
        import meshio
        pts = np.asarray(points_input, float)[self.vertex_ids]
        if self.fmt == "xdmf":
            from meshio.xdmf.time_series import write_xml
            if self._writer is None:
                # Inline XML data: meshio's HDF mode puts the .h5 in the working directory and
                # truncates it when re-entered, and a skin run may read the series mid-way.
                self._writer = meshio.xdmf.TimeSeriesWriter(str(self.path), data_format="XML")
                self._writer.write_points_cells(pts, [("triangle", self.faces)])
            self._writer.write_data(float(self.count), point_data={"position": pts})
            write_xml(self.path, self._writer.xdmf_file)      # complete index after every frame
        else:
            meshio.write(self.folder / f"{self.name}_{self.count:04d}.{self.fmt}",
                         meshio.Mesh(pts, [("triangle", self.faces)]))
        self.count += 1
