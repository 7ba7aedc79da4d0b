"""``constraints``: soft zero-length springs pulling chosen vertices toward animated targets
(bones, animation), ½ Σ_v k_v |u_v − u*_v(t)|².

Stiffness is per unit area (Ziva zAttachment convention), per unit volume, or per vertex, times
painted weights (muscle-and-flesh.md §5). A vertex-quadrature form makes the springs exactly
nodal (fenicsx-practice.md §6.3): the P1 weight field holds k_v / V_v, V_v the lumped nodal volume.
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.compat import fpetsc
from fem_skin.config import fields
from fem_skin.effects.base import Effect
from fem_skin.trimesh.topology import boundary_triangles
from fem_skin.config.schema import (ListOfTables, SceneError, Table, choice, coefficient, list_of,
                                    of_type, vector)
from forms.penalties import target_spring
from fem_skin.trimesh.geometry import rotation_matrix

CONSTRAINT = Table({"stiffness": coefficient()},
                   {"group": of_type(str), "where": of_type(str),
                    "measure": choice("area", "volume", "vertex"),
                    "weights": of_type(str), "weight_data": of_type(str),
                    "displacement": list_of(of_type(str, int, float)),
                    "rotation": Table({"axis": vector(3), "angle": of_type(str, int, float)},
                                      {"center": vector(3)})})


def lumped_boundary_areas(data, selected: np.ndarray, facets: np.ndarray | None) -> np.ndarray:
    """Per input vertex: a third of the area of each triangle (of `facets`, or of the boundary
    faces with all three vertices selected) it belongs to."""
    tris = facets if facets is not None else boundary_triangles(data.cells)
    if facets is None:
        tris = tris[np.all(selected[tris], axis=1)]
    p = data.points[tris]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    out = np.zeros(len(data.points))
    np.add.at(out, tris.ravel(), np.repeat(area / 3, 3))
    return out


class SoftConstraint:
    """One constraint entry: its weight field, target displacement and selected blocks."""

    def __init__(self, ctx, cfg: dict, where: str, index: int):
        mesh, p = ctx.mesh, ctx.problem
        self.mesh, self.cfg, self.where = mesh, cfg, where
        Q, _, q_input, _ = mesh.scalar_p1()
        measure = cfg.get("measure", "area")
        ids = fields.group_vertices(mesh, cfg["group"], where + ".group") if "group" in cfg else None
        k_in = None
        if mesh.comm.rank == 0:
            try:
                k_in = self._stiffness_input_order(ids, measure)
            except SceneError as e:             # raised on every rank below: none waits
                k_in = str(e)
        k_in = mesh.comm.bcast(k_in, root=0)
        if isinstance(k_in, str):
            raise SceneError(k_in)
        if not np.any(k_in > 0):
            raise SceneError(f"{where}: selects no vertices")
        # Lumped nodal volumes V_v (ghosts filled), so that ∫ k/V_v … dx_vertex = Σ k_v ….
        vol = fpetsc.assemble_vector(compat.form(ufl.TestFunction(Q) * p.dx_vertex))
        vol.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        vol.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with vol.localForm() as vl:
            V_v = vl.array.copy()
        self.kw = fem.Function(Q, name=f"constraint_{index}_weight")
        k_loc = k_in[q_input]
        self.kw.x.array[:] = k_loc if measure == "volume" else k_loc / V_v
        self.u_target = fem.Function(p.V, name=f"constraint_{index}_target")
        self.blocks = np.flatnonzero(k_in[mesh.dof_input] > 0)
        self.Xs = mesh.X[self.blocks]
        p.add_energy(f"constraint_{index}", target_spring(self.kw, p.u, self.u_target) * p.dx_vertex)

    def _stiffness_input_order(self, ids, measure):
        """k_v per input vertex (rank 0), or an error message string to raise on every rank."""
        cfg, where, data = self.cfg, self.where, self.mesh.data
        n_in = len(data.points)
        sel = np.zeros(n_in, bool)
        if ids is not None:
            sel[ids] = True
        else:
            sel[:] = fields.at_points(cfg["where"], where + ".where", data.points, dtype=bool)
        if measure == "area":
            facets = None
            if "group" in cfg and len(data.facets) and cfg["group"] in data.names:   # not a vertex group
                facets = data.facets[data.facet_tags == data.names[cfg["group"]]]
                facets = facets if len(facets) else None
            per = lumped_boundary_areas(data, sel, facets)
            if not np.any(per[sel] > 0):
                return (f"{where}: measure = 'area' but the selection holds no surface triangle "
                        f"(use measure = 'volume' or 'vertex')")
        else:
            per = np.ones(n_in)
        w = np.ones(n_in)
        if "weight_data" in cfg:
            if cfg["weight_data"] not in data.point_data:
                return (f"{where}.weight_data: {data.source} has no point data "
                        f"{cfg['weight_data']!r} (has {sorted(data.point_data)})")
            w = np.asarray(data.point_data[cfg["weight_data"]], float).reshape(n_in)
        elif "weights" in cfg:
            w = fields.at_points(cfg["weights"], where + ".weights", data.points)
        bad = np.flatnonzero(~np.isfinite(w) | (w < 0))
        if len(bad):
            return f"{where}: weights must be finite and >= 0, vertex {int(bad[0])} has {w[bad[0]]!r}"
        return cfg["stiffness"] * per * w * sel

    def target_positions(self, t: float) -> np.ndarray:
        c, X = self.cfg, self.Xs
        Y = X
        if "rotation" in c:
            r = c["rotation"]
            theta = fields.of_time(r["angle"], self.where + ".rotation.angle", t)
            center = np.asarray(r.get("center", [0.0, 0.0, 0.0]))
            Y = (X - center) @ rotation_matrix(r["axis"], theta).T + center
        if "displacement" in c:
            Y = Y + np.column_stack([fields.at_points(e, self.where + ".displacement", X, t=t)
                                     for e in c["displacement"]])
        return Y

    def set_time(self, t: float):
        U = self.u_target.x.array.reshape(-1, 3)
        U[self.blocks] = fields.on_every_rank(self.mesh.comm, self.target_positions, t) - self.Xs


class Constraints(Effect):
    """Handles: ``terms`` — one SoftConstraint per entry (weights ``kw``, target ``u_target``)."""
    NAME = "constraints"
    SCHEMA = ListOfTables(CONSTRAINT, min_items=1)
    ORDER = 60

    @classmethod
    def check(cls, scene, cfg, file):
        for i, c in enumerate(cfg):
            where = f"{file}: effects.constraints[{i}]"
            if ("group" in c) == ("where" in c):
                raise SceneError(f"{where}: needs exactly one of 'group' or 'where'")
            if "weights" in c and "weight_data" in c:
                raise SceneError(f"{where}: give 'weights' (an expression) or 'weight_data', not both")
            if "displacement" in c and len(c["displacement"]) != 3:
                raise SceneError(f"{where}.displacement: needs three expressions of x and t")
            if "rotation" in c and np.linalg.norm(c["rotation"]["axis"]) == 0:
                raise SceneError(f"{where}.rotation.axis: must be non-zero")
            for key in ("where", "weights"):
                if key in c:
                    fields.check(c[key], f"{where}.{key}", fields.OF_X)
            for e in c.get("displacement", []):
                fields.check(e, f"{where}.displacement", fields.OF_X_T)
            if "rotation" in c:
                fields.check_of_time(c["rotation"]["angle"], f"{where}.rotation.angle", scene.time)

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        self.terms = [SoftConstraint(ctx, c, f"{ctx.scene.path}: effects.constraints[{i}]", i)
                      for i, c in enumerate(cfg)]
        self.before_solve(0.0)

    def before_solve(self, t):
        for term in self.terms:
            term.set_time(t)


EFFECT = Constraints
