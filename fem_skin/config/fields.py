"""Scene values over mesh points and times that several effects share: expressions of x evaluated
at points, of t at the solve times, and named vertex groups. Every expression goes through
``fem_skin.config.expressions``; every value a field gives is finite (a NaN selector would pick
every vertex, a NaN displacement reaches the solver as a residual of [nan] naming no key)."""
from __future__ import annotations

import numpy as np

from fem_skin.config import expressions
from fem_skin.config.schema import SceneError, finite, shown

# The names an expression of a field may use: rest positions x (x[0] = X …) and time t.
OF_X = expressions.POSITION
OF_T = expressions.TIME
OF_X_T = expressions.POSITION_TIME
# Solve times evaluated at once when a time expression is checked (memory of one chunk).
TIME_CHUNK = 1 << 16


def check(value, where: str, names: dict) -> None:
    """Validation when the scene is read, before any work: an expression string is compiled
    (refusals raise SceneError) and, when it uses no name (``0/0``, ``sqrt(-1.0)``), its value
    must be finite, as must a number."""
    if isinstance(value, str):
        expr = expressions.compile_expression(value, where, names)
        value = expr() if expr.constant else 0.0
    if isinstance(value, (int, float, np.floating)) and not isinstance(value, bool) and not finite(value):
        raise SceneError(f"{where}: {shown(value)} is not a finite number")


def load_parameter(time: dict, step: int) -> float:
    """Physical time (dynamic) or a load parameter in (0, 1] reaching 1 at the end (static) of
    solve ``step`` (1, 2, … over frames × substeps); ``time`` is a scene's [time] with defaults."""
    sub = time["substeps"]
    if time["mode"] == "dynamic":
        return step * time["dt"] / sub
    return step / (time["frames"] * sub)


def solve_times(time: dict):
    """Every time a run evaluates its time expressions at: t = 0 (the build) and each solve's,
    in chunks of at most TIME_CHUNK (arrays)."""
    n = time["frames"] * time["substeps"]
    yield np.zeros(1)
    for k0 in range(1, n + 1, TIME_CHUNK):
        steps = np.arange(k0, min(k0 + TIME_CHUNK, n + 1), dtype=float)
        yield (steps * (time["dt"] / time["substeps"]) if time["mode"] == "dynamic"
               else steps / n)


def check_of_time(value, where: str, time: dict) -> None:
    """``check``, then a time expression evaluated at every solve time of the run (numpy
    over all times at once): a value that is not finite at some t (``sqrt(-t)``, ``1/(t-0.5)``)
    is refused when the scene is read, naming the key and the first such t."""
    check(value, where, OF_T)
    if not isinstance(value, str):
        return
    expr = expressions.compile_expression(value, where, OF_T)
    for t in solve_times(time):
        val = np.asarray(expr(t=t), float)
        try:
            val = np.broadcast_to(val, t.shape)
        except ValueError:
            raise SceneError(f"{where}: {shown(value)} must give one number per time") from None
        bad = np.flatnonzero(~np.isfinite(val))
        if len(bad):
            raise SceneError(f"{where}: {shown(value)} is {val[bad[0]]} at t = {t[bad[0]]:g} "
                             f"(values must be finite at every solve time)")


def at_points(expr, where: str, points: np.ndarray, dtype=float, **values) -> np.ndarray:
    """An expression of x (and t …) at ``points`` (n, 3): one finite value per point."""
    n = len(points)
    val = np.asarray(expressions.evaluate(expr, where, OF_X_T, x=np.asarray(points).T, **values))
    try:
        out = np.broadcast_to(val, (n,))
    except ValueError:
        raise SceneError(f"{where}: {expr!r} gives shape {val.shape}, expected one value per "
                         f"point ({n},) or a single value") from None
    if out.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(out))
        if len(bad):
            i = bad[0]
            raise SceneError(f"{where}: {shown(expr)} is {out[i]} at {len(bad)} of {n} points, "
                             f"the first at {np.asarray(points)[i].tolist()} (values must be "
                             f"finite; a non-finite selector would select every point)")
    try:
        return out.astype(dtype)
    except (TypeError, ValueError) as e:
        raise SceneError(f"{where}: {expr!r} does not give {np.dtype(dtype).name} values: {e}") from None


def of_time(expr, where: str, t: float) -> float:
    """A scalar expression of t (a number is returned as it is); finite."""
    val = np.asarray(expressions.evaluate(expr, where, OF_T, t=t), float)
    if val.shape != ():
        raise SceneError(f"{where}: {expr!r} must give one number, got shape {val.shape}")
    if not np.isfinite(val):
        raise SceneError(f"{where}: {shown(expr)} is {float(val)} at t = {t:g} (must be finite)")
    return float(val)


def on_every_rank(comm, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` on every rank of ``comm``, where a SceneError on any rank is
    raised on all of them (the first rank's message): a rank that alone refused its points would
    leave the others waiting for it in the next collective call."""
    try:
        out, err = fn(*args, **kwargs), None
    except SceneError as e:
        out, err = None, str(e)
    errors = comm.allgather(err) if comm.size > 1 else [err]
    first = next((e for e in errors if e is not None), None)
    if first is not None:
        raise SceneError(first)
    return out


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
