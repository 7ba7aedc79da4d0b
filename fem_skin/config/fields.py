"""Scene values over mesh points that several effects share: expressions of x evaluated at
points, and named vertex groups. Every expression goes through ``fem_skin.config.expressions``."""
from __future__ import annotations

import numpy as np

from fem_skin.config import expressions
from fem_skin.config.schema import SceneError

# The names an expression of a field may use: rest positions x (x[0] = X …) and time t.
OF_X = expressions.POSITION
OF_T = expressions.TIME
OF_X_T = expressions.POSITION_TIME


def check(text, where: str, names: dict) -> None:
    """Compile-only validation (scene loading, before any work)."""
    if isinstance(text, str):
        expressions.check(text, where, names)


def at_points(expr, where: str, points: np.ndarray, dtype=float, **values) -> np.ndarray:
    """An expression of x (and t …) at ``points`` (n, 3): one value per point."""
    n = len(points)
    val = np.asarray(expressions.evaluate(expr, where, OF_X_T, x=np.asarray(points).T, **values))
    try:
        out = np.broadcast_to(val, (n,))
    except ValueError:
        raise SceneError(f"{where}: {expr!r} gives shape {val.shape}, expected one value per "
                         f"point ({n},) or a single value") from None
    try:
        return out.astype(dtype)
    except (TypeError, ValueError) as e:
        raise SceneError(f"{where}: {expr!r} does not give {np.dtype(dtype).name} values: {e}") from None


def of_time(expr, where: str, t: float) -> float:
    """A scalar expression of t (a number is returned as it is)."""
    val = np.asarray(expressions.evaluate(expr, where, OF_T, t=t), float)
    if val.shape != ():
        raise SceneError(f"{where}: {expr!r} must give one number, got shape {val.shape}")
    return float(val)


def group_vertices(mesh, name: str, where: str) -> np.ndarray:
    """Input vertex ids of a named group (physical group) of the mesh file, on every rank."""
    try:
        ids = mesh.data.group_vertices(name) if mesh.comm.rank == 0 else None
        err = None
    except KeyError as e:
        ids, err = None, e.args[0]
    err = mesh.comm.bcast(err, root=0)
    if err is not None:
        raise SceneError(f"{where}: {err}")
    return mesh.comm.bcast(ids, root=0)
