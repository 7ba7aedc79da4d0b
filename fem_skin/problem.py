"""A problem: the energies of the effects a scene names, compiled once, plus Python-layer terms.

The total energy Π(u) = Σ (UFL energies) + Σ (Python-layer terms). Residual and Jacobian of the
UFL part come from ``ufl.derivative`` and are compiled once per problem; Python-layer terms
(projection springs, anchors, contact later) add their own energy, gradient and Hessian blocks
through ``add_residual_blocks`` / ``add_jacobian_blocks``, which keep Dirichlet rows intact and
only touch owned rows. Per-cell fields that depend on the state (signed-SVD frames) are refreshed
by updaters every time the solver moves to a new state, so the residual is always the exact
gradient of the energy the line search measures.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Protocol

import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh
from mpi4py import MPI
from petsc4py import PETSc

from fem_skin import compat
from fem_skin.cellkin import CellKinematics
from fem_skin.compat import fpetsc
from fem_skin.mesh import SimMesh
from forms import Kinematics, models


class PythonTerm(Protocol):
    """An energy evaluated in numpy on the local displacement blocks (n_local_dofs, 3)."""
    name: str

    def energy(self, u: np.ndarray) -> float: ...          # owned contribution on this rank
    def add_residual(self, problem: "Problem", u: np.ndarray, b: np.ndarray) -> None: ...
    def add_jacobian(self, problem: "Problem", u: np.ndarray, A: PETSc.Mat) -> None: ...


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
        self.dx_vertex = ufl.Measure("dx", domain=msh,
                                     metadata={"quadrature_rule": "vertex", "quadrature_degree": 1})
        self.energies: dict[str, ufl.Form] = {}
        self.python_terms: list[PythonTerm] = []
        self.updaters: list[Callable[[np.ndarray], None]] = []
        self.bcs: list = []
        self._elastic_hessians: list[tuple[np.ndarray, fem.Expression]] = []
        self._elastic_densities: list[tuple[np.ndarray, fem.Expression]] = []
        self.projected_newton = False
        self.hessian_projection = "abs"           # or "clamp" (see CellKinematics.clamp)
        self.timers = Timers()
        self._compiled = False
        x_cells = mesh.X[mesh.cell_dofs]
        self.cellkin = CellKinematics(x_cells, mesh.dim)
        self.reference_normals: Optional[np.ndarray] = None   # membranes: sign of J (per cell)
        self._frames = None
        self.svd = None                                         # latest (U, V, σ) per local cell

    # -- building ------------------------------------------------------------------------------
    def add_energy(self, name: str, energy: ufl.Form):
        if self._compiled:
            raise RuntimeError("add energies before compile(): forms are compiled once")
        self.energies[name] = self.energies[name] + energy if name in self.energies else energy

    def add_python_term(self, term: PythonTerm):
        self.python_terms.append(term)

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
                self.svd = (Uc, Vc, sig)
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
            dx = self.dx if mat.region is None else self.dx(mat.region)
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
            self._elastic_hessians.append((cells, compat.expression(H, W0), sigma_channel))
            self._elastic_densities.append((cells, compat.expression(density, W0)))
        self.add_energy(name, total)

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

    def apply_bcs_to_state(self):
        """Move constrained dofs to their prescribed values so Newton starts feasible."""
        x = compat.petsc_vec(self.u)
        fpetsc.set_bc(x, self.bcs)
        self.u.x.scatter_forward()

    # -- compile -------------------------------------------------------------------------------
    def compile(self, projected_newton: bool | str = False):
        """Residual and Jacobian by ufl.derivative, compiled once. With projected Newton (True
        or "adaptive") the elastic tangent is assembled from numpy element Hessians, so the
        solver can switch projection on and off between iterations without recompiling."""
        self.projected_newton = bool(projected_newton)
        if not self.energies:
            raise ValueError("the problem has no energy terms")
        Pi = _sum(self.energies.values())
        R = ufl.derivative(Pi, self.u, self.v)
        self.Pi_c = compat.form(Pi)
        self.R_c = compat.form(R)
        # Elastic tangents come from numpy element Hessians when they must be clamped (projected
        # Newton) or completed with the rotation terms UFL cannot see (SVD-frame models).
        self.numpy_elastic_jacobian = projected_newton or any(
            sc is not None for _, _, sc in self._elastic_hessians)
        if self.numpy_elastic_jacobian:
            rest = [e for n, e in self.energies.items() if n != "elasticity"]
            # Keep the full sparsity even if no other term contributes.
            zero = fem.Constant(self.mesh.msh, 0.0) * ufl.inner(self.du, self.v) * self.dx
            Jrest = zero if not rest else ufl.derivative(ufl.derivative(_sum(rest), self.u, self.v),
                                                          self.u, self.du) + zero
            self.J_c = compat.form(Jrest)
        else:
            self.J_c = compat.form(ufl.derivative(R, self.u, self.du))
        self.b = fpetsc.create_vector(self.R_c)
        self.A = fpetsc.create_matrix(self.J_c)
        self._compiled = True
        self.refresh_bc_mask()

    def refresh_bc_mask(self):
        """Unrolled (ndofs·3) mask of constrained dofs; Python terms never touch those rows."""
        mask = np.zeros(self.mesh.num_dofs * 3, bool)
        for bc in self.bcs:
            idx = bc.dof_indices()[0] if hasattr(bc, "dof_indices") else bc.dof_indices
            mask[np.asarray(idx)] = True
        self.bc_mask = mask.reshape(-1, 3)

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

    def energy_by_term(self) -> dict:
        """Energy of each term (diagnostics); each UFL term is compiled once, on first use."""
        if not hasattr(self, "_term_forms"):
            self._term_forms = {name: compat.form(e) for name, e in self.energies.items()}
        out = {}
        for name, form in self._term_forms.items():
            out[name] = self.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)
        for term in self.python_terms:
            out[term.name] = self.comm.allreduce(term.energy(self.u_blocks), op=MPI.SUM)
        return out

    def assemble_residual(self, x: PETSc.Vec, b: PETSc.Vec):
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
        fpetsc.apply_lifting(b, [self.J_c], [self.bcs], [x], -1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fpetsc.set_bc(b, self.bcs, x, -1.0)
        self.timers.assembly += (t1 - t0) + (time.perf_counter() - t2)
        self.timers.springs += t2 - t1

    def assemble_jacobian(self, A: PETSc.Mat):
        t0 = time.perf_counter()
        A.zeroEntries()
        fpetsc.assemble_matrix(A, self.J_c, self.bcs)
        # FLUSH before ADD_VALUES on top of the INSERT of the BC diagonal.
        A.assemblyBegin(PETSc.Mat.AssemblyType.FLUSH)
        A.assemblyEnd(PETSc.Mat.AssemblyType.FLUSH)
        if self.numpy_elastic_jacobian:
            self._add_elastic_hessian(A)
        t1 = time.perf_counter()
        for term in self.python_terms:
            term.add_jacobian(self, self.u_blocks, A)
        t2 = time.perf_counter()
        A.assemble()
        self.timers.assembly += (t1 - t0) + (time.perf_counter() - t2)
        self.timers.springs += t2 - t1

    def element_hessians(self, cells: np.ndarray, expr, sigma_channel=None, clamp=False) -> np.ndarray:
        """Per-cell Hessian w.r.t. the tangent F, (n, 3·dim, 3·dim): UFL's ∂²Ψ/∂F², plus the
        rotation terms of SVD models, optionally projected to positive semi-definite."""
        ck = self.cellkin
        vals = compat.eval_expression(expr, self.mesh.msh, cells)
        H = vals.reshape(len(cells), -1, 81)[:, 0].reshape(-1, 3, 3, 3, 3)
        Hr = ck.restrict(H, cells)
        if sigma_channel is not None:
            d = ck.dim
            sc = compat.eval_expression(sigma_channel, self.mesh.msh, cells)
            sc = sc.reshape(len(cells), -1, d + d * d)[:, 0]
            U, V, sig = (a[cells] for a in self.svd)
            Hr = Hr + ck.rotation_hessian(U, V, sig, sc[:, :d], sc[:, d:].reshape(-1, d, d), cells)
        return ck.clamp(Hr, self.hessian_projection) if clamp else Hr

    def _add_elastic_hessian(self, A: PETSc.Mat):
        ck = self.cellkin
        for cells, expr, sigma_channel in self._elastic_hessians:
            if len(cells) == 0:
                continue
            Hr = self.element_hessians(cells, expr, sigma_channel, clamp=self.projected_newton)
            self.add_element_matrices(A, self.mesh.cell_dofs[cells], ck.element_matrices(Hr, cells))

    # -- helpers for Python-layer terms ---------------------------------------------------------
    def owned(self, blocks: np.ndarray) -> np.ndarray:
        return blocks < self.mesh.num_dofs_owned

    def add_residual_blocks(self, b: np.ndarray, blocks: np.ndarray, values: np.ndarray):
        """b[blocks] += values for owned, unconstrained components (vectorised, repeats summed)."""
        keep = self.owned(blocks)
        blocks, values = blocks[keep], values[keep] * ~self.bc_mask[blocks[keep]]
        np.add.at(b, blocks, values)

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
        free = (~self.bc_mask[dofs]).reshape(n, 3 * m).astype(float)
        K = np.asarray(K).reshape(n, 3 * m, 3 * m) * free[:, :, None] * free[:, None, :]
        idx = np.ascontiguousarray(dofs, dtype=np.int32)
        A.setValuesBlockedLocalRCV(idx, idx, K.reshape(n, -1), addv=PETSc.InsertMode.ADD_VALUES)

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

