"""Tetrahedral test shapes built with gmsh (OCC kernel), cached on disk as ``.msh`` 4.1.

Each shape has one builder that draws the geometry in the current gmsh model and names its
physical groups; :func:`generate` wraps it with the cache, the MPI rule (only rank 0 runs gmsh)
and the atomic write. :func:`load` reads a cached file back into numpy arrays via meshio.

Conventions shared by every shape:

* The muscle axis is x: ``origin`` is the proximal end (small x), ``insertion`` the distal end.
* Volume groups use tags 1, 2, 3, ...; facet groups use tags 11, 12, ... . Tags never repeat
  across dimensions, so ``MeshArrays.names`` maps each name to one unambiguous tag.
* Only entities that carry elements are tagged (an untagged, element-less entity is what trips
  dolfinx's ``gmshio``; see fenicsx-practice.md section 2.7). Internal fragment faces that
  only keep the mesh conforming are left untagged, so they are not written to the file.

The geometry follows muscle-and-flesh.md section 8 (fusiform loft, fragment-conforming sheets).
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import io
import json
import math
import os
import pathlib
import sys
from dataclasses import dataclass, field

import numpy as np

# Bumped whenever a builder changes what it writes, so stale cache entries are never reused.
GENERATOR_VERSION = 2

# Tolerance for classifying OCC entities by their bounding box / centre of mass, relative to the
# shape's size. The coordinates come from exact construction, so this only absorbs round-off.
_CLASSIFY_RTOL = 1e-6
# Parameters that are not lengths, with their open ranges; every other number must be a
# positive length. gmsh aborts the whole process on h <= 0, so nothing reaches it unchecked.
_RANGES = {"cap_angle": (0.0, 90.0), "sheet_start": (0.0, 1.0)}
_COUNTS = {"n_sections": 2}
# The smallest element size relative to the shape: below it gmsh would run for hours.
_MIN_H_FRACTION = 1e-3

CELL_TAG0 = 1
FACET_TAG0 = 11


# ----------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------


@dataclass
class MeshArrays:
    """A tetrahedral mesh with its physical groups, as plain numpy arrays.

    ``tets`` are positively oriented (det[p1-p0, p2-p0, p3-p0] > 0). ``facets`` holds only the
    boundary or internal triangles that belong to a facet physical group. ``names`` maps every
    physical-group name to its tag; ``dims`` maps the same names to 3 (cell group) or 2 (facet group).
    """

    points: np.ndarray
    tets: np.ndarray
    cell_tags: np.ndarray
    facets: np.ndarray
    facet_tags: np.ndarray
    names: dict[str, int]
    dims: dict[str, int] = field(default_factory=dict)
    reoriented: int = 0  # negatively oriented tets of the file, flipped by load()

    @property
    def cell_names(self) -> dict[str, int]:
        return {n: t for n, t in self.names.items() if self.dims.get(n) == 3}

    @property
    def facet_names(self) -> dict[str, int]:
        return {n: t for n, t in self.names.items() if self.dims.get(n) == 2}

    def tet_volumes(self) -> np.ndarray:
        p = self.points[self.tets]
        return np.linalg.det(p[:, 1:] - p[:, :1]) / 6.0

    def facet_areas(self) -> np.ndarray:
        p = self.points[self.facets]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)

    def volume(self, name: str | None = None) -> float:
        vol = self.tet_volumes()
        return float(vol.sum() if name is None else vol[self.cell_tags == self.names[name]].sum())

    def area(self, name: str) -> float:
        return float(self.facet_areas()[self.facet_tags == self.names[name]].sum())


def _cells_of_type(mesh, cell_type: str):
    """Concatenate every meshio block of one type with its ``gmsh:physical`` tags."""
    conn, tags = [], []
    physical = mesh.cell_data.get("gmsh:physical")
    for i, block in enumerate(mesh.cells):
        if block.type != cell_type:
            continue
        conn.append(np.asarray(block.data, dtype=np.int64))
        tags.append(np.asarray(physical[i], dtype=np.int64))
    width = {"tetra": 4, "triangle": 3}[cell_type]
    if not conn:
        return np.zeros((0, width), np.int64), np.zeros(0, np.int64)
    return np.concatenate(conn), np.concatenate(tags)


def load(path) -> MeshArrays:
    """Read a ``.msh`` written by :func:`generate` into :class:`MeshArrays`.

    Points are compacted to those used by the elements, and any negatively oriented tet is
    flipped by ``fem_skin.fem.mesh.orient`` (the one orientation rule of every reader, which warns)
    so that every determinant is positive.
    """
    import meshio

    from fem_skin.fem.mesh import oriented

    # meshio 5.0's msh reader prints a blank line per file; keep callers' output clean.
    with contextlib.redirect_stdout(io.StringIO()):
        mesh = meshio.read(str(path))
    tets, cell_tags = _cells_of_type(mesh, "tetra")
    facets, facet_tags = _cells_of_type(mesh, "triangle")

    used = np.unique(np.concatenate([tets.ravel(), facets.ravel()]))
    remap = -np.ones(len(mesh.points), np.int64)
    remap[used] = np.arange(len(used))
    points = np.ascontiguousarray(mesh.points[used, :3], dtype=np.float64)
    tets = remap[tets]
    facets = remap[facets]

    tets, flipped = oriented(points, tets, str(path))

    names = {name: int(v[0]) for name, v in mesh.field_data.items()}
    dims = {name: int(v[1]) for name, v in mesh.field_data.items()}
    return MeshArrays(points, tets, cell_tags, facets, facet_tags, names, dims, flipped)


# ----------------------------------------------------------------------------------------------
# Cache and process control
# ----------------------------------------------------------------------------------------------


def cache_dir() -> pathlib.Path:
    """``$FEM_SKIN_CACHE`` if set, else ``~/.cache/fem_skin/meshes``."""
    root = os.environ.get("FEM_SKIN_CACHE")
    path = pathlib.Path(root) if root else pathlib.Path.home() / ".cache" / "fem_skin" / "meshes"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _normalise(value):
    # Ints and floats that are equal must hash equally: box(1, ...) and box(1.0, ...) are one mesh.
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        return repr(float(value))
    if isinstance(value, (list, tuple)):
        return [_normalise(v) for v in value]
    raise TypeError(f"mesh parameter of unsupported type {type(value).__name__}: {value!r}")


def check_params(shape: str, params: dict) -> None:
    """Refuse parameters gmsh cannot mesh (ValueError naming the parameter), before gmsh runs:
    unknown names, non-numbers, non-finite values, lengths <= 0 (h included), ranges of the
    non-length parameters, and an h so small against the shape that meshing would not end."""
    builder = _builder(shape)
    sig = inspect.signature(builder)
    unknown = sorted(set(params) - set(sig.parameters))
    if unknown:
        raise ValueError(f"{shape}: unknown parameter {unknown[0]!r} (known: {', '.join(sig.parameters)})")
    values = {k: p.default for k, p in sig.parameters.items()} | dict(params)
    for name, v in values.items():
        if v is None and name in _RANGES:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{shape}: parameter {name!r} must be a finite number, got {v!r}")
        if name in _COUNTS:
            if not isinstance(v, int) or v < _COUNTS[name]:
                raise ValueError(f"{shape}: parameter {name!r} must be an integer >= {_COUNTS[name]}, got {v!r}")
        elif name in _RANGES:
            lo, hi = _RANGES[name]
            if not lo < v < hi:
                raise ValueError(f"{shape}: parameter {name!r} must lie in ({lo}, {hi}), got {v!r}")
        elif v <= 0:
            raise ValueError(f"{shape}: parameter {name!r} must be a positive length, got {v!r}")
    size = max(v for k, v in values.items() if k not in _RANGES and k not in _COUNTS and k != "h")
    if values["h"] < _MIN_H_FRACTION * size:
        raise ValueError(f"{shape}: parameter 'h' = {values['h']!r} is below {_MIN_H_FRACTION:g} of the "
                         f"shape size {size!r} (the mesh would not finish)")


def cache_path(shape: str, **params) -> pathlib.Path:
    """The file that :func:`generate` would return for these parameters (it may not exist yet)."""
    builder = _builder(shape)
    bound = inspect.signature(builder).bind(**params)
    bound.apply_defaults()
    key = {"shape": shape, "version": GENERATOR_VERSION,
           "params": {k: _normalise(v) for k, v in sorted(bound.arguments.items())}}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return cache_dir() / f"{shape}_{digest}.msh"


def _mpi_comm():
    """COMM_WORLD when running under MPI with more than one rank, else None.

    mpi4py is consulted only if it is already imported or an MPI launcher set its environment,
    so that a serial run never pays for (or is disturbed by) MPI initialisation.
    """
    launched = any(k in os.environ for k in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"))
    if "mpi4py.MPI" not in sys.modules and not launched:
        return None
    try:
        from mpi4py import MPI
    except ImportError:
        return None
    comm = MPI.COMM_WORLD
    return comm if comm.size > 1 else None


def generate(shape: str, comm=None, **params) -> pathlib.Path:
    """Mesh ``shape`` with ``params`` (see the per-shape functions) and return the cached ``.msh``.

    A cache hit returns the existing file without touching gmsh. Under MPI only rank 0 of
    ``comm`` (default: COMM_WORLD when launched with several ranks) runs gmsh; the other ranks
    wait at a barrier and get the same path (or the same error). A one-rank solve inside a
    parallel study passes ``MPI.COMM_SELF`` so it never waits for the other ranks.
    """
    check_params(shape, params)
    path = cache_path(shape, **params)
    comm = _mpi_comm() if comm is None else (comm if comm.size > 1 else None)
    if comm is None:
        if not path.exists():
            _write_mesh(shape, params, path)
        return path

    error = None
    if comm.rank == 0 and not path.exists():
        try:
            _write_mesh(shape, params, path)
        except Exception as exc:  # re-raised on every rank below, so no rank hangs
            error = f"{type(exc).__name__}: {exc}"
    error = comm.bcast(error, root=0)
    comm.barrier()
    if error is not None:
        raise RuntimeError(f"gmsh failed on rank 0 for shape {shape!r}: {error}")
    return path


def _write_mesh(shape: str, params: dict, path: pathlib.Path) -> None:
    import gmsh

    builder = _builder(shape)
    # gmsh picks the format from the extension, so the temporary name must end in .msh.
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.msh")
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)  # deterministic output
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)  # Delaunay
        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.option.setNumber("Mesh.SaveAll", 0)  # only elements in physical groups
        gmsh.model.add(shape)
        builder(**params)
        gmsh.model.mesh.generate(3)
        gmsh.write(str(tmp))
        os.replace(tmp, path)
    finally:
        gmsh.finalize()
        if tmp.exists():
            tmp.unlink()


# ----------------------------------------------------------------------------------------------
# gmsh helpers
# ----------------------------------------------------------------------------------------------


def _set_size(h: float, h_min: float | None = None) -> None:
    import gmsh

    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.option.setNumber("Mesh.MeshSizeMin", h_min if h_min is not None else 0.0)


def _surfaces_where(predicate, scale: float) -> list[int]:
    """Tags of the model's surfaces whose bounding box satisfies ``predicate(lo, hi, tol)``."""
    import gmsh

    tol = _classify_tol(scale)
    out = []
    for _, tag in gmsh.model.getEntities(2):
        box = gmsh.model.getBoundingBox(2, tag)
        if predicate(np.array(box[:3]), np.array(box[3:]), tol):
            out.append(tag)
    return out


def _classify_tol(scale: float) -> float:
    # OCC pads every bounding box by an absolute 1e-7, so the tolerance must exceed that too.
    return _CLASSIFY_RTOL * scale + 2e-7


def _add_groups(groups: list[tuple[int, list[int], str]]) -> None:
    """Add physical groups ``(dim, entity tags, name)``; cell tags from 1, facet tags from 11."""
    import gmsh

    next_tag = {3: CELL_TAG0, 2: FACET_TAG0}
    for dim, entities, name in groups:
        if not entities:
            raise RuntimeError(f"physical group {name!r} would be empty")
        tag = gmsh.model.addPhysicalGroup(dim, sorted(entities), next_tag[dim])
        gmsh.model.setPhysicalName(dim, tag, name)
        next_tag[dim] += 1


def _bounding_surfaces(volumes: list[int]) -> set[int]:
    import gmsh

    return {t for _, t in gmsh.model.getBoundary([(3, v) for v in volumes], oriented=False)}


def _at(value: float, axis: int):
    """Predicate: the surface lies in the plane ``coordinate[axis] == value``."""
    return lambda lo, hi, tol: abs(lo[axis] - value) < tol and abs(hi[axis] - value) < tol


# ----------------------------------------------------------------------------------------------
# Builders: draw the geometry in the current gmsh model and name its groups
# ----------------------------------------------------------------------------------------------


def _build_box(lx: float = 1.0, ly: float = 1.0, lz: float = 1.0, h: float = 0.25) -> None:
    import gmsh

    occ = gmsh.model.occ
    vol = occ.addBox(0, 0, 0, lx, ly, lz)
    occ.synchronize()
    scale = max(lx, ly, lz)
    groups = [(3, [vol], "body")]
    for axis, (name, length) in enumerate(zip("xyz", (lx, ly, lz))):
        groups.append((2, _surfaces_where(_at(0.0, axis), scale), f"{name}0"))
        groups.append((2, _surfaces_where(_at(length, axis), scale), f"{name}1"))
    _add_groups(groups)
    _set_size(h)


def _build_cylinder(length: float = 1.0, radius: float = 0.2, h: float = 0.1) -> None:
    import gmsh

    occ = gmsh.model.occ
    vol = occ.addCylinder(0, 0, 0, length, 0, 0, radius)
    occ.synchronize()
    scale = max(length, radius)
    origin = _surfaces_where(_at(0.0, 0), scale)
    insertion = _surfaces_where(_at(length, 0), scale)
    side = sorted(_bounding_surfaces([vol]) - set(origin) - set(insertion))
    _add_groups([(3, [vol], "muscle"), (2, origin, "origin"), (2, insertion, "insertion"),
                 (2, side, "side")])
    _set_size(h)


def _build_sphere(radius: float = 1.0, h: float = 0.25, cap_angle: float | None = None) -> None:
    import gmsh

    occ = gmsh.model.occ
    ball = occ.addSphere(0, 0, 0, radius)
    # OCC puts the sphere's degenerate pole edges on its z axis; turning the poles onto y keeps
    # them away from the x-axis caps, so each cap is a plain trimmed patch of the sphere.
    occ.rotate([(3, ball)], 0, 0, 0, 1, 0, 0, math.pi / 2)
    cap_x = None
    if cap_angle is not None:
        if not 0.0 < cap_angle < 90.0:
            raise ValueError("cap_angle is the cap's half-angle in degrees, in (0, 90)")
        cap_x = radius * math.cos(math.radians(cap_angle))
        # Oversize disks (normal x after the rotation about y) cut the ball at x = +-cap_x; the
        # pieces of the disks outside the ball are removed after the fragment.
        disks = []
        for x in (-cap_x, cap_x):
            d = occ.addDisk(0, 0, 0, 2 * radius, 2 * radius)
            occ.rotate([(2, d)], 0, 0, 0, 0, 1, 0, math.pi / 2)
            occ.translate([(2, d)], x, 0, 0)
            disks.append((2, d))
        out, _ = occ.fragment([(3, ball)], disks)
        occ.synchronize()
        volumes = [t for d, t in out if d == 3]
        inner = _bounding_surfaces(volumes)
        stray = [(2, t) for _, t in gmsh.model.getEntities(2) if t not in inner]
        occ.remove(stray, recursive=True)
    occ.synchronize()
    volumes = [t for _, t in gmsh.model.getEntities(3)]

    # Classify by centre of mass, not bounding box: OCC boxes of curved patches are loose. A cap
    # piece lies in |x| >= cap_x, a band piece in |x| <= cap_x, so their centres fall strictly on
    # either side of the cutting plane (the seam may split either into several pieces).
    boundary = {t for _, t in gmsh.model.getBoundary([(3, v) for v in volumes], oriented=False,
                                                      combined=True)}
    outer, origin, insertion = [], [], []
    for tag in sorted(boundary):
        cx = gmsh.model.occ.getCenterOfMass(2, tag)[0]
        if cap_x is not None and cx < -cap_x:
            origin.append(tag)
        elif cap_x is not None and cx > cap_x:
            insertion.append(tag)
        else:
            outer.append(tag)
    groups = [(3, volumes, "body"), (2, outer, "surface")]
    if cap_x is not None:
        groups += [(2, origin, "origin"), (2, insertion, "insertion")]
    _add_groups(groups)
    _set_size(h)


def bicep_profile(x, length: float, belly_radius: float, tendon_radius: float,
                  tendon_length: float):
    """Radius of the :func:`bicep` spindle at axial position ``x`` (numpy-friendly).

    r = r_t on the tendons and r_t + (r_b - r_t) sin^2(pi s) on the belly, s in [0, 1] the
    normalised belly position: the slope vanishes at the junctions, so the spindle is C1.
    """
    x = np.asarray(x, dtype=float)
    s = np.clip((x - tendon_length) / (length - 2 * tendon_length), 0.0, 1.0)
    return tendon_radius + (belly_radius - tendon_radius) * np.sin(np.pi * s) ** 2


def _build_bicep(length: float = 1.0, belly_radius: float = 0.15, tendon_radius: float = 0.04,
                 tendon_length: float = 0.15, h: float = 0.05, n_sections: int = 17) -> None:
    import gmsh

    if not 0 < tendon_radius < belly_radius:
        raise ValueError("need 0 < tendon_radius < belly_radius")
    if not 0 < 2 * tendon_length < length:
        raise ValueError("need 0 < 2 * tendon_length < length")
    occ = gmsh.model.occ
    # Built along z (OCC circles lie in the xy plane) and turned onto x at the end.
    belly_len = length - 2 * tendon_length
    z = tendon_length + belly_len * np.linspace(0.0, 1.0, n_sections)
    r = bicep_profile(z, length, belly_radius, tendon_radius, tendon_length)
    wires = []
    for zi, ri in zip(z, r):
        circle = occ.addCircle(0, 0, float(zi), float(ri))
        wires.append(occ.addCurveLoop([circle]))
    belly = occ.addThruSections(wires, makeSolid=True, makeRuled=False)
    t0 = occ.addCylinder(0, 0, 0, 0, 0, tendon_length, tendon_radius)
    t1 = occ.addCylinder(0, 0, length - tendon_length, 0, 0, tendon_length, tendon_radius)
    # Fragment glues the three solids along their shared junction disks: conforming interfaces.
    occ.fragment([(3, t0)], belly + [(3, t1)])
    occ.rotate(gmsh.model.occ.getEntities(3), 0, 0, 0, 0, 1, 0, math.pi / 2)
    occ.synchronize()

    regions = {}
    for _, tag in gmsh.model.getEntities(3):
        cx = gmsh.model.occ.getCenterOfMass(3, tag)[0]
        name = ("tendon_origin" if cx < tendon_length else
                "tendon_insertion" if cx > length - tendon_length else "belly")
        regions.setdefault(name, []).append(tag)
    scale = length
    origin = _surfaces_where(_at(0.0, 0), scale)
    insertion = _surfaces_where(_at(length, 0), scale)
    all_volumes = [t for _, t in gmsh.model.getEntities(3)]
    outer = {t for _, t in gmsh.model.getBoundary([(3, v) for v in all_volumes], oriented=False,
                                                   combined=True)}
    side = sorted(outer - set(origin) - set(insertion))
    _add_groups([(3, regions.get("tendon_origin", []), "tendon_origin"),
                 (3, regions.get("belly", []), "belly"),
                 (3, regions.get("tendon_insertion", []), "tendon_insertion"),
                 (2, origin, "origin"), (2, insertion, "insertion"), (2, side, "side")])
    # h is the element size of the belly; where the spindle is thin (the tendons and the
    # tapering belly ends) the size follows the local radius, 0.75 r, so every circumference is
    # resolved even when h is coarse. The lofted belly has no points of its own (only the
    # junction circles carry vertices), so point sizes alone would give the whole belly the
    # tendon's size whatever h is: the size is a function of x instead.
    _set_size(h)
    for option in ("Mesh.MeshSizeFromPoints", "Mesh.MeshSizeFromCurvature",
                   "Mesh.MeshSizeExtendFromBoundary"):
        gmsh.option.setNumber(option, 0)

    def size(dim, tag, x, y, zc, lc=None):    # gmsh >= 4.13 (Debian 13) also passes lc
        radius = float(bicep_profile(x, length, belly_radius, tendon_radius, tendon_length))
        return min(h, 0.75 * radius)

    gmsh.model.mesh.setSizeCallback(size)


def _build_bipennate(length: float = 1.0, width: float = 0.4, height: float = 0.2,
                     h: float = 0.05, sheet_start: float = 0.5) -> None:
    import gmsh

    if not 0.0 < sheet_start < 1.0:
        raise ValueError("sheet_start is a fraction of the length, in (0, 1)")
    occ = gmsh.model.occ
    # Block [0, L] x [-W/2, W/2] x [0, H]; mid-plane y = 0 holds the internal tendon sheet.
    block = occ.addBox(0, -width / 2, 0, length, width, height)
    xs = sheet_start * length
    # Two oversize cutting planes, trimmed to the block by the fragment: the mid-plane y = 0
    # (sheet + septum) and the plane x = xs, which splits the mid-plane into septum and sheet and
    # the outer side faces into origin and the rest. addRectangle lies in the xy plane; a
    # rotation about x by pi/2 takes it to y = 0, one about y by -pi/2 to x = const.
    mid = occ.addRectangle(-length, -height, 0, 3 * length, 3 * height)
    occ.rotate([(2, mid)], 0, 0, 0, 1, 0, 0, math.pi / 2)
    cut = occ.addRectangle(xs - height, -width, 0, 3 * height, 2 * width)
    occ.rotate([(2, cut)], xs, 0, 0, 0, 1, 0, -math.pi / 2)
    pieces = [(2, mid)]
    out, _ = occ.fragment([(3, block)], pieces + [(2, cut)])
    occ.synchronize()
    volumes = [t for d, t in out if d == 3]
    inside = _bounding_surfaces(volumes)
    # Drop the pieces of the cutting planes outside the block; the internal x = xs faces stay as
    # untagged conforming interfaces.
    stray = [(2, t) for _, t in gmsh.model.getEntities(2) if t not in inside]
    if stray:
        occ.remove(stray, recursive=True)
        occ.synchronize()

    neg, pos = [], []
    for tag in volumes:
        (neg if gmsh.model.occ.getCenterOfMass(3, tag)[1] < 0 else pos).append(tag)

    scale = max(length, width, height)
    tol = _classify_tol(scale)
    sheet, septum, origin, insertion, surface = [], [], [], [], []
    outer = {t for _, t in gmsh.model.getBoundary([(3, v) for v in volumes], oriented=False,
                                                   combined=True)}
    for _, tag in gmsh.model.getEntities(2):
        b = gmsh.model.getBoundingBox(2, tag)
        lo, hi = np.array(b[:3]), np.array(b[3:])
        if tag not in outer:
            if abs(lo[1]) < tol and abs(hi[1]) < tol:
                (sheet if lo[0] > xs - tol else septum).append(tag)
            continue  # other internal faces (x = xs) carry no group
        on_side = abs(abs(lo[1]) - width / 2) < tol and abs(hi[1] - lo[1]) < tol
        if on_side and hi[0] < xs + tol:
            origin.append(tag)
        elif abs(lo[0] - length) < tol and abs(hi[0] - length) < tol:
            insertion.append(tag)
        else:
            surface.append(tag)
    _add_groups([(3, neg, "half_neg"), (3, pos, "half_pos"),
                 (2, sheet, "sheet"), (2, origin, "origin"), (2, insertion, "insertion"),
                 (2, septum, "septum"), (2, surface, "surface")])
    _set_size(h)


# shape name → builder (its parameters and defaults are the shape's): the one list of gmsh shapes.
BUILDERS = {
    "box": _build_box,
    "cylinder": _build_cylinder,
    "sphere": _build_sphere,
    "bicep": _build_bicep,
    "bipennate": _build_bipennate,
}



def _builder(shape: str):
    try:
        return BUILDERS[shape]
    except KeyError:
        raise ValueError(f"unknown shape {shape!r}; known: {', '.join(BUILDERS)}") from None


# ----------------------------------------------------------------------------------------------
# Public per-shape generators
# ----------------------------------------------------------------------------------------------


def _generator(shape: str, doc: str):
    """The public generator of ``shape``: its builder's parameters and defaults (written once, on
    the builder), meshed and cached by :func:`generate`."""
    signature = inspect.signature(BUILDERS[shape])

    def generator(*args, **kwargs) -> pathlib.Path:
        return generate(shape, **signature.bind(*args, **kwargs).arguments)

    generator.__name__ = generator.__qualname__ = shape
    generator.__signature__ = signature.replace(return_annotation=pathlib.Path)
    generator.__doc__ = doc
    return generator


box = _generator("box", """Box [0, lx] x [0, ly] x [0, lz]: the exact-linear domain for machine-precision checks.

    Groups: volume ``body`` (1); facets ``x0`` (11), ``x1`` (12), ``y0`` (13), ``y1`` (14),
    ``z0`` (15), ``z1`` (16), the faces at the low/high end of each axis.
    """)

cylinder = _generator("cylinder", """Cylinder along x from 0 to ``length``: the simplest parallel-fibred muscle.

    Groups: volume ``muscle`` (1); facets ``origin`` (11, the x = 0 cap), ``insertion``
    (12, the x = length cap), ``side`` (13, the lateral surface).
    """)

sphere = _generator("sphere", """Ball of ``radius`` at the origin, for contraction tests on a shape without ends.

    Groups: volume ``body`` (1); facet ``surface`` (11). With ``cap_angle`` (half-angle in
    degrees) the ball is cut by the planes x = -+radius*cos(cap_angle) and the two polar caps
    become facets ``origin`` (12, x < 0) and ``insertion`` (13, x > 0); ``surface`` is then the
    band between them. Each cap has area 2 pi radius^2 (1 - cos(cap_angle)).
    """)

bicep = _generator("bicep", """Fusiform muscle along x: a smooth spindle belly between two thin cylindrical tendons.

    The belly is lofted through ``n_sections`` circles of radius :func:`bicep_profile`; the
    tendons occupy [0, tendon_length] and [length - tendon_length, length]. The three parts
    share conforming junction disks. Element size min(h, 0.75 r(x)), r the local radius: h on
    the belly, finer where the spindle is thin (the tendons: 0.75 tendon_radius).

    Groups: volumes ``tendon_origin`` (1), ``belly`` (2), ``tendon_insertion`` (3); facets
    ``origin`` (11, the x = 0 end cap), ``insertion`` (12, the x = length end cap), ``side``
    (13, the rest of the outer surface).
    """)

bipennate = _generator("bipennate", """Bipennate block [0, L] x [-W/2, W/2] x [0, H] with a central tendon sheet in y = 0.

    The whole mid-plane is a fragment-conforming internal surface splitting the block into two
    halves. Its distal part x >= sheet_start*L is the tendon ``sheet``; the outer aponeuroses
    ``origin`` are the proximal parts x <= sheet_start*L of both side faces y = +-W/2. A Laplace
    field with u = 1 on ``sheet`` and u = 0 on ``origin`` then runs obliquely from the sheet to
    the sides, mirrored in the two halves: the bipennate chevron (muscle-and-flesh.md 1.4).

    Groups: volumes ``half_neg`` (1, y < 0), ``half_pos`` (2, y > 0); facets ``sheet`` (11,
    area (1 - sheet_start) L H), ``origin`` (12, area 2 sheet_start L H), ``insertion`` (13, the
    x = L end face where the central tendon leaves), ``septum`` (14, the proximal mid-plane,
    internal, no attachment), ``surface`` (15, the remaining outer faces). ``sheet`` and
    ``septum`` together cover the mid-plane, area L H.
    """)
