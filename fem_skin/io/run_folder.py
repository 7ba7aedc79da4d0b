"""A run's output folder, durable frame by frame (what ``Simulation.run`` writes)::

    DIR/NAME.xdmf              ParaView index: one grid per completed frame (rewritten atomically)
    DIR/NAME.h5                the mesh in input order (``/geometry``, ``/topology``, ``/cell_tags``;
                               a polygon mesh's ``/face_vertex_counts``, ``/face_vertex_indices``,
                               ``/triangle_face``)
    DIR/frames/NNNN.h5         frame NNNN: ``displacement`` and every effect's output field,
                               in input vertex (Node) or input cell (Cell) order
    DIR/checkpoint/NNNN.rRofN.npz   rank R's state after frame NNNN (the last completed frame only)
    DIR/stats.json             frame records, ``frames_completed``, ``failure``, ``scene_hash``

Every file is written under a temporary name and moved into place with ``os.replace``. A frame is
committed in this order: its HDF5 file, every rank's checkpoint, a barrier, then the index and
stats.json (rank 0). A kill at any moment (SIGKILL included) therefore leaves an index and a
stats.json that name exactly the frames whose files are complete, and a checkpoint for the last
of them; a resume continues from there and overwrites whatever a killed frame left half done.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_skin.fem import compat
from fem_skin.io.output import write_json
from fem_skin.config.schema import SceneError

STATS = "stats.json"
TOPOLOGY = {4: "Tetrahedron", 3: "Triangle"}
ATTRIBUTE_TYPE = {1: "Scalar", 3: "Vector", 6: "Tensor6", 9: "Tensor"}


class ResumeError(SceneError):
    """A resume that cannot continue the folder's run (other scene, rank count, partition)."""


def scene_hash(scene) -> str:
    """sha256 of the validated scene with its overrides (canonical JSON): what a resume must match."""
    text = json.dumps(scene.raw, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass
class FieldLayout:
    """Where the owned values of one dolfinx Function go in input order."""
    name: str
    center: str            # "Node" (P1, input vertex order) or "Cell" (DG0, input cell order)
    width: int             # values per vertex / cell
    local: np.ndarray      # owned local block indices
    ids: np.ndarray        # their input vertex / cell ids


def field_layout(mesh, f, name: str | None = None) -> FieldLayout:
    V = f.function_space
    cd = compat.cell_dofs(V)
    width = V.dofmap.index_map_bs
    if cd.shape[1] == 1:                                  # DG0: one dof per cell
        own = np.arange(mesh.num_cells_owned)
        return FieldLayout(name or f.name, "Cell", width, cd[own, 0], mesh.cell_input[own])
    if cd.shape[1] == mesh.cell_dofs.shape[1]:            # P1: dofs follow the cell vertices
        dof_input = np.empty(V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts, np.int64)
        dof_input[cd.ravel()] = mesh.dof_input[mesh.cell_dofs.ravel()]
        own = np.arange(V.dofmap.index_map.size_local)
        return FieldLayout(name or f.name, "Node", width, own, dof_input[own])
    raise ValueError(f"output field {f.name!r}: only P1 and DG0 fields can be written "
                     f"({cd.shape[1]} dofs per cell)")


def gather_field(layout: FieldLayout, f, comm, count: int) -> np.ndarray | None:
    """The Function's values in input order on rank 0 (None elsewhere); ``count`` entries."""
    vals = f.x.array.reshape(-1, layout.width)[layout.local]
    parts = comm.gather((layout.ids, vals), root=0)
    if comm.rank != 0:
        return None
    out = np.zeros((count, layout.width))
    for ids, v in parts:
        out[ids] = v
    return out[:, 0] if layout.width == 1 else out


class RunFolder:
    def __init__(self, out_dir: str | Path, name: str, comm: MPI.Comm):
        self.dir, self.name, self.comm = Path(out_dir), name, comm
        self.frames_dir = self.dir / "frames"
        self.ckpt_dir = self.dir / "checkpoint"
        self.index = self.dir / f"{name}.xdmf"
        self.mesh_file = self.dir / f"{name}.h5"
        self.stats_path = self.dir / STATS

    # -- opening -------------------------------------------------------------------------------
    def open(self, resume: bool) -> dict | None:
        """Create the folder and clear what dead runs left (temporary files, staging folders of
        dead processes). A fresh run also removes the previous run's frames, checkpoints, index
        and stats; a resume returns the previous stats.json (None when there is none)."""
        prev, err = None, None
        if self.comm.rank == 0:
            try:
                prev = self._open_rank0(resume)
            except (OSError, ValueError) as e:
                err = f"{self.dir}: cannot use as output folder: {e}"
        err = self.comm.bcast(err, root=0)
        if err:
            raise SceneError(err)
        return self.comm.bcast(prev, root=0)

    def _open_rank0(self, resume: bool):
        if self.dir.exists() and not self.dir.is_dir():
            raise NotADirectoryError("it is a file")
        self.dir.mkdir(parents=True, exist_ok=True)
        _remove_dead_staging(self.dir)
        for folder in (self.dir, self.frames_dir, self.ckpt_dir):
            for tmp in folder.glob("*.tmp") if folder.is_dir() else ():
                tmp.unlink()
        prev = None
        if resume and self.stats_path.exists():
            prev = json.loads(self.stats_path.read_text())
        elif not resume:
            for d in (self.frames_dir, self.ckpt_dir):
                shutil.rmtree(d, ignore_errors=True)
            for f in (self.stats_path, self.index, self.mesh_file):
                f.unlink(missing_ok=True)
        probe = self.dir / ".write-probe.tmp"       # read-only or full file systems fail here
        probe.write_bytes(b"x")
        probe.unlink()
        return prev

    # -- frames --------------------------------------------------------------------------------
    def frame_file(self, frame: int) -> Path:
        return self.frames_dir / f"{frame:04d}.h5"

    def write_mesh(self, data):
        """Rank 0: the mesh (a MeshData) in input order: the index's geometry and topology, and
        what an export writes besides: region tags and names, and a polygon mesh's original
        faces with the face of each triangle."""
        arrays = {"geometry": np.asarray(data.points, float), "topology": np.asarray(data.cells, np.int64),
                  "cell_tags": np.asarray(data.cell_tags, np.int64)}
        attrs = {"names": json.dumps({str(k): int(v) for k, v in data.names.items()})}
        p = data.polygons
        if p is not None:
            arrays.update(face_vertex_counts=p.counts, face_vertex_indices=p.indices,
                          triangle_face=p.triangle_face)
            attrs["left_handed"] = bool(p.left_handed)
        _write_h5(self.mesh_file, arrays, attrs)

    def write_frame(self, frame: int, t: float, arrays: dict, centers: dict | None = None):
        """Rank 0: one frame's fields (input order); ``centers`` {name: "Node" | "Cell"} is kept
        with them (a reader need not guess it from the lengths, which may agree)."""
        self.frames_dir.mkdir(exist_ok=True)
        attrs = {"frame": frame, "time": t}
        if centers:
            attrs["centers"] = json.dumps(centers)
        _write_h5(self.frame_file(frame), arrays, attrs)

    def write_index(self, cells_shape, n_points: int, fields: list[FieldLayout], frames):
        """Rank 0: the XDMF index over ``frames`` [(frame, time)]."""
        n_cells, per_cell = cells_shape
        root = ET.Element("Xdmf", Version="3.0")
        coll = ET.SubElement(ET.SubElement(root, "Domain"), "Grid", Name=self.name,
                             GridType="Collection", CollectionType="Temporal")
        mesh_h5 = self.mesh_file.name
        for frame, t in frames:
            g = ET.SubElement(coll, "Grid", Name=f"frame {frame}", GridType="Uniform")
            ET.SubElement(g, "Time", Value=repr(float(t)))
            topo = ET.SubElement(g, "Topology", TopologyType=TOPOLOGY[per_cell],
                                 NumberOfElements=str(n_cells))
            _data_item(topo, f"{mesh_h5}:/topology", (n_cells, per_cell), "Int")
            _data_item(ET.SubElement(g, "Geometry", GeometryType="XYZ"), f"{mesh_h5}:/geometry",
                       (n_points, 3), "Float")
            ref = self.frame_file(frame).relative_to(self.dir).as_posix()
            for fl in fields:
                n = n_points if fl.center == "Node" else n_cells
                att = ET.SubElement(g, "Attribute", Name=fl.name, Center=fl.center,
                                    AttributeType=ATTRIBUTE_TYPE.get(fl.width, "Matrix"))
                _data_item(att, f"{ref}:/{fl.name}", (n,) if fl.width == 1 else (n, fl.width), "Float")
        ET.indent(root)
        _replace_bytes(self.index, b'<?xml version="1.0"?>\n' + ET.tostring(root))

    # -- checkpoints ---------------------------------------------------------------------------
    def _ckpt(self, frame: int) -> Path:
        return self.ckpt_dir / f"{frame:04d}.npz"

    def save_checkpoint(self, frame: int, state: dict, mesh):
        """The state after ``frame`` (``Simulation.checkpoint`` of every rank) in input order,
        written by rank 0: a resume may use any number of ranks and any partition."""
        full = _to_input_order(state, mesh)
        if self.comm.rank == 0:
            self.ckpt_dir.mkdir(exist_ok=True)
            tmp = self._ckpt(frame).with_suffix(".npz.tmp")
            with open(tmp, "wb") as fh:
                np.savez(fh, **full)
            os.replace(tmp, self._ckpt(frame))

    def load_checkpoint(self, frame: int, mesh) -> dict:
        """This rank's part of the state after ``frame`` (local order, ghosts included)."""
        path = self._ckpt(frame)
        if not path.exists():
            raise ResumeError(f"{self.dir}: --resume: stats.json names {frame + 1} completed frames "
                              f"but there is no checkpoint {path.relative_to(self.dir)}")
        with np.load(path) as z:
            full = {k: z[k] for k in z.files}
        return _to_local_order(full, mesh)

    def commit(self, stats: dict, index_args):
        """After every rank saved its checkpoint of the frame: the index and stats.json name it.
        The checkpoint before stays until the next commit: a kill between the two replaces
        leaves stats.json naming the frame before."""
        self.comm.barrier()
        if self.comm.rank == 0 and index_args is not None:      # None: the scene writes no XDMF
            self.write_index(*index_args)
        write_json(self.stats_path, stats, self.comm)
        done = stats["frames_completed"]
        if self.comm.rank == 0:
            keep = {self._ckpt(done - 1).name, self._ckpt(done - 2).name}
            for p in self.ckpt_dir.glob("*.npz"):
                if p.name not in keep:
                    p.unlink(missing_ok=True)

    def record_interrupt(self, signal_name: str, scene_path, initial: dict):
        """Rank 0, no collective calls (the other ranks may be anywhere): stats.json as it is on
        disk (``initial`` when there is none yet) with the interruption as its failure."""
        if self.comm.rank != 0:
            return
        stats = json.loads(self.stats_path.read_text()) if self.stats_path.exists() else initial
        frame = stats["frames_completed"]
        stats["status"] = "interrupted"
        stats["failure"] = {"frame": frame, "reason": "INTERRUPTED",
                            "message": f"{scene_path}: interrupted by {signal_name} during frame {frame}"}
        write_json(self.stats_path, stats, self.comm)

    def listing(self) -> list[Path]:
        """The folder's top-level entries (rank 0's view, on every rank)."""
        names = sorted(self.dir.iterdir()) if self.comm.rank == 0 else None
        return self.comm.bcast(names, root=0)

    def drop_checkpoints(self):
        """A completed run needs none (a resume of it has nothing to do)."""
        self.comm.barrier()
        if self.comm.rank == 0:
            shutil.rmtree(self.ckpt_dir, ignore_errors=True)


def _data_item(parent, text: str, dims, number_type: str):
    item = ET.SubElement(parent, "DataItem", Dimensions=" ".join(map(str, dims)),
                         NumberType=number_type, Precision="8", Format="HDF")
    item.text = text


def _write_h5(path: Path, arrays: dict, attrs: dict):
    import h5py
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as h:
        for k, v in arrays.items():
            h.create_dataset(k, data=v)
        h.attrs.update(attrs)
    os.replace(tmp, path)


def _replace_bytes(path: Path, data: bytes):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _remove_dead_staging(folder: Path):
    """``.partial-PID`` staging folders (earlier versions staged a run there) of dead processes."""
    for d in folder.glob(".partial-*"):
        try:
            os.kill(int(d.name.removeprefix(".partial-")), 0)
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
        except (ValueError, PermissionError):
            continue


# Checkpoint keys "vertex/…" and "cell/…" hold per-local-vertex (P1 block) and per-local-cell
# arrays, ghosts included; any other key is the same on every rank (rank 0's is kept).
def _to_input_order(state: dict, mesh) -> dict:
    out = {}
    for key, value in state.items():
        kind = key.split("/", 1)[0]
        if kind in ("vertex", "cell"):
            ids, n = ((mesh.dof_input, mesh.num_dofs_owned) if kind == "vertex" else
                      (mesh.cell_input, mesh.num_cells_owned))
            parts = mesh.comm.gather((ids[:n], np.asarray(value)[:n]), root=0)
            if mesh.comm.rank == 0:
                total = sum(len(i) for i, _ in parts)
                full = np.zeros((total,) + np.shape(value)[1:], np.asarray(value).dtype)
                for i, v in parts:
                    full[i] = v
                out[key] = full
        else:
            out[key] = value
    return out


def _to_local_order(full: dict, mesh) -> dict:
    return {key: (value[mesh.dof_input] if key.startswith("vertex/") else
                  value[mesh.cell_input] if key.startswith("cell/") else value)
            for key, value in full.items()}
