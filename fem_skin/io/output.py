"""Outputs: stats.json, PNG renders, surface series, and helpers that bring distributed fields
into input order. Every file is written to a temporary name and moved into place (``os.replace``),
so a reader never sees half a file; the per-frame run folder lives in ``fem_skin.io.run_folder``."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from mpi4py import MPI


def write_json(path: Path, data, comm: MPI.Comm):
    if comm.rank == 0:
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(data, indent=1, default=_jsonable))
        os.replace(tmp, path)


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def gather_input_order(mesh, values: np.ndarray) -> np.ndarray | None:
    """Per-dof values (local blocks) → array in input vertex order on rank 0 (None elsewhere)."""
    n_owned = mesh.num_dofs_owned
    ids = mesh.dof_input[:n_owned]
    parts = mesh.comm.gather((ids, np.asarray(values)[:n_owned]), root=0)
    if mesh.comm.rank != 0:
        return None
    n = max(int(p[0].max()) + 1 if len(p[0]) else 0 for p in parts)
    out = np.zeros((n,) + np.asarray(values).shape[1:])
    for i, v in parts:
        out[i] = v
    return out


def boundary_triangles(cells: np.ndarray) -> np.ndarray:
    """Surface triangles of a tet mesh (faces used once), or the triangles themselves."""
    return boundary_faces(cells)[0]


def boundary_faces(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(surface triangles, the cell each belongs to) of a tet mesh: faces used by exactly one tet
    (outer boundary and cavity walls), outward oriented for positively oriented tets; triangle
    cells map to themselves."""
    if cells.shape[1] == 3:
        return cells, np.arange(len(cells))
    faces = np.concatenate([cells[:, [1, 2, 3]], cells[:, [0, 3, 2]],
                            cells[:, [0, 1, 3]], cells[:, [0, 2, 1]]])
    owner = np.tile(np.arange(len(cells)), 4)
    key = np.sort(faces, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = counts[inv.ravel()] == 1
    return faces[once], owner[once]


def lambert(tri: np.ndarray, ambient: float) -> np.ndarray:
    """Per-triangle brightness in [ambient, 1] from a fixed light (two-sided: |n·l|)."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return ambient + (1 - ambient) * np.abs(n @ np.array([0.3, -0.4, 0.86]))


def fit_axes(ax, points: np.ndarray) -> None:
    """Equal scales on a 3D axes, fitted around ``points``."""
    lo, hi = points.min(0), points.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r); ax.set_ylim(c[1] - r, c[1] + r); ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))


# Shading of coloured renders: enough to read the shape, little enough to read the colour bar.
FIELD_AMBIENT = 0.7


def render_png(path: Path, points: np.ndarray, triangles: np.ndarray, title: str,
               face_color: np.ndarray | None = None, color_range=None, view=(25.0, -60.0),
               label: str = "", overlays=(), bounds: np.ndarray | None = None, metadata=None):
    """A shaded 3D view of a surface, optionally coloured by a per-triangle field on the fixed
    ``color_range`` (default: the field's min … max), in axes fitted around ``bounds`` (points
    of every frame of a run, so all its renders share the axes; default ``points``)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(6.4, 5.2), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    tri = points[triangles]
    if face_color is None:
        fc = plt.cm.bone(0.25 + 0.6 * lambert(tri, ambient=0.35))
    else:
        val = np.asarray(face_color, float)
        lo, hi = color_range if color_range is not None else (np.nanmin(val), np.nanmax(val))
        norm = plt.Normalize(lo, hi if hi > lo else lo + 1e-300)
        fc = plt.cm.viridis(norm(val))
        fc[:, :3] *= lambert(tri, ambient=FIELD_AMBIENT)[:, None]
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="viridis"), ax=ax, shrink=0.6, label=label)
    ax.add_collection3d(Poly3DCollection(tri, facecolors=fc, edgecolors="none", linewidths=0))
    if overlays:
        ax.computed_zorder = False      # overlays (glyphs) over the surface, in the order drawn
    for draw in overlays:
        draw(ax)
    fit_axes(ax, points if bounds is None else bounds)
    ax.view_init(*view)
    ax.set_xlabel("x"); ax.set_ylabel("y"); ax.set_zlabel("z")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    tmp = Path(path).with_name(Path(path).name + ".tmp")
    fig.savefig(tmp, format="png", metadata=metadata)
    plt.close(fig)
    os.replace(tmp, path)


def write_surface_series(path: Path, rest: np.ndarray, faces: np.ndarray, frames, dt: float):
    """A triangle surface's frames as an XDMF time series (meshio; call on one rank), with point
    data ``position`` and ``displacement`` from ``rest``; frame k at time (k + 1) dt."""
    import contextlib
    import meshio
    path = Path(path).resolve()
    # meshio writes the series' HDF5 file into the working directory: write from the output folder
    with contextlib.chdir(path.parent), meshio.xdmf.TimeSeriesWriter(path.name) as w:
        w.write_points_cells(rest, [("triangle", faces)])
        for k, X in enumerate(frames):
            w.write_data((k + 1) * dt, point_data={"position": X, "displacement": X - rest})
