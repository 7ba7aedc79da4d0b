"""The one place that knows which dolfinx is installed.

Debian 12 ships dolfinx 0.5.2 (with the Python-3.11 Mesh wrapper backported, so the C++ mesh is
``msh._mesh``); Debian 13 ships 0.9 (``msh._cpp_object``, basix.ufl elements, ``functionspace``,
``form_compiler_options``, ``u.x.petsc_vec``). Every other module calls these helpers instead of
branching on versions.
"""
from __future__ import annotations

import logging

import numpy as np
import ufl
import dolfinx
import dolfinx.la
from dolfinx import fem, mesh as dmesh
import dolfinx.fem.petsc as fpetsc  # 0.9 no longer imports it with dolfinx.fem
from mpi4py import MPI
from petsc4py import PETSc

VERSION = tuple(int(p) for p in dolfinx.__version__.split(".")[:2])
LEGACY = VERSION < (0, 6)

# PETSc 3.20 (Debian 13: 3.22) computes VecMDot / VecMAXPY (GMRES's orthogonalisation, also
# inside GAMG's set-up) through BLAS gemv kernels over groups of Krylov vectors. With them the same
# GMRES solve of the same matrix and right-hand side (bit for bit) gave a different solution in the
# last bits from one KSP to the next (measured; the grouping seemingly follows where the vectors
# were allocated), so a run did not repeat itself (the raccoon skin by 5e-11 after 6 frames, a
# CG+GAMG box at frame 0). With these options off the runs are bit-identical. PETSc 3.18 (Debian
# 12) has no such kernels nor options.
DETERMINISTIC_VEC_OPTIONS = {"vec_mdot_use_gemv": "0", "vec_maxpy_use_gemv": "0"}


def deterministic_vector_kernels() -> None:
    """Keep PETSc's multi-vector kernels independent of memory layout (a no-op before 3.20,
    which has no such options). Called at import, before any vector exists."""
    if PETSc.Sys.getVersion() < (3, 20):
        return
    options = PETSc.Options()
    for name, value in DETERMINISTIC_VEC_OPTIONS.items():
        options[name] = value
        options.getBool(name)       # read once: a run that makes no vector warns of no unused option


deterministic_vector_kernels()

# The keyword names of form-compiler and JIT options (renamed after 0.5).
if LEGACY:
    FORM_KEYS = ("form_compiler_params", "jit_params")
    _la_add = dolfinx.la.ScatterMode.add
else:
    FORM_KEYS = ("form_compiler_options", "jit_options")
    import basix.ufl
    _la_add = dolfinx.la.InsertMode.add          # 0.9 renamed ScatterMode to InsertMode


def coordinate_domain(cell: str, gdim: int = 3) -> ufl.Mesh:
    """P1 coordinate element for `cell` ("triangle" or "tetrahedron") embedded in `gdim` dimensions."""
    if LEGACY:
        return ufl.Mesh(ufl.VectorElement("Lagrange", ufl.Cell(cell, geometric_dimension=gdim), 1))
    return ufl.Mesh(basix.ufl.element("Lagrange", cell, 1, shape=(gdim,)))


def create_mesh(comm: MPI.Comm, cells: np.ndarray, x: np.ndarray, cell: str) -> dmesh.Mesh:
    """Distributed mesh from arrays given on rank 0 (other ranks' arrays are ignored).

    Passing the full arrays on every rank would duplicate cells, so only rank 0 contributes.
    Cell-local vertex order is kept, which fixes the sign of manifold normals.
    """
    cells = np.asarray(cells, dtype=np.int64)
    x = np.asarray(x, dtype=np.float64)
    if comm.rank != 0:
        cells, x = cells[:0], x[:0]
    domain = coordinate_domain(cell, 3)
    if LEGACY:
        return dmesh.create_mesh(comm, cells, x, domain)
    return dmesh.create_mesh(comm, cells, x, domain)


def _as_2d(adj, n: int) -> np.ndarray:
    arr = adj.array if hasattr(adj, "array") and not isinstance(adj, np.ndarray) else adj
    return np.asarray(arr).reshape(n, -1)


def num_cells(msh, ghosts: bool = True) -> int:
    imap = msh.topology.index_map(msh.topology.dim)
    return imap.size_local + (imap.num_ghosts if ghosts else 0)


def cell_nodes(msh) -> np.ndarray:
    """(num local cells incl. ghosts, nodes per cell) geometry node indices."""
    return _as_2d(msh.geometry.dofmap, num_cells(msh))


def cell_dofs(V) -> np.ndarray:
    """(num local cells incl. ghosts, dofs per cell) block dof indices of space V."""
    return _as_2d(V.dofmap.list, num_cells(V.mesh))


def function_space(msh, family: str, degree: int, shape: tuple = ()):
    if LEGACY:
        if shape == ():
            return fem.FunctionSpace(msh, (family, degree))
        if len(shape) == 1:
            return fem.VectorFunctionSpace(msh, (family, degree), dim=shape[0])
        return fem.TensorFunctionSpace(msh, (family, degree), shape=shape)
    return fem.functionspace(msh, (family, degree, shape) if shape else (family, degree))


def petsc_vec(u: fem.Function):
    return u.vector if LEGACY else u.x.petsc_vec


def share_subdomain_data(ufl_form):
    """The form with one subdomain-data object per integral type.

    0.9's ``fem.form`` asserts that every integral of a type carries the *same* subdomain data,
    so ``dx(subdomain_data=tags) + dx(metadata=…)`` (no data) fails there; 0.5.2 accepts it.
    Integrals without data get the type's data, which changes nothing for "everywhere" integrals.
    """
    if LEGACY or not isinstance(ufl_form, ufl.Form):
        return ufl_form
    data = {}
    for itg in ufl_form.integrals():
        if itg.subdomain_data() is not None:
            data.setdefault(itg.integral_type(), itg.subdomain_data())
    if not any(itg.subdomain_data() is None and itg.integral_type() in data
               for itg in ufl_form.integrals()):
        return ufl_form
    return ufl.Form([itg.reconstruct(subdomain_data=data[itg.integral_type()])
                     if itg.subdomain_data() is None and itg.integral_type() in data else itg
                     for itg in ufl_form.integrals()])


def form(ufl_form, **compile_options):
    """Compile a UFL form once (cached on disk by signature)."""
    ufl_form = share_subdomain_data(ufl_form)
    compiled = fem.form(ufl_form, **({FORM_KEYS[0]: compile_options} if compile_options else {}))
    # ffcx calls logging.basicConfig(); the first cffi build leaves the root logger at INFO.
    logging.getLogger().setLevel(logging.WARNING)
    return compiled


def expression(expr, V):
    pts = V.element.interpolation_points
    pts = pts() if callable(pts) else pts
    return fem.Expression(expr, pts)


def eval_expression(expr: fem.Expression, msh, cells: np.ndarray) -> np.ndarray:
    if LEGACY:
        return expr.eval(cells)
    return expr.eval(msh, cells)


def model_to_mesh(model, comm, rank: int = 0, gdim: int = 3):
    from dolfinx.io import gmshio
    out = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    return out[0], out[1], out[2]


def scatter_reverse_add(vec) -> None:
    """Sum the ghost entries of a ``dolfinx.la`` vector into their owners (0.5.2:
    ``ScatterMode.add``; 0.9: ``InsertMode.add``)."""
    vec.scatter_reverse(_la_add)


def write_meshtags(xdmf, tags, msh):
    if LEGACY:
        xdmf.write_meshtags(tags)
    else:
        xdmf.write_meshtags(tags, msh.geometry)


def input_node_index(msh) -> np.ndarray:
    """Geometry node -> row of the input point array."""
    return np.asarray(msh.geometry.input_global_indices, dtype=np.int64)


def original_cell_index(msh) -> np.ndarray:
    return np.asarray(msh.topology.original_cell_index, dtype=np.int64)


def bc_dofs(bc) -> np.ndarray:
    """Local (unrolled) dof indices of a DirichletBC, owned and ghost: a method returning
    (indices, first ghost) in 0.5.2 and 0.9, an attribute in some releases between."""
    idx = bc.dof_indices() if callable(bc.dof_indices) else bc.dof_indices
    return np.asarray(idx[0] if isinstance(idx, tuple) else idx)
