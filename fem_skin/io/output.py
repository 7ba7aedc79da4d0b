"""Outputs: stats.json, surface series, and helpers that bring distributed fields
into input order. Every file is written to a temporary name and moved into place (``os.replace``),
so a reader never sees half a file; the per-frame run folder lives in ``fem_skin.io.run_folder``,
PNG drawing in ``fem_skin.io.png``."""
from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np
from mpi4py import MPI


def tmp_path(path: Path) -> Path:
    """Where ``path`` is written before it is moved into place: NAME + ".tmp"."""
    path = Path(path)
    return path.with_name(path.name + ".tmp")


def replace_atomically(path: Path, write) -> None:
    """``write(tmp)`` then ``os.replace(tmp, path)``; whatever stops it (a full disk, a signal)
    removes the temporary file, so a failed write leaves neither half a file nor a leftover."""
    tmp = tmp_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: Path, data: bytes) -> None:
    replace_atomically(path, lambda tmp: tmp.write_bytes(data))


def write_npz(path: Path, arrays: dict) -> None:
    """An .npz archive, built in memory first: numpy's zip writer, failing on a full disk, would
    retry in its destructor and print 'Exception ignored in ZipFile.__del__'."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes(path, buf.getvalue())


def write_json(path: Path, data, comm: MPI.Comm):
    if comm.rank == 0:
        write_bytes(path, json.dumps(data, indent=1, default=_jsonable).encode())


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def gather_input_order(mesh, values: np.ndarray) -> np.ndarray | None:
    """Per-dof values (local blocks) → array in input vertex order on rank 0 (None elsewhere)."""
    n_owned = mesh.num_dofs_owned
    ids = mesh.dof_input[:n_owned]
    parts = mesh.comm.gather((ids, np.asarray(values)[:n_owned]), root=0)
    if mesh.comm.rank != 0:
        return None
    n = max(int(p[0].max()) + 1 if len(p[0]) else 0 for p in parts)
    out = np.zeros((n,) + np.asarray(values).shape[1:])
    for i, v in parts:
        out[i] = v
    return out


def write_surface_series(path: Path, rest: np.ndarray, faces: np.ndarray, frames, dt: float):
    """A triangle surface's frames as an XDMF time series (meshio; call on one rank), with point
    data ``position`` and ``displacement`` from ``rest``; frame k at time (k + 1) dt."""
    import contextlib
    import meshio
    path = Path(path).resolve()
    # meshio writes the series' HDF5 file into the working directory: write from the output folder
    with contextlib.chdir(path.parent), meshio.xdmf.TimeSeriesWriter(path.name) as w:
        w.write_points_cells(rest, [("triangle", faces)])
        for k, X in enumerate(frames):
            w.write_data((k + 1) * dt, point_data={"position": X, "displacement": X - rest})
