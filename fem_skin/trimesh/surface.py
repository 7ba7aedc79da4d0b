"""Kinematic surface: a triangle mesh with fixed topology and per-frame vertex positions.

The kinematic (animated flesh) surface S_t over which skin anchors slide (skin-sliding reference §1).
Anchors are (face, barycentric) pairs; this module owns the mesh data they refer to:

- the face list (fixed for all frames) and the per-frame vertex positions;
- the face adjacency ``neighbors[f, i]``: the face across the edge OPPOSITE vertex i of face f
  (the edge on which beta_i = 0, reference §4), or -1 on a boundary;
- validation: same topology in every frame, finite coordinates, manifold edges (at most two faces per
  edge), consistent orientation, no zero-area face at rest. Every violation raises ``SurfaceError`` naming
  the source, the frame and the element.

Accepted inputs
---------------
``from_arrays(faces, frames)``
    ``frames`` is an array (nframes, nv, 3), a single (nv, 3) array (one frame), or a callable
    ``frame_index -> (nv, 3)`` together with ``frame_count``. Arrays are validated up front; a callable
    frame is validated the first time it is requested (before anyone uses it).
``from_folder(path)``
    Every file in ``path`` whose name contains a number and whose extension meshio can read (OBJ, PLY, VTK,
    VTU, STL, OFF, ...), sorted by the last number in the file name. Each file must hold the same triangle
    list; points may be 2D (z = 0 is added).
``from_xdmf(path)``
    A meshio XDMF time series (``meshio.xdmf.TimeSeriesWriter`` output). The triangle cells and the geometry
    are read once. Each time step gives the positions from point data ``"position"`` (absolute, (nv, 3))
    if present, otherwise geometry + point data ``"displacement"``. A step with neither is an error.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Callable

import numpy as np

from fem_skin.trimesh.barycentric import anchor_points
from fem_skin.trimesh.geometry import mean_edge_length, triangle_areas, unit_face_normals
from fem_skin.trimesh.topology import SurfaceError, face_neighbors

# --- tolerances -------------------------------------------------------------------------------------------
# A rest face is "zero area" when its area is below this fraction of (mean edge length)^2.
ZERO_AREA_REL = 1e-14


# --- the surface --------------------------------------------------------------------------------------------

@dataclass
class _FrameSource:
    """Where frame k comes from: a stacked array, or a callable frame -> (nv, 3)."""
    array: np.ndarray | None
    func: Callable[[int], np.ndarray] | None
    count: int
    labels: list[str] | None = None  # per-frame source label (file name), for messages


class KinematicSurface:
    """Triangle mesh with fixed topology and per-frame vertex positions (validated at construction)."""

    def __init__(self, faces, frames: _FrameSource, source: str, rest=None):
        self.source = source
        self.faces = np.ascontiguousarray(np.asarray(faces, dtype=np.int64))
        self._frames = frames
        self._validated: set[int] = set()
        # The rest pose anchors are placed on and rest-space figures measured on: frame 0
        # unless given (a USD rest time code or primvar that is not the first frame).
        self._rest = None if rest is None else np.ascontiguousarray(rest, dtype=np.float64)
        self.validate()

    # constructors ------------------------------------------------------------------------------------------
    @classmethod
    def from_arrays(cls, faces, frames, source: str = "<arrays>", frame_count: int | None = None,
                    rest=None, frame_labels: list[str] | None = None):
        """``frames``: array (nframes, nv, 3) or (nv, 3), or a callable ``k -> (nv, 3)`` with
        ``frame_count``; ``rest``: the rest pose when it is not frame 0; ``frame_labels``: what
        errors call each frame (a file, a USD prim at a time code)."""
        if callable(frames):
            if frame_count is None or frame_count < 1:
                raise SurfaceError(f"{source}: a callable frame source needs frame_count >= 1")
            return cls(faces, _FrameSource(None, frames, int(frame_count), frame_labels), source, rest)
        arr = np.asarray(frames, dtype=np.float64)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[2] != 3:
            raise SurfaceError(f"{source}: frames must have shape (nframes, nv, 3), got {arr.shape}")
        return cls(faces, _FrameSource(np.ascontiguousarray(arr), None, arr.shape[0], frame_labels),
                   source, rest)

    @classmethod
    def from_folder(cls, path):
        """Numbered mesh files (any meshio format) in ``path``, sorted by the last number in the name."""
        import meshio

        path = os.fspath(path)
        files = []
        for name in os.listdir(path):
            numbers = re.findall(r"\d+", os.path.splitext(name)[0])
            full = os.path.join(path, name)
            if numbers and os.path.isfile(full) and _meshio_can_read(name):
                files.append((int(numbers[-1]), name))
        if not files:
            raise SurfaceError(f"{path}: no numbered mesh files that meshio can read")
        files.sort()
        faces0, frames, labels = None, [], []
        for k, (_, name) in enumerate(files):
            full = os.path.join(path, name)
            try:
                mesh = meshio.read(full)
            except Exception as exc:  # meshio raises many types; report the file
                raise SurfaceError(f"{full} (frame {k}): meshio could not read it: {exc}") from exc
            tri = mesh.cells_dict.get("triangle")
            if tri is None:
                raise SurfaceError(f"{full} (frame {k}): no triangle cells")
            tri = np.asarray(tri, dtype=np.int64)
            if faces0 is None:
                faces0 = tri
            else:
                _check_same_topology(faces0, tri, f"{full} (frame {k})")
            frames.append(_points3(mesh.points, full, k))
        nv = {len(p) for p in frames}
        if len(nv) != 1:
            sizes = [len(p) for p in frames]
            k = next(i for i, s in enumerate(sizes) if s != sizes[0])
            raise SurfaceError(f"{os.path.join(path, files[k][1])} (frame {k}): topology change: "
                               f"{sizes[k]} vertices, frame 0 has {sizes[0]}")
        src = _FrameSource(np.stack(frames), None, len(frames), [os.path.join(path, n) for _, n in files])
        return cls(faces0, src, path)

    @classmethod
    def from_xdmf(cls, path):
        """meshio XDMF time series; positions from point data "position" or geometry + "displacement"."""
        import meshio

        path = os.fspath(path)
        frames = []
        try:
            with meshio.xdmf.TimeSeriesReader(path) as reader:
                points, cells = reader.read_points_cells()
                tri = [c.data for c in cells if c.type == "triangle"]
                if not tri:
                    kinds = sorted({c.type for c in cells}) or ["none"]
                    raise SurfaceError(f"{path}: no triangle cells in the XDMF grid (its cells: "
                                       f"{', '.join(kinds)}; a skin surface is a triangle mesh)")
                faces = np.concatenate(tri).astype(np.int64)
                base = _points3(points, path, 0)
                for k in range(reader.num_steps):
                    _, point_data, _ = reader.read_data(k)
                    if "position" in point_data:
                        X = _points3(point_data["position"], path, k)
                    elif "displacement" in point_data:
                        X = base + _points3(point_data["displacement"], path, k)
                    else:
                        raise SurfaceError(f"{path} (frame {k}): point data has neither 'position' nor "
                                           f"'displacement' (has {sorted(point_data)})")
                    if X.shape != base.shape:
                        raise SurfaceError(f"{path} (frame {k}): positions have shape {X.shape}, "
                                           f"geometry has {base.shape}")
                    frames.append(X)
        except SurfaceError:
            raise
        except Exception as exc:  # meshio raises many types on a file that is not a time series
            text = str(exc).strip().splitlines()
            raise SurfaceError(f"{path}: not a readable XDMF time series of triangles "
                               f"({type(exc).__name__}: {text[0] if text else ''})") from None
        if not frames:
            raise SurfaceError(f"{path}: the time series has no steps")
        return cls(faces, _FrameSource(np.stack(frames), None, len(frames)), path)

    # validation -------------------------------------------------------------------------------------------
    def validate(self):
        """Check faces, adjacency, orientation, rest areas and (for arrays/files) every frame."""
        f = self.faces
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise SurfaceError(f"{self.source}: faces must be a non-empty (nf, 3) array, got {f.shape}")
        X0 = self._raw_frame(0)
        if X0.ndim != 2 or X0.shape[1] != 3:
            raise SurfaceError(f"{self._label(0)} (frame 0): positions must be (nv, 3), got {X0.shape}")
        nv = len(X0)
        bad = np.flatnonzero(np.any((f < 0) | (f >= nv), axis=1))
        if len(bad):
            raise SurfaceError(f"{self.source}: face {bad[0]} {f[bad[0]].tolist()} indexes outside "
                               f"0..{nv - 1}")
        free = np.setdiff1d(np.arange(nv), f)
        if len(free):
            # a vertex no face holds cannot carry an anchor; a truncated OBJ frame reads as its
            # first faces with every vertex
            raise SurfaceError(f"{self._label(0)} (frame 0): {len(free)} of {nv} vertices belong to "
                               f"no face (the first: vertex {free[0]}); is the file truncated? "
                               f"({len(f)} faces read)")
        self.nv = nv
        self.neighbors, self.boundary_edge = face_neighbors(f, self.source)
        if self._frames.array is not None:
            for k in range(self._frames.count):
                self._check_frame(k, self._frames.array[k])
        else:
            self._check_frame(0, X0)
        rest, where = X0, f"{self._label(0)} (frame 0)"
        if self._rest is not None:
            rest, where = self._rest, f"{self.source} (rest pose)"
            if rest.shape != (nv, 3):
                raise SurfaceError(f"{where}: positions have shape {rest.shape}, expected ({nv}, 3)")
            bad = np.flatnonzero(~np.isfinite(rest).all(axis=1))
            if len(bad):
                raise SurfaceError(f"{where}: non-finite coordinate at vertex {bad[0]} "
                                   f"{rest[bad[0]].tolist()}")
        areas = triangle_areas(rest, f)
        h = mean_edge_length(rest, f)
        small = np.flatnonzero(areas <= ZERO_AREA_REL * h * h)
        if len(small):
            k = int(small[0])
            raise SurfaceError(f"{where}: zero-area face {k} {f[k].tolist()} at rest "
                               f"(area {areas[k]:.3e})")
        self.rest_mean_edge = h

    def _check_frame(self, k: int, X: np.ndarray):
        if X.shape != (self.nv, 3):
            raise SurfaceError(f"{self._label(k)} (frame {k}): positions have shape {X.shape}, "
                               f"expected ({self.nv}, 3) (topology change)")
        finite = np.isfinite(X).all(axis=1)
        if not finite.all():
            v = int(np.flatnonzero(~finite)[0])
            faces_of_v = np.flatnonzero(np.any(self.faces == v, axis=1))
            raise SurfaceError(f"{self._label(k)} (frame {k}): non-finite coordinate at vertex {v} "
                               f"{X[v].tolist()} (faces {faces_of_v[:6].tolist()})")
        self._validated.add(k)

    def _label(self, k: int) -> str:
        labels = self._frames.labels
        return labels[k] if labels is not None and k < len(labels) else self.source

    def _raw_frame(self, k: int) -> np.ndarray:
        if self._frames.array is not None:
            return self._frames.array[k]
        X = np.asarray(self._frames.func(k), dtype=np.float64)
        return X

    # access -----------------------------------------------------------------------------------------------
    @property
    def frame_count(self) -> int:
        return self._frames.count

    @property
    def rest(self) -> np.ndarray:
        """The rest pose (nv, 3): frame 0 unless the source gave its own."""
        return self.positions(0) if self._rest is None else self._rest

    def positions(self, frame: int) -> np.ndarray:
        """Vertex positions (nv, 3) of ``frame`` (validated before it is returned)."""
        frame = int(frame)
        if not 0 <= frame < self.frame_count:
            raise IndexError(f"{self.source}: frame {frame} out of range 0..{self.frame_count - 1}")
        X = np.ascontiguousarray(self._raw_frame(frame), dtype=np.float64)
        if frame not in self._validated:
            self._check_frame(frame, X)
        return X

    def _X(self, X) -> np.ndarray:
        if isinstance(X, (int, np.integer)):
            return self.positions(int(X))
        return np.asarray(X, dtype=np.float64)

    def point(self, faces, bary, X) -> np.ndarray:
        """3D points of anchors (face, barycentric); ``X`` is a positions array or a frame index."""
        return anchor_points(self._X(X), self.faces, faces, bary)

    def face_normals(self, X) -> np.ndarray:
        """Unit face normals (nf, 3) for positions ``X`` (array or frame index); zero for zero-area faces."""
        return unit_face_normals(self._X(X), self.faces)

    def __repr__(self):
        return (f"KinematicSurface(source={self.source!r}, nv={self.nv}, nf={len(self.faces)}, "
                f"frames={self.frame_count})")


def _points3(points, source, k) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise SurfaceError(f"{source} (frame {k}): points must be (nv, 2) or (nv, 3), got {p.shape}")
    if p.shape[1] == 2:
        p = np.column_stack([p, np.zeros(len(p))])
    return p


def _check_same_topology(faces0, faces, label):
    if faces.shape != faces0.shape:
        raise SurfaceError(f"{label}: topology change: {len(faces)} faces, frame 0 has {len(faces0)}")
    diff = np.flatnonzero(np.any(faces != faces0, axis=1))
    if len(diff):
        k = int(diff[0])
        raise SurfaceError(f"{label}: topology change at face {k}: {faces[k].tolist()}, "
                           f"frame 0 has {faces0[k].tolist()}")


def _meshio_can_read(name: str) -> bool:
    import meshio

    lower = name.lower()
    return any(lower.endswith(ext) for ext in meshio.extension_to_filetypes)
