"""Painted spring stiffness: a number, an expression of x, point data of the mesh file, or a
.npy file with one value per skin input vertex."""
from __future__ import annotations

import numpy as np

from fem_skin.config import fields
from fem_skin.config.schema import SceneError

KINDS = ("expr", "point_data", "file")


def check_spec(spec, scene, file: str, key: str) -> None:
    if not isinstance(spec, str):
        return
    kind, _, arg = spec.partition(":")
    where = f"{file}: key '{key}'"
    if kind not in KINDS or not arg:
        raise SceneError(f"{where}: {spec!r} must be a number, 'expr:<expression of x>', "
                         f"'point_data:NAME' or 'file:map.npy'")
    if kind == "expr":
        fields.check(arg, where, fields.OF_X)
    if kind == "file" and not scene.resolve(arg).exists():
        raise SceneError(f"{where}: map file {scene.resolve(arg)} does not exist")


def stiffness_map(spec, mesh, scene, key: str) -> np.ndarray:
    """Per local dof stiffness (non-negative, finite)."""
    where = f"{scene.path}: key '{key}'"
    n = mesh.num_dofs
    if not isinstance(spec, str):
        vals = np.full(n, float(spec))
    else:
        kind, _, arg = spec.partition(":")
        if kind == "expr":
            vals = fields.at_points(arg, where, mesh.X)
        elif kind == "point_data":
            try:
                vals = np.asarray(mesh.point_field(arg), float)
            except KeyError as e:
                raise SceneError(f"{where}: {e.args[0]}") from None
        else:
            vals = _from_file(scene.resolve(arg), mesh, where)
    bad = np.flatnonzero(~np.isfinite(vals) | (vals < 0))
    if len(bad):
        k = bad[np.argmin(mesh.dof_input[bad])]          # report the lowest input vertex
        raise SceneError(f"{where}: stiffness must be finite and >= 0, vertex {int(mesh.dof_input[k])} "
                         f"has {vals[k]!r} ({len(bad)} bad vertices)")
    return vals


def _from_file(path, mesh, where: str) -> np.ndarray:
    full, err = None, None
    if mesh.comm.rank == 0:
        try:
            full = np.load(path, allow_pickle=False)
        except Exception as e:       # any unreadable file: one clean message
            err = f"{where}: cannot read map file {path}: {e}"
    err = mesh.comm.bcast(err, root=0)
    if err:
        raise SceneError(err)
    full = mesh.comm.bcast(full, root=0)
    nin = mesh.comm.bcast(len(mesh.data.points) if mesh.comm.rank == 0 else None, root=0)
    if np.ndim(full) != 1 or len(full) != nin:
        raise SceneError(f"{where}: map file {path} has shape {np.shape(full)}, expected "
                         f"({nin},) (one value per skin vertex)")
    return np.asarray(full, float)[mesh.dof_input]
