"""``retarget``: the rest state of every tet is taken from a target shape of the same topology,
F_r = D_target D_bind⁻¹ (muscle-and-flesh.md §3), so the target is stress-free."""
from __future__ import annotations

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from fem_skin.fem import compat
from fem_skin.config import fields
from fem_skin.effects.base import Effect
from fem_skin.config.schema import SceneError, Table, list_of, number, of_type


def target_points(ctx, cfg: dict, where: str) -> np.ndarray:
    """Target vertex positions in input order (every rank), checked for the same topology."""
    from fem_skin.io.meshing import generate
    from fem_skin.fem.mesh import MeshError, read_meshio
    mesh = ctx.mesh

    def on_root():
        X = mesh.data.points
        if "displacement" in cfg:
            return X + np.column_stack([fields.at_points(e, where + ".displacement", X)
                                        for e in cfg["displacement"]])
        try:
            tgt = (read_meshio(ctx.scene.resolve(cfg["file"])) if "file" in cfg
                   else generate(cfg["generator"], cfg.get("params", {}), where + ".generator",
                                 MPI.COMM_SELF))          # rank 0 alone: gmsh waits for no rank
        except MeshError as e:
            raise SceneError(f"{where}.file: {e}") from None
        if tgt.points.shape != X.shape or not np.array_equal(np.sort(tgt.cells, axis=1),
                                                             np.sort(mesh.data.cells, axis=1)):
            raise SceneError(f"{where}: target {tgt.source} does not have the topology of the "
                             f"simulation mesh ({len(tgt.points)} vs {len(X)} vertices, "
                             f"{len(tgt.cells)} vs {len(mesh.data.cells)} tets)")
        return tgt.points
    # rank 0 reads; its refusal is raised on every rank (none waits in the broadcast)
    data = fields.on_every_rank(mesh.comm, on_root if mesh.comm.rank == 0 else lambda: None)
    return mesh.comm.bcast(data, root=0)


def retarget_rest_map(mesh, target_input: np.ndarray, amount: float = 1.0) -> fem.Function:
    """DG0 tensor F_r = D_target D_bind⁻¹ per cell (the P1 gradient of the target map)."""
    X = mesh.X[mesh.cell_dofs]
    T = X + amount * (target_input[mesh.dof_input][mesh.cell_dofs] - X)
    Dm = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    Dt = np.transpose(T[:, 1:] - T[:, :1], (0, 2, 1))
    Fr = Dt @ np.linalg.inv(Dm)
    inverted = mesh.comm.allreduce(int((np.linalg.det(Fr) <= 0).sum()))
    if inverted:
        raise SceneError(f"{mesh.data.source}: the retargeting target inverts {inverted} tets")
    W = compat.function_space(mesh.msh, "DG", 0, (3, 3))
    f = fem.Function(W, name="rest_map")
    f.x.array.reshape(-1, 9)[compat.cell_dofs(W)[:, 0]] = Fr.reshape(-1, 9)
    f.x.scatter_forward()
    return f


class Retarget(Effect):
    """Handles: ``rest_map`` (DG0 F_r)."""
    NAME = "retarget"
    SCHEMA = Table({}, {"file": of_type(str), "generator": of_type(str), "params": of_type(dict),
                        "displacement": list_of(of_type(str, int, float)), "amount": number(0, 1)})
    ORDER = 10

    @classmethod
    def check(cls, scene, cfg, file):
        where = f"{file}: effects.retarget"
        if sum(k in cfg for k in ("file", "generator", "displacement")) != 1:
            raise SceneError(f"{where}: needs exactly one of 'file', 'generator' or 'displacement'")
        if "file" in cfg and not scene.resolve(cfg["file"]).exists():
            raise SceneError(f"{where}.file: file {scene.resolve(cfg['file'])} does not exist")
        if "displacement" in cfg:
            if len(cfg["displacement"]) != 3:
                raise SceneError(f"{where}.displacement: needs three expressions of x")
            for e in cfg["displacement"]:
                fields.check(e, where + ".displacement", fields.OF_X)

    def __init__(self, ctx, cfg):
        super().__init__(ctx, cfg)
        where = f"{ctx.scene.path}: effects.retarget"
        self.rest_map = retarget_rest_map(ctx.mesh, target_points(ctx, cfg, where), cfg.get("amount", 1.0))
        ctx.rest_maps.append(self.rest_map)

    def output_fields(self):
        return [self.rest_map]


EFFECT = Retarget
