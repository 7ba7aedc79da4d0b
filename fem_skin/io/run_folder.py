"""A run's output folder, durable frame by frame (what ``Simulation.run`` writes)::

    DIR/NAME.xdmf              ParaView index: one grid per completed frame (rewritten atomically)
    DIR/NAME.h5                the mesh in input order (``/geometry``, ``/topology``, ``/cell_tags``;
                               a polygon mesh's ``/face_vertex_counts``, ``/face_vertex_indices``,
                               ``/triangle_face``)
    DIR/frames/NNNN.h5         frame NNNN: ``displacement`` and every effect's output field,
                               in input vertex (Node) or input cell (Cell) order
    DIR/checkpoint/NNNN.npz    the state after frame NNNN (the last completed frame only)
    DIR/stats.json             frame records, ``frames_completed``, ``failure``, ``scene_hash``,
                               ``format`` and ``files`` (the manifest)

Every file is written under a temporary name (NAME + ".tmp") and moved into place with
``os.replace``. A frame is committed in this order: its HDF5 file, the checkpoint (rank 0, in
input order), a barrier, then the index and stats.json (rank 0). A kill at any moment (SIGKILL
included) therefore leaves an index and a stats.json that name exactly the frames whose files are
complete, and a checkpoint for the last of them; a resume continues from there and overwrites
whatever a killed frame left half done.

**What a run owns.** stats.json lists in ``files`` every path the run made, written ahead: a
file (or a folder the run created) is in the manifest on disk before it is first written, so a
kill never leaves a file of the run that the manifest does not name. A run deletes only manifest
entries (and their temporary names): a fresh run those of the previous run in the folder, a
completed run its checkpoints. A folder is a fem-skin run folder when its stats.json is such a
record (``format``; a record of an earlier version, without a manifest, counts too, and nothing
of it is deleted); a non-empty folder that is not is refused unless ``--force`` (then nothing in
it is deleted, and files with the run's names are replaced). A resume needs a readable record
and checkpoint; a malformed one is a clear error naming the file.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
from mpi4py import MPI

from fem_skin.fem import compat
from fem_skin.io.output import replace_atomically, write_bytes, write_json, write_npz
from fem_skin.config.schema import SceneError

STATS = "stats.json"
TOPOLOGY = {4: "Tetrahedron", 3: "Triangle"}
ATTRIBUTE_TYPE = {1: "Scalar", 3: "Vector", 6: "Tensor6", 9: "Tensor"}

# A run record nests a few levels (stats → frames → record → anchors); deeper nesting is refused
# here, so the answer does not hang on the interpreter's JSON recursion limit (Python 3.11 gives up
# near 1,000 levels, 3.13 parses 5,000 and gives up later).
MAX_JSON_DEPTH = 100
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def json_depth(text: str) -> int:
    """How deep the arrays and objects of JSON ``text`` nest (brackets inside strings do not count)."""
    b = np.frombuffer(_JSON_STRING.sub('""', text).encode(), dtype=np.uint8)
    steps = np.isin(b, (ord("["), ord("{"))).astype(np.int64) - np.isin(b, (ord("]"), ord("}")))
    return int(np.cumsum(steps).max(initial=0))


def read_json(path: Path):
    """The JSON in ``path``; ValueError("is not readable JSON (why)") where it is not, or nests
    deeper than MAX_JSON_DEPTH."""
    try:
        text = Path(path).read_text()
        depth = json_depth(text)
        if depth > MAX_JSON_DEPTH:
            raise ValueError(f"nested {depth} levels deep, more than {MAX_JSON_DEPTH}")
        return json.loads(text)
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:
        raise ValueError(f"is not readable JSON ({str(e).splitlines()[0][:100]})") from None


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


STATUSES = ("running", "complete", "failed", "interrupted")
# stats.json's "format": what marks a folder as a fem-skin run's (earlier versions wrote none).
FORMAT = "fem-skin run folder 1"
LEGACY_KEYS = ("scene_hash", "frames_completed", "frames", "status")


def record_problem(data) -> str | None:
    """Why ``data`` (a parsed stats.json) is not a fem-skin run record, or None. A record of an
    earlier version (no ``format``, no manifest) is one if it has their keys."""
    if not isinstance(data, dict):
        return f"a {type(data).__name__}, not a table"
    if data.get("format") != FORMAT and not all(k in data for k in LEGACY_KEYS):
        return f"no 'format': {FORMAT!r}"
    files = data.get("files", [])
    if not isinstance(files, list) or not all(isinstance(f, str) and _safe(f) for f in files):
        return "'files' is not a list of paths inside the folder"
    frames, done = data.get("frames"), data.get("frames_completed")
    if not isinstance(frames, list) or not all(isinstance(r, dict) for r in frames):
        return "'frames' is not a list of frame records"
    if isinstance(done, bool) or not isinstance(done, int) or not 0 <= done <= len(frames):
        return f"'frames_completed' = {done!r} is not a count of its {len(frames)} frame records"
    if [r.get("frame") for r in frames[:done]] != list(range(done)):
        return "its frame records are not frames 0, 1, 2, ..."
    if not isinstance(data.get("scene_hash"), str) or data.get("status") not in STATUSES:
        return "'scene_hash' or 'status' missing or malformed"
    return None


def _safe(rel: str) -> bool:
    """A manifest entry: a relative path inside the folder (a tampered stats.json naming
    '../x' or '/etc/x' must not make a run delete outside its folder)."""
    p = PurePosixPath(rel)
    return bool(rel) and not p.is_absolute() and ".." not in p.parts and "\\" not in rel \
        and "\0" not in rel


class RunFolder:
    """The folder of one run. ``files`` is the manifest: relative paths this run made or is
    about to make (folders end in '/')."""

    def __init__(self, out_dir: str | Path, name: str, comm: MPI.Comm):
        self.dir, self.name, self.comm = Path(out_dir), name, comm
        self.frames_dir = self.dir / "frames"
        self.ckpt_dir = self.dir / "checkpoint"
        self.index = self.dir / f"{name}.xdmf"
        self.mesh_file = self.dir / f"{name}.h5"
        self.stats_path = self.dir / STATS
        self.files: set[str] = set()

    # -- the manifest --------------------------------------------------------------------------
    def claim(self, *paths: Path) -> None:
        """Paths the run is about to write (in the manifest of the next stats.json)."""
        self.files.update(Path(p).relative_to(self.dir).as_posix() for p in paths)

    def claim_dirs(self, *dirs: Path) -> None:
        """Folders the run will create: its own when they do not exist yet (a folder the user
        made stays the user's)."""
        for d in dirs:
            if not Path(d).is_dir():
                self.files.add(Path(d).relative_to(self.dir).as_posix() + "/")

    def record(self, stats: dict) -> dict:
        """``stats`` as stats.json holds it: with the format and the manifest."""
        return {**stats, "format": FORMAT, "files": sorted(self.files)}

    def write_stats(self, stats: dict) -> None:
        write_json(self.stats_path, self.record(stats), self.comm)

    # -- opening -------------------------------------------------------------------------------
    def open(self, resume: bool, force: bool = False, inputs=()) -> dict | None:
        """Create the folder and clear what the run in it owns: the temporary names of its
        manifest, and (a fresh run) the previous run's files. A folder that is not empty and not
        a fem-skin run folder is refused unless ``force``; an input of the run (the scene file,
        its mesh) that the run would overwrite is refused always. A resume returns the previous
        stats.json (None when there is none; a malformed one is a ResumeError)."""
        prev, err = None, None
        if self.comm.rank == 0:
            try:
                prev = self._open_rank0(resume, force, inputs)
            except SceneError as e:
                err = str(e)
            except (OSError, ValueError) as e:
                err = f"{self.dir}: cannot use as output folder: {e}"
        err = self.comm.bcast(err, root=0)
        if err:
            raise ResumeError(err) if resume else SceneError(err)
        self.files = self.comm.bcast(self.files, root=0)
        return self.comm.bcast(prev, root=0)

    def check(self, resume: bool, force: bool, inputs=()) -> dict | None:
        """Read only (rank 0; the command line asks before building anything): refuse the
        folder (SceneError, ResumeError) where the run may not use it; the previous record
        (None when there is none). An earlier version's record (no manifest) marks a run
        folder too."""
        if self.dir.exists() and not self.dir.is_dir():
            raise SceneError(f"--out {self.dir}: is a file, not a folder")
        for p in inputs:
            if self._writes(Path(p)):
                raise SceneError(f"--out {self.dir}: {p} is an input of this run and a path the "
                                 f"run writes; move it or choose another --out")
        prev, why = self._read_record()
        if resume and why is not None:
            raise ResumeError(f"{self.dir}: --resume: {self.stats_path} {why}; this folder "
                              f"cannot be resumed (start over in a new --out, or with --force)")
        if prev is None and not force and self.dir.is_dir():
            held = sorted(p.name for p in self.dir.iterdir())
            if held:
                shown = ", ".join(held[:5]) + (f" (and {len(held) - 5} more)" if len(held) > 5 else "")
                raise SceneError(f"--out {self.dir}: not empty and not a fem-skin run folder "
                                 f"({why or 'no ' + STATS}; it holds {shown}); choose an empty or "
                                 f"new folder, or add --force to write into it (nothing there is "
                                 f"deleted; files with the run's names are replaced)")
        return prev

    def _open_rank0(self, resume: bool, force: bool, inputs):
        prev = self.check(resume, force, inputs)
        self.dir.mkdir(parents=True, exist_ok=True)
        # nothing of an earlier version's run is known to be its own: nothing is deleted
        owned = set(prev.get("files", [])) if prev is not None and prev.get("format") == FORMAT else set()
        self.files = set(owned)
        if prev is not None:
            _remove_dead_staging(self.dir)
        self._remove({f + ".tmp" for f in owned if not f.endswith("/")})
        if not resume or prev is None:
            self._remove(owned)
            self.files = set()
            prev = None
        probe = self.dir / ".write-probe.tmp"       # read-only or full file systems fail here
        probe.write_bytes(b"x")
        probe.unlink()
        return prev

    def _writes(self, path: Path) -> bool:
        """Whether ``path`` (an input of the run) is one the run writes or deletes."""
        try:
            p = path.resolve()
        except (OSError, RuntimeError):
            return False
        d = self.dir.resolve()
        fixed = {d / STATS, d / self.index.name, d / self.mesh_file.name}
        inside = any(q in p.parents for q in (d / "frames", d / "checkpoint"))
        return p in fixed or inside or (p.parent == d and p.name.startswith(self.name)
                                        and p.suffix in (".png", ".xdmf", ".h5"))

    def _read_record(self):
        """(stats.json as a run record, None) or (None, why it is not one; None if absent)."""
        if not self.stats_path.exists():
            return None, None
        try:
            data = read_json(self.stats_path)
        except ValueError as e:
            return None, str(e)
        problem = record_problem(data)
        if problem:
            return None, f"is not a fem-skin run record ({problem})"
        return data, None

    def _remove(self, rels) -> None:
        """Delete manifest entries: files, then folders left empty (deepest first). Entries that
        are gone, not regular files, or reach outside the folder through a link are skipped."""
        root = self.dir.resolve()
        for rel in sorted(rels, key=lambda r: (r.endswith("/"), -r.count("/"))):
            if not _safe(rel.rstrip("/")):
                continue
            p = self.dir / rel.rstrip("/")
            try:
                if root not in p.resolve().parents or p.is_symlink():
                    continue
                if rel.endswith("/"):
                    if p.is_dir() and not any(p.iterdir()):
                        p.rmdir()
                elif p.is_file():
                    p.unlink()
            except OSError:
                continue
            self.files.discard(rel)

    # -- frames --------------------------------------------------------------------------------
    def frame_file(self, frame: int) -> Path:
        return self.frames_dir / f"{frame:04d}.h5"

    def frame_files(self, frame: int, fields: bool) -> list[Path]:
        """What committing ``frame`` writes (renders add theirs): its HDF5 file when the run
        writes fields, and its checkpoint."""
        return ([self.frame_file(frame)] if fields else []) + [self._ckpt(frame)]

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
        write_bytes(self.index, b'<?xml version="1.0"?>\n' + ET.tostring(root))

    # -- checkpoints ---------------------------------------------------------------------------
    def _ckpt(self, frame: int) -> Path:
        return self.ckpt_dir / f"{frame:04d}.npz"

    def save_checkpoint(self, frame: int, state: dict, mesh):
        """The state after ``frame`` (``Simulation.checkpoint`` of every rank) in input order,
        written by rank 0: a resume may use any number of ranks and any partition."""
        full = _to_input_order(state, mesh)
        if self.comm.rank == 0:
            self.ckpt_dir.mkdir(exist_ok=True)
            write_npz(self._ckpt(frame), full)

    def load_checkpoint(self, frame: int, mesh) -> dict:
        """This rank's part of the state after ``frame`` (local order, ghosts included); a
        missing or unreadable checkpoint is a ResumeError naming it (checked on rank 0, raised on
        every rank)."""
        path = self._ckpt(frame)
        full, err = None, None
        if self.comm.rank == 0:
            if not path.exists():
                err = (f"{self.dir}: --resume: stats.json names {frame + 1} completed frames but "
                       f"there is no checkpoint {path.relative_to(self.dir)}")
            else:
                try:
                    with np.load(path, allow_pickle=False) as z:
                        full = {k: z[k] for k in z.files}
                except Exception as e:  # noqa: BLE001 - zip, npy and OS errors of a damaged file
                    err = (f"{self.dir}: --resume: checkpoint {path} is not readable "
                           f"({type(e).__name__}: {str(e).splitlines()[0][:100] if str(e) else ''}); "
                           f"start over in a new --out, or with --force")
        err = self.comm.bcast(err, root=0)
        if err:
            raise ResumeError(err)
        return _to_local_order(self.comm.bcast(full, root=0), mesh)

    def commit(self, stats: dict, index_args, next_files=()):
        """After every rank saved its checkpoint of the frame: the index and stats.json name it,
        and the manifest names ``next_files`` (what the next frame writes) ahead of them.
        The checkpoint before stays until the next commit: a kill between the two replaces
        leaves stats.json naming the frame before."""
        self.comm.barrier()
        self.claim(*next_files)
        if self.comm.rank == 0 and index_args is not None:      # None: the scene writes no XDMF
            self.write_index(*index_args)
        self.write_stats(stats)
        done = stats["frames_completed"]
        keep = {self._ckpt(done - 1), self._ckpt(done - 2), *map(Path, next_files)}
        old = [f for f in self.files if f.startswith("checkpoint/") and f.endswith(".npz")
               and f.count("/") == 1 and self.dir / f not in keep]
        if self.comm.rank == 0:
            self._remove(old)
        else:
            self.files.difference_update(old)

    def record_end(self, status: str, reason: str, message, initial: dict):
        """Rank 0, no collective calls (the other ranks may be anywhere): stats.json as it is on
        disk (``initial`` when there is none yet) with ``status`` and the failure: its frame is
        the first not completed, its message ``message(frame)``. Best effort: on a full disk the
        record may not be written (stats.json then keeps its last complete version)."""
        if self.comm.rank != 0:
            return
        stats, _ = self._read_record()
        stats = stats or initial
        frame = int(stats["frames_completed"])
        stats["status"] = status
        stats["failure"] = {"frame": frame, "reason": reason, "message": message(frame)}
        self.files |= set(stats.get("files", []))
        try:
            self.write_stats(stats)
        except OSError:
            pass

    def listing(self) -> list[Path]:
        """The folder's top-level entries (rank 0's view, on every rank)."""
        names = sorted(self.dir.iterdir()) if self.comm.rank == 0 else None
        return self.comm.bcast(names, root=0)

    def checkpoint_files(self) -> list[str]:
        return [f for f in self.files if f == "checkpoint/" or f.startswith("checkpoint/")]

    def drop_checkpoints(self, final: dict):
        """A completed run needs none (a resume of it has nothing to do): the final stats.json
        is written naming them, they are deleted, and it is written again without them (a kill
        between leaves a complete record whose manifest still names every file)."""
        self.comm.barrier()
        ckpt = self.checkpoint_files()
        if self.comm.rank == 0:
            self._remove(ckpt)
        else:
            self.files.difference_update(ckpt)
        self.write_stats(final)


def _data_item(parent, text: str, dims, number_type: str):
    item = ET.SubElement(parent, "DataItem", Dimensions=" ".join(map(str, dims)),
                         NumberType=number_type, Precision="8", Format="HDF")
    item.text = text


def _write_h5(path: Path, arrays: dict, attrs: dict):
    import h5py

    def write(tmp):
        with h5py.File(tmp, "w") as h:
            for k, v in arrays.items():
                h.create_dataset(k, data=v)
            h.attrs.update(attrs)
    replace_atomically(path, write)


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
