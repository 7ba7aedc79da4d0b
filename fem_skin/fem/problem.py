"""A problem: the energies of the effects a scene names, compiled once, plus Python-layer terms.

The total energy Π(u) = Σ (UFL energies) + Σ (Python-layer terms). Residual and Jacobian of the
UFL part come from ``ufl.derivative`` and are compiled once per problem; Python-layer terms
(projection springs, anchors, contact later) add their own energy, gradient and Hessian blocks
through ``add_stencil_forces`` / ``add_element_matrices`` (``add_residual_blocks`` /
``add_jacobian_blocks`` for single vertices), which keep Dirichlet rows intact. Per-cell fields
that depend on the state (signed-SVD frames) are refreshed by updaters every time the solver
moves to a new state, so the residual is always the exact gradient of the energy the line search
measures. Element Hessians (exact or projected) live in ``fem_skin.fem.element_hessians``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.cellkin import CellKinematics
from fem_skin.fem.compat import fpetsc
from fem_skin.fem.element_hessians import ElasticHessians
from fem_skin.fem.mesh import SimMesh
from fem_skin.fem.terms import PythonTerm
from forms import Kinematics, models


@dataclass
class Material:
    model: str
    youngs_modulus: float
    poisson_ratio: float
    density: float = 1.0
    region: Optional[int] = None      # cell tag; None = whole mesh
    extra: dict = field(default_factory=dict)   # model-specific (biphasic thresholds …)

    def parameters(self, dim: int) -> dict:
        return models.get(self.model).parameters(self.youngs_modulus, self.poisson_ratio, dim,
                                                  **self.extra)


@dataclass
class Timers:
    assembly: float = 0.0
    springs: float = 0.0
    fields: float = 0.0

    def reset(self):
        self.assembly = self.springs = self.fields = 0.0


class Problem:
    """Energies, Dirichlet conditions and Python-layer terms on one mesh, compiled once.

    Build it (``add_elasticity``, ``add_dirichlet`` / ``add_dirichlet_component`` with floats or
    ``fem.Constant`` values, ``add_python_term``), ``compile()``, then hand it to one
    ``fem_skin.solver.newton.Solver`` for the whole run. Between solves change only the boundary
    values (the Constants) and loads; never move the constrained dofs of the state yourself: the
    solver's first Newton step carries each boundary increment into the body."""

    def __init__(self, mesh: SimMesh, quadrature_degree: int = 2):
        self.mesh = mesh
        self.comm = mesh.comm
        msh, V = mesh.msh, mesh.V
        self.V = V
        self.u = fem.Function(V, name="displacement")
        self.v = ufl.TestFunction(V)
        self.du = ufl.TrialFunction(V)
        tdim = msh.topology.dim
        tags = dmesh.meshtags(msh, tdim, np.arange(mesh.num_cells, dtype=np.int32),
                              mesh.cell_tags.astype(np.int32))
        # Always set the degree: UFL's estimate explodes through sqrt/det (ffcx issue #288).
        self.dx = ufl.Measure("dx", domain=msh, subdomain_data=tags,
                              metadata={"quadrature_degree": quadrature_degree})
        # P1 elasticity without a rest map has a cellwise-constant integrand (F is constant on an
        # affine cell), which one quadrature point integrates exactly: a quarter of the work of
        # degree 2 on tets, the same numbers.
        self.dx_cellwise = ufl.Measure("dx", domain=msh, subdomain_data=tags,
                                       metadata={"quadrature_degree": 0})
        self.dx_vertex = ufl.Measure("dx", domain=msh,
                                     metadata={"quadrature_rule": "vertex", "quadrature_degree": 1})
        self.energies: dict[str, ufl.Form] = {}
        self.elastic_terms: set[str] = set()      # energies whose tangent comes from element Hessians
        self.python_terms: list[PythonTerm] = []
        self.tangent_projected = False    # the tangent being assembled projects (Python terms may follow)
        self.updaters: list[Callable[[np.ndarray], None]] = []
        self.bcs: list = []
        self._elastic_densities: list[tuple[np.ndarray, fem.Expression]] = []
        self.timers = Timers()
        self._compiled = False
        x_cells = mesh.X[mesh.cell_dofs]
        self.cellkin = CellKinematics(x_cells, mesh.dim)
        self.hessians = ElasticHessians(msh, mesh.cell_dofs, self.cellkin)
        self.reference_normals: Optional[np.ndarray] = None   # membranes: sign of J (per cell)
        self._frames = None
        # Σ E·|Ω| over the materials: the energy of a unit strain, the scale the solver's round-off
        # test compares energy changes with (|Π| itself is ~0 at rest for co-rotated/ARAP).
        self.energy_scale = 0.0
        self.materials: list[Material] = []
        self._jacobian_forms: dict[bool, object] = {}
        self._hessian_cache: dict[int, tuple] = {}

    # -- building ------------------------------------------------------------------------------
    def add_energy(self, name: str, energy: ufl.Form):
        if self._compiled:
            raise RuntimeError("add energies before compile(): forms are compiled once")
        self.energies[name] = self.energies[name] + energy if name in self.energies else energy

    def add_python_term(self, term: PythonTerm):
        self.python_terms.append(term)

    def set_reference_normals(self, normals: np.ndarray) -> None:
        """Membranes: the per-cell normal that signs J in the Python layer (the skin sets it
        before every solve and again from its updated anchors after one)."""
        self.reference_normals = normals

    def kinematics(self, needs_frames: bool, reference_normal=None) -> Kinematics:
        frames = self.frames() if needs_frames else {}
        if self.mesh.dim == 3:
            return Kinematics.tet(self.u, **frames)
        N = ufl.CellNormal(self.mesh.msh)
        return Kinematics.membrane(self.u, N, reference_normal=reference_normal, **frames)

    def frames(self) -> dict:
        """DG0 signed-SVD frame fields, created once and refreshed at every new state."""
        if self._frames is None:
            W = compat.function_space(self.mesh.msh, "DG", 0, (3, 3))
            U, Vf = fem.Function(W, name="svd_U"), fem.Function(W, name="svd_V")
            cdofs = compat.cell_dofs(W)[:, 0]

            def update(x_cells):
                Uc, Vc, sig = self.cellkin.signed_svd(x_cells, self.reference_normals)
                self.hessians.svd = (Uc, Vc, sig)
                U.x.array.reshape(-1, 9)[cdofs] = Uc.reshape(-1, 9)
                Vf.x.array.reshape(-1, 9)[cdofs] = Vc.reshape(-1, 9)

            self.updaters.append(update)
            self._frames = {"U": U, "V": Vf}
        return self._frames

    def add_elasticity(self, materials: list[Material], reference_normal=None, rest_map=None,
                       name: str = "elasticity"):
        """Ψ of each material over its region. `rest_map` (a tet-only 3×3 UFL field F_r) makes
        the energy J_r Ψ(F F_r⁻¹): the rest state is the image of the mesh under F_r."""
        total = None
        W0 = compat.function_space(self.mesh.msh, "DG", 0)
        self.materials.extend(materials)
        for mat in materials:
            model = models.get(mat.model)
            needs_frames = model.needs_svd(self.mesh.dim)
            if needs_frames and rest_map is not None:
                raise ValueError(f"material model {mat.model!r} needs SVD frames of the elastic F, "
                                 "which a rest-state map (activation, retargeting) would change; "
                                 "use snh, snh_log, neohookean or stvk with rest-state maps")
            k = self.kinematics(needs_frames, reference_normal)
            p = mat.parameters(self.mesh.dim)
            density = _elastic_density(model, k, p, rest_map)
            measure = self.dx_cellwise if rest_map is None else self.dx
            dx = measure if mat.region is None else measure(mat.region)
            total = density * dx if total is None else total + density * dx
            # ∂²Ψ/∂F² of the same density (P1: constant per cell) for numpy element Hessians.
            Fv = ufl.variable(k.F)
            kv = k.with_F(Fv)
            psi_v = _elastic_density(model, kv, p, rest_map)
            H = ufl.diff(ufl.diff(psi_v, Fv), Fv)
            sigma_channel = None
            if kv.sigma_variables:
                # With frozen frames σ is linear in F, so UFL's H misses Σ ψ_i ∂²σ_i/∂F²; the
                # runtime adds it from ψ_i = ∂Ψ/∂σ_i and A = ∂²Ψ/∂σ² (twist/flip terms).
                sv = [kv.sigma_variables[i] for i in range(self.mesh.dim)]
                dpsi = [ufl.diff(psi_v, si) for si in sv]
                d2psi = [ufl.diff(d, sj) for d in dpsi for sj in sv]
                sigma_channel = compat.expression(ufl.as_vector(dpsi + d2psi), W0)
            cells = self.mesh.region_cells(mat.region)
            cells = cells[cells < self.mesh.num_cells_owned]
            self.hessians.add(cells, compat.expression(H, W0), sigma_channel)
            self._elastic_densities.append((cells, compat.expression(density, W0)))
            volume = self.comm.allreduce(float(self.cellkin.measure[cells].sum()), op=MPI.SUM)
            self.energy_scale += mat.youngs_modulus * volume
        self.add_energy(name, total)
        self.elastic_terms.add(name)

    def add_dirichlet(self, dofs: np.ndarray, values: fem.Function | np.ndarray):
        """Fix whole displacement blocks `dofs` (local block indices) to `values`."""
        dofs = np.asarray(dofs, dtype=np.int32)
        if isinstance(values, fem.Function):
            bc = fem.dirichletbc(values, dofs)
        else:
            bc = fem.dirichletbc(np.asarray(values, dtype=PETSc.ScalarType), dofs, self.V)
        self.bcs.append(bc)
        return bc

    def add_dirichlet_component(self, component: int, blocks: np.ndarray, value):
        """u[blocks, component] = value (a float or a fem.Constant updated between solves)."""
        if not isinstance(value, fem.Constant):
            value = fem.Constant(self.mesh.msh, PETSc.ScalarType(value))
        dofs = (3 * np.asarray(blocks, np.int32) + component).astype(np.int32)
        bc = fem.dirichletbc(value, dofs, self.V.sub(component))
        self.bcs.append(bc)
        return bc

    # -- compile -------------------------------------------------------------------------------
    def compile(self, projected_newton: bool | str = False):
        """Residual and the exact Jacobian by ufl.derivative, compiled once. The elastic tangent
        is assembled from numpy element Hessians where it must be projected (any iteration the
        solver asks for it) or completed with the rotation terms UFL cannot see (SVD-frame
        models); that variant's form (the tangent of the other terms) is compiled on first use,
        at once when `projected_newton` says projection will be used."""
        if not self.energies:
            raise ValueError("the problem has no energy terms")
        Pi = _sum(self.energies.values())
        R = ufl.derivative(Pi, self.u, self.v)
        self.Pi_c = compat.form(Pi)
        self.R_c = compat.form(R)
        self._R_ufl = R
        self.J_c = self._jacobian_form(numpy_elastic=self.hessians.needs_rotation_terms)
        if projected_newton:
            self._jacobian_form(numpy_elastic=True)
        self.b = fpetsc.create_vector(self.R_c)
        self.A = fpetsc.create_matrix(self.J_c)
        self._compiled = True
        self.refresh_bc_mask()

    def _jacobian_form(self, numpy_elastic: bool):
        """The compiled UFL tangent: of every term, or of the non-elastic terms only (the elastic
        part then comes from element Hessians). Both have the sparsity of the P1 cell stencils."""
        if numpy_elastic not in self._jacobian_forms:
            if numpy_elastic:
                rest = [e for n, e in self.energies.items() if n not in self.elastic_terms]
                # Keep the full sparsity even if no other term contributes.
                zero = fem.Constant(self.mesh.msh, 0.0) * ufl.inner(self.du, self.v) * self.dx_cellwise
                J = zero if not rest else ufl.derivative(
                    ufl.derivative(_sum(rest), self.u, self.v), self.u, self.du) + zero
            else:
                J = ufl.derivative(self._R_ufl, self.u, self.du)
            self._jacobian_forms[numpy_elastic] = compat.form(J)
        return self._jacobian_forms[numpy_elastic]

    def refresh_bc_mask(self):
        """Unrolled (ndofs·3) mask of constrained dofs; Python terms never touch those rows."""
        mask = np.zeros(self.mesh.num_dofs * 3, bool)
        for bc in self.bcs:
            mask[compat.bc_dofs(bc)] = True
        self.bc_mask = mask.reshape(-1, 3)
        self.free_owned = ~mask[: 3 * self.mesh.num_dofs_owned]

    # -- state ---------------------------------------------------------------------------------
    def set_state(self, x: PETSc.Vec):
        """Copy the solver's vector into u and refresh state-dependent cell fields."""
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        x.copy(compat.petsc_vec(self.u))
        self.u.x.scatter_forward()
        self.refresh_fields()

    def refresh_fields(self):
        if self.updaters:
            t0 = time.perf_counter()
            xc = self.current_cell_positions()
            for up in self.updaters:
                up(xc)
            self.timers.fields += time.perf_counter() - t0

    def current_cell_positions(self) -> np.ndarray:
        U = self.u.x.array.reshape(-1, 3)
        return (self.mesh.X + U)[self.mesh.cell_dofs]

    @property
    def u_blocks(self) -> np.ndarray:
        return self.u.x.array.reshape(-1, 3)

    # -- evaluation ----------------------------------------------------------------------------
    def energy(self) -> float:
        t0 = time.perf_counter()
        e = fem.assemble_scalar(self.Pi_c)
        self.timers.assembly += time.perf_counter() - t0
        t0 = time.perf_counter()
        for term in self.python_terms:
            e += term.energy(self.u_blocks)
        self.timers.springs += time.perf_counter() - t0
        return self.comm.allreduce(e, op=MPI.SUM)

    def assemble_residual(self, x: PETSc.Vec, b: PETSc.Vec, lifting: bool = True):
        """b = R(u) with the Dirichlet rows x − g (negated) and the lifting −J·(g − x) on the
        others. ``lifting=False``: the caller knows x is exactly on g, where the lifting adds
        exact zeros, so its element tangents on the boundary cells are not computed."""
        t0 = time.perf_counter()
        with b.localForm() as bl:
            bl.set(0.0)
        fpetsc.assemble_vector(b, self.R_c)
        t1 = time.perf_counter()
        if self.python_terms:
            with b.localForm() as bl:
                arr = bl.array_w.reshape(-1, 3)
                for term in self.python_terms:
                    term.add_residual(self, self.u_blocks, arr)
        t2 = time.perf_counter()
        if lifting:
            fpetsc.apply_lifting(b, [self.J_c], [self.bcs], [x], -1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fpetsc.set_bc(b, self.bcs, x, -1.0)
        self.timers.assembly += (t1 - t0) + (time.perf_counter() - t2)
        self.timers.springs += t2 - t1

    def assemble_jacobian(self, A: PETSc.Mat, projected: bool = False):
        """The tangent at the current state: exact, or with every indefinite element Hessian
        projected to positive semi-definite (``projected=True``; see element_hessians)."""
        t0 = time.perf_counter()
        self.tangent_projected = projected
        numpy_elastic = projected or self.hessians.needs_rotation_terms
        A.zeroEntries()
        fpetsc.assemble_matrix(A, self._jacobian_form(numpy_elastic), self.bcs)
        # FLUSH before ADD_VALUES on top of the INSERT of the BC diagonal.
        A.assemblyBegin(PETSc.Mat.AssemblyType.FLUSH)
        A.assemblyEnd(PETSc.Mat.AssemblyType.FLUSH)
        if numpy_elastic:
            self.hessians.add_to(self, A, project=projected)
        t1 = time.perf_counter()
        constant = [t for t in self.python_terms if getattr(t, "hessian_version", None) is not None]
        for term in self.python_terms:
            if term not in constant:
                term.add_jacobian(self, self.u_blocks, A)
        t2 = time.perf_counter()
        A.assemble()
        t3 = time.perf_counter()
        for term in constant:
            A.axpy(1.0, self._constant_hessian(term, A), structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self.timers.assembly += (t1 - t0) + (t3 - t2)
        self.timers.springs += (t2 - t1) + (time.perf_counter() - t3)

    def _constant_hessian(self, term, A: PETSc.Mat) -> PETSc.Mat:
        """The Hessian of a term whose Hessian does not depend on u (it declares
        ``hessian_version``, changed whenever its parameters change), assembled once per
        version into a matrix of A's sparsity and added with one axpy per Newton iteration."""
        version, S = self._hessian_cache.get(id(term), (None, None))
        if S is None or version != term.hessian_version:
            if S is None:
                S = A.duplicate(copy=False)
            S.zeroEntries()
            term.add_jacobian(self, self.u_blocks, S)
            S.assemble()
            self._hessian_cache[id(term)] = (term.hessian_version, S)
        return S

    # The element-Hessian machinery, as tests and diagnostics reach it through the problem.
    @property
    def _elastic_hessians(self):
        return self.hessians.blocks

    @property
    def hessian_projection(self) -> str:
        return self.hessians.projection

    def set_hessian_projection(self, mode: str) -> None:
        """How a projected tangent makes indefinite element Hessians PSD: "abs" (λ → |λ|) or
        "clamp" (λ → max(λ, 0)); the solver's ``hessian_projection`` option sets it."""
        self.hessians.projection = mode

    def element_hessians(self, cells, expr, sigma_channel=None, clamp=False) -> np.ndarray:
        return self.hessians.element_hessians(cells, expr, sigma_channel, project=clamp)

    # -- helpers for Python-layer terms ---------------------------------------------------------
    def owned(self, blocks: np.ndarray) -> np.ndarray:
        return blocks < self.mesh.num_dofs_owned

    def add_stencil_forces(self, b: np.ndarray, dofs: np.ndarray, forces: np.ndarray):
        """b[dofs[e, i]] += forces[e] for every node i of every stencil e: ``dofs`` (n, m) local
        blocks, ``forces`` (n, 3) (the same force on each node) or (n, m, 3). Pass the stencils
        this rank owns only (each term once in total); rows of ghost nodes reach their owners in
        the residual's reverse scatter. Dirichlet components are left untouched."""
        n, m = dofs.shape
        if n == 0:
            return
        forces = np.broadcast_to(forces.reshape(n, -1, 3), (n, m, 3))
        rows = (3 * dofs[:, :, None] + np.arange(3)).ravel()
        vals = forces.ravel()
        fixed = self.bc_mask.ravel()[rows]
        if fixed.any():
            vals = vals * ~fixed
        flat = b.reshape(-1)                 # a view: b is the contiguous local residual
        flat += np.bincount(rows, weights=vals, minlength=flat.size)

    def add_residual_blocks(self, b: np.ndarray, blocks: np.ndarray, values: np.ndarray):
        """b[blocks] += values for owned, unconstrained components (repeats summed)."""
        keep = self.owned(blocks)
        self.add_stencil_forces(b, blocks[keep].reshape(-1, 1), values[keep])

    def add_jacobian_blocks(self, A: PETSc.Mat, blocks: np.ndarray, values: np.ndarray):
        """3×3 diagonal blocks A[i, i] += values (n, 3, 3), owned and unconstrained only."""
        keep = self.owned(blocks)
        self.add_element_matrices(A, blocks[keep].reshape(-1, 1), values[keep])

    def add_element_matrices(self, A: PETSc.Mat, dofs: np.ndarray, K: np.ndarray):
        """A[dofs_e, dofs_e] += K_e for every element e: `dofs` (n, m) local blocks, K
        (n, 3m, 3m) in node-major (block, component) order. Dirichlet rows and columns are left
        untouched (the identity rows of the BCs stay intact); ghost rows reach their owners in
        PETSc's assembly. One vectorised insertion for all elements."""
        n, m = dofs.shape
        if n == 0:
            return
        K = np.asarray(K).reshape(n, 3 * m, 3 * m)
        fixed = self.bc_mask[dofs].reshape(n, 3 * m)
        if fixed.any():
            free = (~fixed).astype(float)
            K = K * free[:, :, None] * free[:, None, :]
        idx = np.ascontiguousarray(dofs, dtype=np.int32)
        A.setValuesBlockedLocalRCV(idx, idx, np.ascontiguousarray(K).reshape(n, -1),
                                   addv=PETSc.InsertMode.ADD_VALUES)

    def nonfinite_cells(self) -> np.ndarray:
        """Input indices of owned cells whose energy density is not finite (for error messages)."""
        bad = []
        for cells, expr in self._elastic_densities:
            if len(cells):
                vals = compat.eval_expression(expr, self.mesh.msh, cells).reshape(len(cells), -1)
                bad.append(cells[~np.all(np.isfinite(vals), axis=1)])
        bad = np.concatenate(bad) if bad else np.zeros(0, np.int32)
        return np.sort(self.mesh.cell_input[bad])


def _sum(forms):
    forms = list(forms)
    total = forms[0]
    for f in forms[1:]:
        total = total + f
    return total


def _elastic_density(model, k: Kinematics, p: dict, rest_map):
    if rest_map is None:
        return model.psi(k, p)
    Jr = ufl.det(rest_map)
    return Jr * model.psi(k.with_F(k.F * ufl.inv(rest_map)), p)

