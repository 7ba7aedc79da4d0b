"""The flesh collision surface, the same on every MPI rank (contact.md §10).

ipctk is serial: its collision mesh, collision set and CCD need every surface vertex. So each rank
holds the whole surface, its vertices numbered by input vertex id (ascending) and its triangles
in a canonical order, gathered once at set-up from every rank's owned cells. Positions are
gathered from their owners (``allgather``) whenever the barrier or CCD reads them, so every rank
builds the same collision set from the same numbers and takes the same decisions (step bound,
κ, closest approach) with no reduction. Serial runs build the same numbering, so one rank and N
ranks differ only by the round-off of the finite-element solve.

What a rank adds back into PETSc is its owned rows only: ``own_blocks`` (local dof blocks it
owns) at ``own_index`` (their collision indices); ``petsc_blocks`` holds the global block row of
every collision vertex (the columns of a Hessian row may be owned by any rank).
"""
from __future__ import annotations

import numpy as np

from fem_skin.trimesh.topology import boundary_faces


class CollisionSurface:
    """``ids`` (n,): input vertex ids of the collision vertices; ``faces`` (nf, 3): triangles in
    indices into ``ids``; both the same on every rank; ``face_values``: optional data per face. They are put in canonical order (ids
    ascending; each triangle rotated to start at its least index, orientation kept, rows
    sorted), so any rank count and any construction order give one collision mesh."""

    def __init__(self, mesh, ids: np.ndarray, faces: np.ndarray, face_values=None):
        self.mesh, self.comm = mesh, mesh.comm
        ids = np.asarray(ids, np.int64)
        order = np.argsort(ids, kind="stable")
        new = np.empty(len(ids), np.int64)
        new[order] = np.arange(len(ids))
        self.ids = ids[order]
        self.n = n = len(ids)
        faces = _rotated(new[np.asarray(faces, np.int64).reshape(-1, 3)])
        rows = np.lexsort(faces.T[::-1])
        self.faces = faces[rows]
        self.face_values = None if face_values is None else np.asarray(face_values)[rows]
        pos = np.searchsorted(self.ids, mesh.dof_input)
        present = pos < n
        present[present] = self.ids[pos[present]] == mesh.dof_input[present]
        self.local_blocks = np.flatnonzero(present)           # owned and ghost blocks here
        self.local_index = pos[present]
        own = self.local_blocks < mesh.num_dofs_owned
        self.own_blocks, self.own_index = self.local_blocks[own], self.local_index[own]
        self.owned = np.zeros(n, bool)
        self.owned[self.own_index] = True
        if self.comm.size > 1:
            self._counts = np.array(self.comm.allgather(len(self.own_index)))
            self._order = np.concatenate(self.comm.allgather(self.own_index))
        else:
            self._counts, self._order = np.array([len(self.own_index)]), self.own_index
        if not np.array_equal(np.sort(self._order), np.arange(n)):
            raise ValueError("collision surface: every vertex must be owned by exactly one rank "
                             f"(got {len(self._order)} owned rows for {n} vertices)")
        imap = mesh.V.dofmap.index_map
        self.petsc_blocks = self.gather_rows(
            np.asarray(imap.local_to_global(self.own_blocks.astype(np.int32)), np.int64))
        self.rest = self.gather_rows(mesh.X[self.own_blocks])

    @classmethod
    def of_mesh(cls, mesh, all_vertices: bool = False, cell_values: np.ndarray | None = None):
        """The mesh boundary (tets: outer surface and cavity walls; triangles: the sheet itself),
        with every vertex of the mesh when ``all_vertices``; ``face_values`` holds the
        ``cell_values`` of the cell each face belongs to. Each rank contributes the
        boundary faces of its owned cells; a face between two ranks' cells is contributed twice
        and is interior."""
        n_own = mesh.num_cells_owned
        faces, cells = boundary_faces(mesh.cell_dofs[:n_own])
        faces = mesh.dof_input[faces]
        vals = np.zeros(len(faces)) if cell_values is None else np.asarray(cell_values, float)[cells]
        if mesh.comm.size > 1:
            faces = np.vstack([np.zeros((0, 3), np.int64)] + mesh.comm.allgather(faces))
            vals = np.concatenate(mesh.comm.allgather(vals))
            _, inv, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True,
                                       return_counts=True)
            once = counts[inv.ravel()] == 1
            faces, vals = faces[once], vals[once]
        if all_vertices:
            ids = np.concatenate(mesh.comm.allgather(mesh.dof_input[: mesh.num_dofs_owned]))
        else:
            ids = np.unique(faces)
        ids = np.sort(ids)
        return cls(mesh, ids, np.searchsorted(ids, faces), None if cell_values is None else vals)

    # -- moving data between ranks ---------------------------------------------------------------
    def gather_rows(self, values: np.ndarray) -> np.ndarray:
        """Per owned collision vertex of this rank (rows in ``own_index`` order) → (n, …) in
        collision order, the same array on every rank."""
        values = np.ascontiguousarray(values)
        tail = values.shape[1:]
        out = np.empty((self.n,) + tail, values.dtype)
        if self.comm.size == 1:
            out[self._order] = values
            return out
        width = int(np.prod(tail, dtype=np.int64))
        buf = values.astype(np.float64, copy=False) if values.dtype == bool else values
        recv = np.empty((len(self._order),) + tail, buf.dtype)
        self.comm.Allgatherv(buf, [recv, self._counts * width])
        out[self._order] = recv.astype(values.dtype, copy=False)
        return out

    def values(self, a: np.ndarray) -> np.ndarray:
        """A per-local-block array (owned blocks read) → (n, …) in collision order."""
        return self.gather_rows(np.asarray(a)[self.own_blocks])

    def positions(self, u: np.ndarray) -> np.ndarray:
        """Current positions X + u (n, 3) of the collision vertices, u per local block."""
        return self.gather_rows(self.mesh.X[self.own_blocks] + np.asarray(u)[self.own_blocks])

    def same_on_all_ranks(self, value):
        """Rank 0's value: a scalar that steers the solve must not differ between ranks even by
        round-off (ipctk with several TBB threads sums in a varying order)."""
        return self.comm.bcast(value, root=0) if self.comm.size > 1 else value

    def input_id(self, i: int | None) -> int | None:
        return None if i is None else int(self.ids[i])


def _rotated(faces: np.ndarray) -> np.ndarray:
    """Each triangle rotated to start at its least index (orientation kept)."""
    k = np.argmin(faces, axis=1) if len(faces) else np.zeros(0, np.int64)
    return faces[np.arange(len(faces))[:, None], (k[:, None] + np.arange(3)) % 3]
