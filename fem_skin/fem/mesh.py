"""Simulation meshes: a distributed dolfinx mesh plus the input-order maps every layer needs.

Meshes come from numpy arrays (tests, procedural surfaces), meshio-readable files with cell tags,
or the gmsh generators in ``meshes/``. Arrays are given on rank 0 and distributed; region tags,
painted vertex data and attachment sets are kept in input order and mapped through
``original_cell_index`` / ``input_global_indices``, which works the same on any number of ranks.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_skin.fem import compat

CELL_NAMES = {4: "tetrahedron", 3: "triangle"}
# A cell is degenerate when its volume (area) is below this fraction of its longest edge cubed
# (squared): far below any usable sliver, far above round-off of a genuine element.
DEGENERATE_RTOL = 1e-12
log = logging.getLogger(__name__)


class MeshError(ValueError):
    """A mesh that cannot be simulated: unreadable file, bad connectivity or coordinates.
    The message names the source and the first offending vertex or element."""


@dataclass
class MeshData:
    """A mesh in input order, before distribution (held on every rank; only rank 0's counts)."""
    points: np.ndarray
    cells: np.ndarray
    cell_tags: np.ndarray
    facets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    facet_tags: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    names: dict = field(default_factory=dict)       # region / group name -> tag
    point_data: dict = field(default_factory=dict)  # name -> (npoints,) or (npoints, k)
    source: str = "<arrays>"
    reoriented: int = 0                             # inverted tets of the source, flipped on reading
    cell_data: dict = field(default_factory=dict)   # name → (ncells,) or (ncells, k), input order
    vertex_groups: dict = field(default_factory=dict)   # name → input vertex ids (USD point subsets)
    polygons: object = None                         # fem_skin.trimesh.polygons.PolygonFaces of a
                                                    #   triangulated polygon mesh, for export
    usd: dict | None = None                         # the USD stage record of a USD source

    @property
    def kind(self) -> str:
        return "tet" if self.cells.shape[1] == 4 else "membrane"

    def fingerprint(self) -> str:
        """sha256 of the points (float64) and cells (int64), with their shapes, in input order.
        gmsh may mesh one shape differently on another machine or version; two runs meshed the
        same exactly when their fingerprints agree (stats.json's build record holds it)."""
        digest = hashlib.sha256()
        for a, dtype in ((self.points, "<f8"), (self.cells, "<i8")):
            a = np.ascontiguousarray(a, dtype=dtype)
            digest.update(repr(a.shape).encode())
            digest.update(a.tobytes())
        return digest.hexdigest()

    def group_vertices(self, name: str) -> np.ndarray:
        """Input vertex ids of a named vertex group, facet group or region (its cells' vertices)."""
        if name in self.vertex_groups:
            return np.asarray(self.vertex_groups[name], np.int64)
        if name not in self.names:
            raise KeyError(f"{self.source}: no group named {name!r}; groups: "
                           f"{sorted({*self.names, *self.vertex_groups})}")
        tag = self.names[name]
        sel = [self.facets[self.facet_tags == tag], self.cells[self.cell_tags == tag]]
        return np.unique(np.concatenate([s.ravel() for s in sel]).astype(np.int64))


def orient(points: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(tets with positive volume, indices of the tets that were flipped): vertices 1 and 2 are
    swapped where det[p1-p0, p2-p0, p3-p0] < 0. Triangles are returned as they are (their order
    is the surface orientation, which only the mesh's author knows)."""
    cells = cells.copy()
    if cells.shape[1] != 4 or len(cells) == 0:
        return cells, np.zeros(0, np.int64)
    d = points[cells[:, 1:]] - points[cells[:, :1]]
    neg = np.flatnonzero(np.linalg.det(d) < 0)
    cells[neg] = cells[neg][:, [0, 2, 1, 3]]
    return cells, neg


def _first(ids, limit=5) -> str:
    ids = np.asarray(ids)
    more = f" (and {len(ids) - limit} more)" if len(ids) > limit else ""
    return ", ".join(str(int(i)) for i in ids[:limit]) + more


_EDGES = {4: [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)], 3: [(0, 1), (0, 2), (1, 2)]}


def check_mesh(points: np.ndarray, cells: np.ndarray, source: str) -> None:
    """Refuse what no solve can use, naming the first vertices or elements: non-finite
    coordinates, cells that index past the points or repeat a vertex, and zero-volume (zero-area)
    cells. Inverted tets pass: readers flip them (``orient``) and say so."""
    points, cells = np.asarray(points), np.asarray(cells)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise MeshError(f"{source}: no vertices (points of shape {points.shape})")
    if cells.ndim != 2 or cells.shape[1] not in CELL_NAMES or len(cells) == 0:
        raise MeshError(f"{source}: no tetrahedra or triangles (cells of shape {cells.shape})")
    bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
    if len(bad):
        raise MeshError(f"{source}: non-finite coordinates at vertex {_first(bad)} "
                        f"(vertex {bad[0]} is at {points[bad[0]].tolist()})")
    out = np.flatnonzero((cells < 0).any(axis=1) | (cells >= len(points)).any(axis=1))
    if len(out):
        raise MeshError(f"{source}: element {_first(out)} refers to a vertex outside 0..{len(points) - 1} "
                        f"(element {out[0]}: {cells[out[0]].tolist()})")
    srt = np.sort(cells, axis=1)
    rep = np.flatnonzero((srt[:, 1:] == srt[:, :-1]).any(axis=1))
    if len(rep):
        raise MeshError(f"{source}: element {_first(rep)} repeats a vertex (element {rep[0]}: "
                        f"{cells[rep[0]].tolist()})")
    p = points[cells]
    longest = np.max([np.linalg.norm(p[:, j] - p[:, i], axis=1) for i, j in _EDGES[cells.shape[1]]], axis=0)
    if cells.shape[1] == 4:
        size = np.abs(np.linalg.det(p[:, 1:] - p[:, :1])) / 6.0
        flat, what = size <= DEGENERATE_RTOL * longest ** 3, "zero volume"
    else:
        size = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        flat, what = size <= DEGENERATE_RTOL * longest ** 2, "zero area"
    flat = np.flatnonzero(flat)
    if len(flat):
        raise MeshError(f"{source}: element {_first(flat)} has {what} (element {flat[0]}: "
                        f"vertices {cells[flat[0]].tolist()})")
    check_overlaps(points, cells, source)


# Around an interior edge of a conforming tet mesh the dihedral angles of its tets sum to 2π;
# overlapping tets make them sum to a multiple of it (4π …). Round-off is far below this.
DIHEDRAL_TOL = 1e-6


def check_overlaps(points: np.ndarray, cells: np.ndarray, source: str) -> None:
    """Refuse cells that occupy the same space, naming them: duplicated cells (the same vertices
    in any order: dolfinx aborts the process on duplicated tets, malloc's 'mismatching
    next->prev_size', and refuses duplicated triangles with a RuntimeError), and for tets a face
    shared by more than two tets, two tets on the same side of their shared face, and tets that
    wrap an interior edge more than once (dihedral angles summing past 2π), and a vertex strictly
    inside a tet it is not a vertex of (a tet poking into others). Two tets crossing edge through
    face with no vertex inside the other are not detected. Surfaces may fold and branch (a skin
    crease, three sheets on an edge), so for triangles only duplicates are refused.""" 
    srt = np.sort(cells, axis=1)
    order = np.lexsort(srt.T[::-1])
    dup = np.flatnonzero(np.all(srt[order][1:] == srt[order][:-1], axis=1))
    if len(dup):
        a, b = sorted(order[dup[0]:dup[0] + 2].tolist())
        raise MeshError(f"{source}: elements {a} and {b} are duplicates (the same vertices "
                        f"{srt[a].tolist()}; {len(dup)} duplicated element(s) in all)")
    if cells.shape[1] != 4:
        return
    boundary = _check_shared_faces(points, cells, source)
    _check_edge_winding(points, cells, boundary, source)
    _check_vertices_inside(points, cells, source)


# A vertex is inside a tet when every barycentric coordinate exceeds this (a vertex on a face of
# another tet, a hanging node, is not an overlap of volume).
INSIDE_TOL = 1e-9


def _check_vertices_inside(points, cells, source):
    from scipy.spatial import cKDTree
    p = points[cells]
    centre = p.mean(axis=1)
    reach = np.linalg.norm(p - centre[:, None], axis=2).max(axis=1)
    inv = np.linalg.inv(np.transpose(p[:, 1:] - p[:, :1], (0, 2, 1)))
    used = np.unique(cells)
    tree = cKDTree(points[used])
    # Candidate (vertex, tet) pairs: the vertex within the tet's reach of its centroid. Tets are
    # binned by reach (factors of 2), so each bin's search radius is near its own tets' sizes.
    level = np.floor(np.log2(reach / reach.min())).astype(int)
    for lv in np.unique(level):
        group = np.flatnonzero(level == lv)
        pairs = cKDTree(centre[group]).sparse_distance_matrix(
            tree, reach[group].max() * (1 + 1e-9), output_type="ndarray")
        t, v, dist = group[pairs["i"]], used[pairs["j"]], pairs["v"]
        keep = (dist <= reach[t] * (1 + 1e-9)) & ~np.any(cells[t] == v[:, None], axis=1)
        t, v = t[keep], v[keep]
        lam = np.einsum("nij,nj->ni", inv[t], points[v] - p[t, 0])
        inside = np.flatnonzero((lam.min(axis=1) > INSIDE_TOL) & (1 - lam.sum(axis=1) > INSIDE_TOL))
        if len(inside):
            k = inside[np.argmin(t[inside])]
            of = np.flatnonzero(np.any(cells == v[k], axis=1))
            raise MeshError(f"{source}: vertex {int(v[k])} of element {_first(of, 3)} lies inside "
                            f"element {int(t[k])} {cells[t[k]].tolist()}: the elements overlap")


def _tet_faces(cells: np.ndarray):
    """(sorted face vertices (4n, 3), owning cell (4n,), opposite vertex (4n,)) of every tet."""
    n = len(cells)
    faces = np.concatenate([cells[:, [1, 2, 3]], cells[:, [0, 2, 3]], cells[:, [0, 1, 3]],
                            cells[:, [0, 1, 2]]])
    return np.sort(faces, axis=1), np.tile(np.arange(n), 4), cells.T.ravel()


def _check_shared_faces(points, cells, source) -> np.ndarray:
    """Faces shared by at most two tets, from opposite sides; returns the boundary faces."""
    faces, owner, opposite = _tet_faces(cells)
    order = np.lexsort(faces.T[::-1])
    f, own, opp = faces[order], owner[order], opposite[order]
    new = np.concatenate([[True], np.any(f[1:] != f[:-1], axis=1)])
    start = np.flatnonzero(new)
    count = np.diff(np.concatenate([start, [len(f)]]))
    many = np.flatnonzero(count > 2)
    if len(many):
        k = start[many[0]]
        who = sorted(own[k:k + count[many[0]]].tolist())
        raise MeshError(f"{source}: face {f[k].tolist()} is shared by {len(who)} elements "
                        f"({_first(who)}): they overlap")
    pairs = start[count == 2]
    boundary = f[start[count == 1]]
    if not len(pairs):
        return boundary
    a, b, c = (points[f[pairs, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    side = [np.einsum("ij,ij->i", normal, points[opp[pairs + j]] - a) for j in (0, 1)]
    same = np.flatnonzero(side[0] * side[1] > 0)
    if len(same):
        k = pairs[same[0]]
        x, y = sorted((int(own[k]), int(own[k + 1])))
        raise MeshError(f"{source}: elements {x} and {y} lie on the same side of their shared face "
                        f"{f[k].tolist()}: they overlap ({len(same)} such pair(s))")
    return boundary


def _check_edge_winding(points, cells, boundary, source):
    # every tet edge with the two other vertices of its tet
    pick = [(0, 1, 2, 3), (0, 2, 1, 3), (0, 3, 1, 2), (1, 2, 0, 3), (1, 3, 0, 2), (2, 3, 0, 1)]
    quad = np.concatenate([cells[:, list(q)] for q in pick])
    tet = np.tile(np.arange(len(cells)), 6)
    ends = np.sort(quad[:, :2], axis=1)
    p0, p1 = points[quad[:, 0]], points[quad[:, 1]]
    e = p1 - p0
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    u, v = points[quad[:, 2]] - p0, points[quad[:, 3]] - p0
    u -= np.einsum("ij,ij->i", u, e)[:, None] * e
    v -= np.einsum("ij,ij->i", v, e)[:, None] * e
    angle = np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), np.einsum("ij,ij->i", u, v))
    n = int(points.shape[0])
    key = ends[:, 0].astype(np.int64) * n + ends[:, 1]
    edges, inverse = np.unique(key, return_inverse=True)
    total = np.zeros(len(edges))
    np.add.at(total, inverse, angle)
    bnd = np.concatenate([boundary[:, [0, 1]], boundary[:, [0, 2]], boundary[:, [1, 2]]])
    on_boundary = np.isin(edges, bnd[:, 0].astype(np.int64) * n + bnd[:, 1])
    wrong = np.flatnonzero(~on_boundary & (np.abs(total - 2 * np.pi) > DIHEDRAL_TOL * 2 * np.pi))
    if len(wrong):
        k = wrong[0]
        who = sorted(set(tet[inverse == k].tolist()))
        raise MeshError(f"{source}: the elements around interior edge {[int(edges[k] // n), int(edges[k] % n)]} "
                        f"({_first(who)}) turn {np.degrees(total[k]):.1f} degrees instead of 360: "
                        f"they overlap ({len(wrong)} such edge(s))")



def oriented(points: np.ndarray, cells: np.ndarray, source: str) -> tuple[np.ndarray, int]:
    """``orient`` for a reader: the flipped count, and a warning naming the first flipped tets
    (a mesh file with inverted tets is repaired, never silently)."""
    cells, flipped = orient(points, cells)
    if len(flipped):
        log.warning("%s: %d inverted tetrahedra re-oriented (elements %s)", source, len(flipped),
                    _first(flipped))
    return cells, len(flipped)


def _read_file(path: Path):
    """meshio.read, every failure a MeshError naming the file. meshio raises many kinds on a
    garbage or truncated file (ReadError, ValueError, IndexError, struct errors …), prints as it
    tries each format of an extension, and calls sys.exit when none reads: so each format is
    tried on its own, quietly, and the last reason is reported."""
    import meshio
    if not path.exists():
        raise MeshError(f"mesh file {path} does not exist")
    if path.is_dir():
        raise MeshError(f"mesh file {path} is a folder, not a mesh file")
    formats = meshio.extension_to_filetypes.get(path.suffix.lower())
    if not formats:
        raise MeshError(f"mesh file {path}: unknown mesh format {path.suffix!r} "
                        f"(meshio reads {', '.join(sorted(meshio.extension_to_filetypes))})")
    reason = ""
    for fmt in formats:
        try:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                return meshio.read(path, file_format=fmt)
        except (Exception, SystemExit) as e:  # noqa: BLE001 - any reader failure is a bad file
            text = str(e).strip().splitlines()
            reason = f"{fmt}: {text[0] if text and not isinstance(e, SystemExit) else type(e).__name__}"
    raise MeshError(f"mesh file {path}: not a readable mesh ({reason})")


def read_meshio(path: str | Path) -> MeshData:
    """A meshio-readable file: the highest-dimensional cells, their tags (gmsh:physical, or any
    integer cell data), boundary triangles with tags, and gmsh field names. The mesh is checked
    (``check_mesh``) and inverted tets are re-oriented with a warning (``MeshData.reoriented``)."""
    path = Path(path)
    mm = _read_file(path)
    kind = "tetra" if "tetra" in mm.cells_dict else "triangle"
    if kind not in mm.cells_dict or len(mm.cells_dict[kind]) == 0:
        raise MeshError(f"mesh file {path}: has neither tetra nor triangle cells")
    cells = mm.cells_dict[kind].astype(np.int64)
    same_dim = ("tetra", "hexahedron", "wedge", "pyramid") if kind == "tetra" else ("triangle", "quad", "polygon")
    others = {t: len(c) for t, c in mm.cells_dict.items() if t.startswith(same_dim) and t != kind and len(c)}
    if others:
        # not simulated, so never dropped silently: quads, or a face cut short (a truncated OBJ
        # ends in a 'polygon' of one or two vertices)
        what = ", ".join(f"{n} {t}" for t, n in sorted(others.items()))
        raise MeshError(f"mesh file {path}: holds {what} cells besides its {len(cells)} {kind} cells "
                        f"(only {kind} cells are simulated; a face cut short means a truncated file)")
    raw_points = np.asarray(mm.points, np.float64)
    if raw_points.ndim != 2 or raw_points.shape[1] not in (2, 3):
        raise MeshError(f"mesh file {path}: points of shape {raw_points.shape}, expected (n, 2) or (n, 3)")
    check_mesh(np.column_stack([raw_points, np.zeros((len(raw_points), 3 - raw_points.shape[1]))]),
               cells, f"mesh file {path}")
    tags = np.zeros(len(cells), np.int32)
    for key, data in mm.cell_data_dict.items():
        if kind in data and np.issubdtype(np.asarray(data[kind]).dtype, np.integer):
            tags = np.asarray(data[kind], np.int32)
            break
    facets = np.zeros((0, 3), np.int64)
    ftags = np.zeros(0, np.int32)
    if kind == "tetra" and "triangle" in mm.cells_dict:
        facets = mm.cells_dict["triangle"].astype(np.int64)
        ftags = np.asarray(mm.cell_data_dict.get("gmsh:physical", {}).get("triangle",
                                                                           np.zeros(len(facets))), np.int32)
    names = {name: int(tag) for name, (tag, _dim) in getattr(mm, "field_data", {}).items()}
    used = np.unique(cells)
    if kind == "triangle" and len(used) < len(raw_points):
        # gmsh files keep nodes of geometry the tets do not use; a surface file (OBJ, PLY, STL
        # …) with vertices no triangle uses is cut short or partial (a truncated OBJ reads as its
        # first faces, 3 of 128, with every vertex)
        free = np.setdiff1d(np.arange(len(raw_points)), used)
        raise MeshError(f"mesh file {path}: {len(free)} of {len(raw_points)} vertices belong to no "
                        f"triangle (the first: vertex {free[0]}); is the file truncated? "
                        f"({len(cells)} triangles read)")
    remap = -np.ones(len(raw_points), np.int64)
    remap[used] = np.arange(len(used))
    keep = np.all(remap[facets] >= 0, axis=1) if len(facets) else np.zeros(0, bool)
    points = raw_points[used]
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    cells, flipped = oriented(points, remap[cells], f"mesh file {path}")
    return MeshData(points, cells, tags, remap[facets[keep]], ftags[keep], names,
                    {k: np.asarray(v)[used] for k, v in mm.point_data.items()}, str(path), flipped)


def p1_layout(msh, V):
    """(cell dofs, input vertex of each local dof, position of each local dof) of a P1 space:
    its dofs follow the cell vertex order of the geometry dofmap."""
    cell_dofs = compat.cell_dofs(V)
    geo = compat.cell_nodes(msh)
    node_input = compat.input_node_index(msh)
    imap = V.dofmap.index_map
    n = imap.size_local + imap.num_ghosts
    dof_input = np.empty(n, np.int64)
    dof_input[cell_dofs.ravel()] = node_input[geo.ravel()]
    X = np.empty((n, 3))
    X[cell_dofs.ravel()] = msh.geometry.x[geo.ravel()]
    return cell_dofs, dof_input, X


class SimMesh:
    """The distributed dolfinx mesh of a MeshData, with its P1 displacement space."""

    def __init__(self, data: MeshData, comm: MPI.Comm = MPI.COMM_WORLD):
        self.data = data
        self.comm = comm
        self.kind = data.kind
        self.dim = 3 if self.kind == "tet" else 2
        if comm.rank == 0 and not np.all(np.isfinite(data.points)):
            raise ValueError(f"{data.source}: non-finite vertex coordinates")
        self.msh = compat.create_mesh(comm, data.cells, data.points, CELL_NAMES[data.cells.shape[1]])
        self.V = compat.function_space(self.msh, "Lagrange", 1, (3,))
        self.num_cells_owned = compat.num_cells(self.msh, ghosts=False)
        self.num_cells = compat.num_cells(self.msh)
        self.cell_input = compat.original_cell_index(self.msh)
        tags = comm.bcast(np.asarray(data.cell_tags) if comm.rank == 0 else None, root=0)
        self.cell_tags = np.asarray(tags)[self.cell_input]
        self.names = comm.bcast(dict(data.names) if comm.rank == 0 else None, root=0)
        self.cell_dofs, self.dof_input, self.X = p1_layout(self.msh, self.V)
        imap = self.V.dofmap.index_map
        self.num_dofs_owned = imap.size_local
        self.num_dofs = imap.size_local + imap.num_ghosts
        self._scalar = None

    def scalar_p1(self):
        """(Q, cell dofs, input vertex per dof, positions per dof) of the scalar P1 space."""
        if self._scalar is None:
            Q = compat.function_space(self.msh, "Lagrange", 1)
            self._scalar = (Q, *p1_layout(self.msh, Q))
        return self._scalar

    def dofs_of_input_vertices(self, input_ids: np.ndarray) -> np.ndarray:
        """Local (block) dofs whose input vertex is in `input_ids`, ghosts included."""
        return np.flatnonzero(np.isin(self.dof_input, np.asarray(input_ids))).astype(np.int32)

    def point_field(self, name: str) -> np.ndarray:
        """Painted per-vertex data from the mesh file, in local dof order."""
        pd = self.comm.bcast(self.data.point_data.get(name) if self.comm.rank == 0 else None, root=0)
        if pd is None:
            raise KeyError(f"{self.data.source}: no point data named {name!r}")
        return np.asarray(pd)[self.dof_input]

    def region_cells(self, tag: int | None) -> np.ndarray:
        if tag is None:
            return np.arange(self.num_cells, dtype=np.int32)
        return np.flatnonzero(self.cell_tags == tag).astype(np.int32)


# -- structured grids for tests and examples (no gmsh needed) ------------------------------------

def grid_box(n: tuple[int, int, int], size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)) -> MeshData:
    """A box split into 6 tets per hexahedron (Kuhn split: conforming, no orientation issues)."""
    nx, ny, nz = n
    xs = [np.linspace(o, o + s, m + 1) for o, s, m in zip(origin, size, n)]
    P = np.stack(np.meshgrid(*xs, indexing="ij"), -1).reshape(-1, 3)
    idx = np.arange(len(P)).reshape(nx + 1, ny + 1, nz + 1)
    c = np.stack([idx[i:i + nx, j:j + ny, k:k + nz].ravel()
                  for i in (0, 1) for j in (0, 1) for k in (0, 1)], 1)  # corner (i,j,k) = 4i+2j+k
    paths = [(1, 2), (2, 1), (1, 4), (4, 1), (2, 4), (4, 2)]
    tets = []
    for a, b in paths:
        tets.append(np.stack([c[:, 0], c[:, a], c[:, a + b], c[:, 7]], 1))
    tets, _ = orient(P, np.concatenate(tets))
    return MeshData(P, tets, np.ones(len(tets), np.int32), names={"body": 1}, source="grid_box")


def grid_sheet(n: tuple[int, int], size=(1.0, 1.0), origin=(0.0, 0.0)) -> MeshData:
    """A flat sheet in the z = 0 plane, triangles oriented with normal +z."""
    nx, ny = n
    xs = np.linspace(origin[0], origin[0] + size[0], nx + 1)
    ys = np.linspace(origin[1], origin[1] + size[1], ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    P = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    idx = np.arange(len(P)).reshape(nx + 1, ny + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return MeshData(P, tris, np.ones(len(tris), np.int32), names={"skin": 1}, source="grid_sheet")
