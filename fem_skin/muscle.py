"""Flesh and muscle effects: fiber activation, rest-state retargeting and soft constraint springs.

* ``activation``: per-cell activation a ∈ [0, 1) shortens the rest state along the fiber,
  W = J_a Ψ(F F_a⁻¹) with F_a of ``forms/activation.py`` (active strain, muscle-and-flesh.md §2.2).
* ``retarget``: the rest state of every tet is taken from a target shape of the same topology,
  F_r = D_target D_bind⁻¹ (§3), so the target is stress-free.
* ``constraints``: zero-length springs pulling chosen vertices toward animated targets (bones,
  animation), stiffness per unit area / volume / vertex with painted weights (Ziva zAttachment
  stiffness is per unit area; §5). Vertex quadrature makes them exactly nodal
  (fenicsx-practice.md §6.3).

Activation and retargeting are rest maps: each builder appends its F to ``ctx.rest_maps`` and the
elasticity effect (built after them, see ``simulation.BUILD_ORDER``) composes them into one
J_r Ψ(F F_r⁻¹). Later maps act on the rest state left by earlier ones: activation after
retargeting contracts along the retargeted fiber F_r d / |F_r d|.
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

from fem_skin import compat, fibers
from fem_skin.compat import fpetsc
from fem_skin.effects import Context, effect, evaluate, _compile_expr
from fem_skin.scene import SceneError, Table, ListOfTables, choice, list_of, number, of_type, vector
from forms import activation as act
from forms.penalties import target_spring


# -- scene helpers -------------------------------------------------------------------------------

def _names(v):
    if isinstance(v, str):
        return [v]
    if isinstance(v, list) and v and all(isinstance(s, str) for s in v):
        return v
    raise ValueError(f"expected a group name or a list of names, got {v!r}")


def _pair(v):
    if not (isinstance(v, list) and len(v) == 2):
        raise ValueError(f"expected [t, value], got {v!r}")
    return [number()(v[0]), number()(v[1])]


def _sample(v):
    if not (isinstance(v, list) and len(v) == 6):
        raise ValueError(f"expected [x, y, z, dx, dy, dz], got {v!r}")
    return [number()(x) for x in v]


def _group_vertex_ids(mesh, name, where):
    try:
        ids = mesh.data.group_vertices(name) if mesh.comm.rank == 0 else None
    except KeyError as e:
        raise SceneError(f"{where}: {e.args[0]}") from None
    return mesh.comm.bcast(ids, root=0)


def _cell_centroids(mesh):
    return mesh.X[mesh.cell_dofs].mean(axis=1)


def curve_value(curve, t: float) -> float:
    """Piecewise-linear a(t) through [[t, a], …], held constant outside its range."""
    ts, vs = zip(*curve)
    return float(np.interp(t, ts, vs))


# -- fibers --------------------------------------------------------------------------------------

FIBERS = Table({"source": choice("laplace", "axis", "painted")},
               {"origin": _names, "insertion": _names, "axis": vector(3),
                "point_data": of_type(str), "samples": list_of(_sample),
                "smoothing": number(0, integer=True), "radius": number(0, lo_open=True)})


def _check_fibers(f, where):
    src = f["source"]
    need = {"laplace": (), "axis": ("axis",), "painted": ()}[src]
    for k in need:
        if k not in f:
            raise SceneError(f"{where}: fibers.source = {src!r} needs 'fibers.{k}'")
    if src == "painted" and ("point_data" in f) == ("samples" in f):
        raise SceneError(f"{where}: painted fibers need exactly one of 'fibers.point_data' or "
                         f"'fibers.samples'")
    if src == "axis" and np.linalg.norm(f["axis"]) == 0:
        raise SceneError(f"{where}: key 'fibers.axis' must be non-zero")


def fibers_from_config(mesh, f: dict, where: str) -> np.ndarray:
    src = f["source"]
    try:
        if src == "laplace":
            return fibers.laplace_fibers(mesh, f.get("origin", ["origin"]),
                                         f.get("insertion", ["insertion"]), f.get("smoothing", 0))
        if src == "axis":
            return fibers.axis_fibers(mesh, f["axis"])
        samples = np.asarray(f.get("samples", np.zeros((0, 6))), float).reshape(-1, 6)
        return fibers.painted_fibers(mesh, samples[:, :3], samples[:, 3:], f.get("point_data"),
                                     f.get("smoothing", 0), f.get("radius"))
    except (KeyError, ValueError) as e:
        raise SceneError(f"{where}.fibers: {e.args[0]}") from None


# -- activation ----------------------------------------------------------------------------------

ACTIVATION = Table({"fibers": FIBERS},
                   {"level": number(0, 1, hi_open=True), "curve": list_of(_pair),
                    "regions": of_type(dict), "where": of_type(str),
                    "mode": choice(*act.MODES), "contraction_limit": number(0, 1, hi_open=True)})


def _check_activation(scene, cfg, file):
    where = f"{file}: effects.activation"
    _check_fibers(cfg["fibers"], where)
    if ("level" in cfg) == ("curve" in cfg):
        raise SceneError(f"{where}: needs exactly one of 'level' (uniform) or 'curve' ([[t, a], …])")
    for t, a in cfg.get("curve", []):
        if not 0 <= a < 1:
            raise SceneError(f"{where}.curve: activation must lie in [0, 1), got {a}")
    if "curve" in cfg and any(b[0] <= a[0] for a, b in zip(cfg["curve"], cfg["curve"][1:])):
        raise SceneError(f"{where}.curve: times must increase")
    for name, v in cfg.get("regions", {}).items():
        try:
            number(0, 1)(v)
        except ValueError as e:
            raise SceneError(f"{where}.regions.{name}: {e}") from None
    if "where" in cfg:
        _compile_expr(cfg["where"], where + ".where")


def activation_pattern(mesh, cfg: dict, where: str) -> np.ndarray:
    """Spatial factor per local cell: region weights × sub-mesh selection (1 if neither given)."""
    pattern = np.ones(mesh.num_cells)
    if "regions" in cfg:
        pattern[:] = 0.0
        for name, v in cfg["regions"].items():
            if name not in mesh.names:
                raise SceneError(f"{where}.regions: the mesh has no region {name!r} "
                                 f"(regions: {sorted(mesh.names)})")
            pattern[mesh.cell_tags == mesh.names[name]] = v
    if "where" in cfg:
        c = _cell_centroids(mesh)
        sel = np.asarray(evaluate(cfg["where"], where + ".where", x=c.T), float)
        pattern *= np.clip(np.broadcast_to(sel, (mesh.num_cells,)), 0.0, 1.0)
    if mesh.comm.allreduce(float(pattern.max(initial=0.0)), op=__import__("mpi4py").MPI.MAX) == 0:
        raise SceneError(f"{where}: the activation pattern selects no cells")
    return pattern


class Activation:
    """The activation term of one problem: fiber and activation DG0 fields plus F_a."""

    def __init__(self, mesh, d_local: np.ndarray, pattern: np.ndarray, amplitude,
                 mode: str = "volume_preserving", contraction_limit: float = 0.0, prior=None):
        self.mesh, self.pattern, self.amplitude = mesh, pattern, amplitude
        self.fiber = fibers.fiber_function(mesh, d_local)
        self.d_local = d_local
        self.a = fibers.cell_field(mesh, np.zeros(mesh.num_cells), "activation")
        self._cd = compat.cell_dofs(self.a.function_space)[:, 0]
        d = self.fiber if prior is None else act.push_forward_fiber(prior, self.fiber)
        s = act.fiber_stretch(self.a, contraction_limit)
        self.rest_map = act.activation_rest_map(d, s, mode)

    def set_time(self, t: float):
        a = self.amplitude(t) * self.pattern
        if a.max(initial=0.0) >= 1.0:
            raise SceneError(f"activation reached {a.max():.3f} at t = {t}: it must stay below 1")
        self.a.x.array[self._cd] = a
        self.a.x.scatter_forward()


@effect("activation", ACTIVATION, check=_check_activation)
def build_activation(ctx: Context, cfg: dict):
    where = f"{ctx.scene.path}: effects.activation"
    mesh = ctx.mesh
    d = fibers_from_config(mesh, cfg["fibers"], where)
    pattern = activation_pattern(mesh, cfg, where)
    if "curve" in cfg:
        curve = cfg["curve"]
        amplitude = lambda t: curve_value(curve, t)     # noqa: E731
    else:
        level = cfg["level"]
        amplitude = lambda t: level                     # noqa: E731
    term = Activation(mesh, d, pattern, amplitude, cfg.get("mode", "volume_preserving"),
                      cfg.get("contraction_limit", 0.0), prior=compose_rest_maps(ctx.rest_maps))
    term.set_time(0.0)
    ctx.rest_maps.append(term.rest_map)
    ctx.before_solve.append(term.set_time)
    ctx.output_fields.extend([term.fiber, term.a])
    ctx.frame_stats.append(lambda: {"activation_max": float(mesh.comm.allreduce(
        float(term.a.x.array.max(initial=0.0)), op=__import__("mpi4py").MPI.MAX))})
    ctx.muscle = term


def compose_rest_maps(maps):
    """F_r = M_k ⋯ M_1 for maps appended in build order (later maps act on earlier rest states)."""
    total = None
    for m in maps:
        total = m if total is None else m * total
    return total


# -- retargeting ---------------------------------------------------------------------------------

RETARGET = Table({}, {"file": of_type(str), "generator": of_type(str), "params": of_type(dict),
                      "displacement": list_of(of_type(str, int, float)),
                      "amount": number(0, 1)})


def _check_retarget(scene, cfg, file):
    where = f"{file}: effects.retarget"
    n = sum(k in cfg for k in ("file", "generator", "displacement"))
    if n != 1:
        raise SceneError(f"{where}: needs exactly one of 'file', 'generator' or 'displacement'")
    if "file" in cfg and not scene.resolve(cfg["file"]).exists():
        raise SceneError(f"{where}.file: file {scene.resolve(cfg['file'])} does not exist")
    if "displacement" in cfg:
        if len(cfg["displacement"]) != 3:
            raise SceneError(f"{where}.displacement: needs three expressions of x")
        for e in cfg["displacement"]:
            if isinstance(e, str):
                _compile_expr(e, where + ".displacement")


def target_points(ctx: Context, cfg: dict, where: str) -> np.ndarray:
    """Target vertex positions in input order (every rank), checked for the same topology."""
    mesh = ctx.mesh
    data = None
    if mesh.comm.rank == 0:
        if "displacement" in cfg:
            X = mesh.data.points
            disp = [np.broadcast_to(evaluate(e, where + ".displacement", x=X.T), (len(X),))
                    for e in cfg["displacement"]]
            data = X + np.column_stack(disp)
        else:
            from fem_skin.mesh import read_meshio
            from fem_skin.meshing import GENERATORS
            if "file" in cfg:
                tgt = read_meshio(ctx.scene.resolve(cfg["file"]))
            else:
                if cfg["generator"] not in GENERATORS:
                    raise SceneError(f"{where}.generator: unknown generator {cfg['generator']!r}")
                tgt = GENERATORS[cfg["generator"]](**cfg.get("params", {}))
            if tgt.points.shape != mesh.data.points.shape or not np.array_equal(
                    np.sort(tgt.cells, axis=1), np.sort(mesh.data.cells, axis=1)):
                raise SceneError(f"{where}: target {tgt.source} does not have the topology of the "
                                 f"simulation mesh ({len(tgt.points)} vs {len(mesh.data.points)} "
                                 f"vertices, {len(tgt.cells)} vs {len(mesh.data.cells)} tets)")
            data = tgt.points
    return mesh.comm.bcast(data, root=0)


def retarget_rest_map(mesh, target_input: np.ndarray, amount: float = 1.0) -> fem.Function:
    """DG0 tensor F_r = D_target D_bind⁻¹ per cell (the P1 gradient of the target map)."""
    X = mesh.X[mesh.cell_dofs]
    T = X + amount * (target_input[mesh.dof_input][mesh.cell_dofs] - X)
    Dm = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    Dt = np.transpose(T[:, 1:] - T[:, :1], (0, 2, 1))
    Fr = Dt @ np.linalg.inv(Dm)
    det = np.linalg.det(Fr)
    if mesh.comm.allreduce(int((det <= 0).sum())):
        raise SceneError(f"{mesh.data.source}: the retargeting target inverts "
                         f"{mesh.comm.allreduce(int((det <= 0).sum()))} tets")
    W = compat.function_space(mesh.msh, "DG", 0, (3, 3))
    f = fem.Function(W, name="rest_map")
    f.x.array.reshape(-1, 9)[compat.cell_dofs(W)[:, 0]] = Fr.reshape(-1, 9)
    f.x.scatter_forward()
    return f


@effect("retarget", RETARGET, check=_check_retarget)
def build_retarget(ctx: Context, cfg: dict):
    where = f"{ctx.scene.path}: effects.retarget"
    Fr = retarget_rest_map(ctx.mesh, target_points(ctx, cfg, where), cfg.get("amount", 1.0))
    ctx.rest_maps.append(Fr)
    ctx.output_fields.append(Fr)


# -- soft constraints ------------------------------------------------------------------------------

CONSTRAINT = Table({"stiffness": number(0, lo_open=True)},
                   {"group": of_type(str), "where": of_type(str),
                    "measure": choice("area", "volume", "vertex"),
                    "weights": of_type(str), "weight_data": of_type(str),
                    "displacement": list_of(of_type(str, int, float)),
                    "rotation": Table({"axis": vector(3), "angle": of_type(str, int, float)},
                                      {"center": vector(3)})})


def _check_constraints(scene, cfg, file):
    for i, c in enumerate(cfg):
        where = f"{file}: effects.constraints[{i}]"
        if ("group" in c) == ("where" in c):
            raise SceneError(f"{where}: needs exactly one of 'group' or 'where'")
        if "weights" in c and "weight_data" in c:
            raise SceneError(f"{where}: give 'weights' (an expression) or 'weight_data', not both")
        if "displacement" in c and len(c["displacement"]) != 3:
            raise SceneError(f"{where}.displacement: needs three expressions of x and t")
        for key in ("where", "weights"):
            if key in c:
                _compile_expr(c[key], f"{where}.{key}")
        for e in c.get("displacement", []) + [c.get("rotation", {}).get("angle", 0)]:
            if isinstance(e, str):
                _compile_expr(e, where)


def lumped_boundary_areas(data, selected: np.ndarray, facets: np.ndarray | None) -> np.ndarray:
    """Per input vertex: a third of the area of each triangle (of `facets`, or of the boundary
    faces with all three vertices selected) it belongs to."""
    from fem_skin.output import boundary_triangles
    tris = facets if facets is not None else boundary_triangles(data.cells)
    if facets is None:
        tris = tris[np.all(selected[tris], axis=1)]
    p = data.points[tris]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    out = np.zeros(len(data.points))
    np.add.at(out, tris.ravel(), np.repeat(area / 3, 3))
    return out


class SoftConstraint:
    """½ Σ_v k_v |u_v − u*_v(t)|² as a vertex-quadrature form: k_v = stiffness × measure_v × w_v,
    the P1 weight field holds k_v / V_v (V_v the lumped nodal volume)."""

    def __init__(self, ctx: Context, cfg: dict, where: str, index: int):
        mesh, p = ctx.mesh, ctx.problem
        self.mesh, self.cfg, self.where = mesh, cfg, where
        Q, _, q_input, _ = fibers._scalar_p1(mesh)
        n_in = mesh.comm.bcast(len(mesh.data.points) if mesh.comm.rank == 0 else None, root=0)
        # Selection and per-vertex stiffness in input order (rank 0), then mapped to local dofs.
        k_in = None
        if "group" in cfg:
            ids = _group_vertex_ids(mesh, cfg["group"], where + ".group")
        if mesh.comm.rank == 0:
            data = mesh.data
            sel = np.zeros(n_in, bool)
            if "group" in cfg:
                sel[ids] = True
            else:
                sel[:] = np.broadcast_to(np.asarray(evaluate(cfg["where"], where + ".where",
                                                              x=data.points.T), bool), (n_in,))
            measure = cfg.get("measure", "area")
            if measure == "area":
                facets = None
                if "group" in cfg and len(data.facets):
                    tag = data.names[cfg["group"]]
                    facets = data.facets[data.facet_tags == tag]
                    facets = facets if len(facets) else None
                per = lumped_boundary_areas(data, sel, facets)
                if not np.any(per[sel] > 0):
                    raise SceneError(f"{where}: measure = 'area' but the selection holds no "
                                     f"surface triangle (use measure = 'volume' or 'vertex')")
            else:
                per = np.ones(n_in)
            w = np.ones(n_in)
            if "weight_data" in cfg:
                if cfg["weight_data"] not in data.point_data:
                    raise SceneError(f"{where}.weight_data: {data.source} has no point data "
                                     f"{cfg['weight_data']!r} (has {sorted(data.point_data)})")
                w = np.asarray(data.point_data[cfg["weight_data"]], float).reshape(n_in)
            elif "weights" in cfg:
                w = np.broadcast_to(np.asarray(evaluate(cfg["weights"], where + ".weights",
                                                        x=data.points.T), float), (n_in,))
            k_in = cfg["stiffness"] * per * w * sel
            self.measure = measure
        k_in = mesh.comm.bcast(k_in, root=0)
        if not np.any(k_in > 0):
            raise SceneError(f"{where}: selects no vertices")
        measure = cfg.get("measure", "area")
        # Lumped nodal volumes V_v (ghosts filled), so that ∫ k/V_v … dx_vertex = Σ k_v ….
        vol = fpetsc.assemble_vector(compat.form(ufl.TestFunction(Q) * p.dx_vertex))
        vol.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        vol.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with vol.localForm() as vl:
            V_v = vl.array.copy()
        self.kw = fem.Function(Q, name=f"constraint_{index}_weight")
        k_loc = k_in[q_input]
        self.kw.x.array[:] = k_loc if measure == "volume" else k_loc / V_v
        self.k_vertex = k_in if measure != "volume" else None
        # Target displacement u*(t) on the vector space, for the selected blocks.
        self.u_target = fem.Function(p.V, name=f"constraint_{index}_target")
        self.blocks = np.flatnonzero(k_in[mesh.dof_input] > 0)
        self.Xs = mesh.X[self.blocks]
        p.add_energy(f"constraint_{index}",
                     target_spring(self.kw, p.u, self.u_target) * p.dx_vertex)

    def target_positions(self, t: float) -> np.ndarray:
        c = self.cfg
        X = self.Xs
        Y = X.copy()
        if "rotation" in c:
            r = c["rotation"]
            axis = np.asarray(r["axis"], float)
            axis /= np.linalg.norm(axis)
            theta = float(evaluate(r["angle"], self.where + ".rotation.angle", t=t))
            Y = rotate(X, axis, theta, np.asarray(r.get("center", [0.0, 0.0, 0.0])))
        if "displacement" in c:
            Y = Y + np.column_stack([np.broadcast_to(evaluate(e, self.where + ".displacement",
                                                              x=X.T, t=t), (len(X),))
                                     for e in c["displacement"]])
        return Y

    def set_time(self, t: float):
        U = self.u_target.x.array.reshape(-1, 3)
        U[self.blocks] = self.target_positions(t) - self.Xs


def rotate(X: np.ndarray, axis: np.ndarray, theta: float, center: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of points about an axis through `center` (a rigid bone transform)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K
    return (X - center) @ R.T + center


@effect("constraints", ListOfTables(CONSTRAINT), check=_check_constraints)
def build_constraints(ctx: Context, cfg: list):
    for i, c in enumerate(cfg):
        term = SoftConstraint(ctx, c, f"{ctx.scene.path}: effects.constraints[{i}]", i)
        term.set_time(0.0)
        ctx.before_solve.append(term.set_time)
