"""The linear-solver policy of a Solver: which KSP solves the tangent systems, with which PETSc
options, and when it changes.

**Choice.** ``linear_solver = "auto"`` (default) picks by problem (``choose_linear_solver``); the
choice and its reason are in ``SolveStats``. The matrix keeps its sparsity, so PETSc reuses the
symbolic factorisation / preconditioner structure between iterations and frames.

**Switch to a factorisation.** Where "auto" picked CG and an exact tangent turns out indefinite
(CG breaks down), or CG breaks down on a projected tangent (GAMG's preconditioner can be
indefinite on a PSD matrix: DIVERGED_INDEFINITE_PC in a large compression), the solver switches
to MUMPS LDLᵀ for good (``LinearSolver.switch_to_direct``).

**Reused AMG hierarchy** (``cg-gamg`` with our own KSP): GAMG's set-up (the Galerkin products of
every level, the smoothers' eigenvalue estimates) costs as much as the CG iterations on a tet
box, and the tangent of the next Newton iteration or load step is close to the last one. So the
hierarchy is set up once and kept (``KSPSetReusePreconditioner``) while CG needs at most
REUSE_GROWTH times the iterations it took right after the last set-up (plus REUSE_SLACK); past
that the next solve sets it up again from its matrix, and a solve that fails with a kept
hierarchy is repeated at once with a fresh one. CG still solves the current tangent to the same
tolerance, so the Newton iterates are those of a fresh set-up to that tolerance (bench box: the
same 4 + 3 + 3 iterations). ``new_frame`` starts each frame with a new KSP, so a resumed run
computes what the straight run did.

**Options database.** A Solver's options live in PETSc's global database under a prefix of its
own (``OptionEntries``) only until its KSP (and SNES) have read them.
"""
from __future__ import annotations

from petsc4py import PETSc

from fem_skin.fem import compat
from fem_skin.fem.problem import Problem

KSP_OPTIONS = {
    # Direct LU: robust for any tangent.
    "mumps": {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
    # Symmetric indefinite LDLᵀ (MUMPS sym = 2): half the factor of LU; every tangent here is a
    # Hessian, hence symmetric (the Dirichlet rows and columns are both zeroed).
    "mumps-cholesky": {"ksp_type": "preonly", "pc_type": "cholesky",
                       "pc_factor_mat_solver_type": "mumps"},
    # Smoothed-aggregation AMG with the rigid-body near-nullspace (set below), GAMG's own
    # Chebyshev/Jacobi smoothing (SOR hits zero pivots in the coarse levels' inode blocks of a
    # 8.7k-tet box), the aggregation reused between Newton iterations (same graph).
    # Eisenstat-Walker tolerances refer to the true residual: unpreconditioned norm.
    "cg-gamg": {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-10,
                "ksp_norm_type": "unpreconditioned",
                "pc_gamg_reuse_interpolation": "true"},
    "cg-hypre": {"ksp_type": "cg", "pc_type": "hypre", "pc_hypre_type": "boomeramg",
                 "ksp_rtol": 1e-10, "ksp_norm_type": "unpreconditioned"},
    # Block-Jacobi ILU(0) GMRES: the skin tangent is spring-dominated (diagonally strong) but can
    # be indefinite, which rules out CG and AMG (CG+GAMG fails at the raccoon's frame 0).
    # ILU(1) per block: on the raccoon the linear solve per frame is 0.090 s against ILU(0)'s
    # 0.113 at 19k triangles and 1.03 against 1.55 s at 80k (ILU(2) no better, ILU(3), RCM
    # ordering, BiCGStab, GAMG, BoomerAMG and MUMPS LU all slower: 2026-12-18, quiet machine).
    # Issue 18 (studies/bench/skin_precond.py, the raccoon's first tangent, rtol 1e-8): no candidate
    # has size-independent iterations. 5k / 19k / 80k / 320k triangles: ILU(1) 17 / 39 / 108 / 273;
    # BoomerAMG on the tangent rotated into per-vertex (t1, t2, n) frames 20 / 28 / 55 / 108 (CG
    # 18 / 26 / 46); GAMG rotated with the rigid modes 21 / 34 / 66 / 131; GAMG + ILU smoothing (bs 3)
    # 11 / 23 / 197; ASM(1) 27 / 63; unrotated BoomerAMG 172 at 5k; unrotated GAMG with the rigid
    # modes fails (singular coarse blocks) or, Jacobi-smoothed, 92 at 5k. ILU(1) stayed the cheapest
    # per solve at 80k and 320k (19 s against 37 s rotated GAMG and 59 s BoomerAMG, load 6-8).
    "gmres-ilu": {"ksp_type": "gmres", "pc_type": "bjacobi", "sub_pc_type": "ilu",
                  "sub_pc_factor_levels": 1, "ksp_rtol": 1e-10, "ksp_pc_side": "right"},
}
# Kept AMG hierarchy (see the module docstring): set up again once CG needs more than
# REUSE_GROWTH × (its iterations right after the last set-up) + REUSE_SLACK.
REUSE_GROWTH, REUSE_SLACK = 1.5, 4
DIRECT_FALLBACK = "mumps-cholesky"      # what "auto" switches CG to on an indefinite tangent
# CG's reasons for an indefinite operator or preconditioner (a PSD tangent's CG fails so only
# when the preconditioner is indefinite).
BREAKDOWNS = (PETSc.KSP.ConvergedReason.DIVERGED_INDEFINITE_PC,
              PETSc.KSP.ConvergedReason.DIVERGED_INDEFINITE_MAT,
              PETSc.KSP.ConvergedReason.DIVERGED_BREAKDOWN)


def choose_linear_solver(problem: Problem, requested: str) -> tuple[str, str]:
    """(linear solver, why) for ``linear_solver = requested``."""
    if requested != "auto":
        return requested, "set in the scene (solver.linear_solver)"
    dofs = 3 * problem.mesh.V.dofmap.index_map.size_global
    if problem.mesh.dim == 2:
        return "gmres-ilu", ("membrane (skin) tangent: spring-dominated, possibly indefinite; "
                             "ILU(1)-preconditioned GMRES (raccoon linear solve per frame: 0.09 s at "
                             "19k triangles; at 80k 1.0 s vs MUMPS LU 5.6 s; CG+GAMG fails)")
    return "cg-gamg", (f"tets ({dofs} dofs): CG + smoothed-aggregation AMG with rigid-body "
                       "modes, 4-5x cheaper than a direct factorisation already at 5.7k dofs "
                       "(0.055 s vs 0.25 s) and linear in size; switches to MUMPS LDLᵀ if an "
                       "exact tangent is indefinite")


class OptionEntries:
    """One Solver's entries in PETSc's global options database, under its prefix, from their
    insertion until the next solve has set up the KSP (``release``)."""

    def __init__(self, prefix: str):
        self.prefix = prefix
        self._keys: list[str] = []

    def insert(self, options: dict) -> None:
        """Enter ``options`` (name → value, names without the prefix); they replace the list of
        entries to release."""
        po = PETSc.Options()
        for k, v in options.items():
            po[f"{self.prefix}{k}"] = v
        self._keys = [f"{self.prefix}{k}" for k in options]

    def add(self, name: str, value) -> None:
        """One more entry (the SNES's type and line search)."""
        PETSc.Options()[f"{self.prefix}{name}"] = value
        self._keys.append(f"{self.prefix}{name}")

    def release(self) -> None:
        """Drop the entries once KSP and the preconditioner (GAMG reads its level options at
        set-up) have consumed them; a process that builds many problems would otherwise hit
        PETSc's limit of 512 options."""
        po = PETSc.Options()
        for key in self._keys:
            if po.hasName(key):
                po.delValue(key)
        self._keys = []


class LinearSolver:
    """The KSP of one Solver: our own (with Eisenstat-Walker forcing when it is a Krylov method
    whose ``ksp_rtol`` the scene does not fix), or the one PETSc SNES made (``adopt``)."""

    def __init__(self, problem: Problem, requested: str, petsc_options: dict,
                 entries: OptionEntries):
        self.problem = problem
        self.requested = requested
        self.petsc_options = petsc_options
        self.entries = entries
        self.name, self.reason = choose_linear_solver(problem, requested)
        self.ksp: PETSc.KSP | None = None
        self.krylov = False             # our Newton sets the KSP's rtol per solve
        self._own = False
        self.reuse = False              # keep the AMG hierarchy across solves (cg-gamg, own KSP)
        self.iterations = 0             # Krylov iterations of the last solve (all its tries)
        self.setups = 0                 # preconditioner set-ups so far
        self._setup_iterations: int | None = None   # CG iterations right after the last set-up
        entries.insert(self.options())

    def options(self) -> dict:
        """The KSP options of this linear solver, the scene's petsc_options over them."""
        return {**KSP_OPTIONS[self.name], **self.petsc_options}

    def create_ksp(self) -> None:
        """Our own KSP, from the options entered."""
        self._own = True
        self._attach(self._new_ksp())

    def adopt(self, ksp: PETSc.KSP) -> None:
        """The KSP of a PETSc SNES (which sets its tolerances itself)."""
        self._attach(ksp)

    def _attach(self, ksp: PETSc.KSP) -> None:
        self.ksp = ksp
        if self.name.startswith("cg-"):
            self.problem.A.setNearNullSpace(rigid_body_modes(self.problem))
        # Krylov solvers get Eisenstat-Walker tolerances unless the scene fixes ksp_rtol.
        self.krylov = (ksp.getType() != "preonly" and "ksp_rtol" not in self.petsc_options
                       and self._own)
        self.reuse = (self._own and ksp.getPC().getType() == "gamg"
                      and "ksp_reuse_preconditioner" not in self.petsc_options)
        self._setup_iterations = None

    def _new_ksp(self) -> PETSc.KSP:
        ksp = PETSc.KSP().create(self.problem.comm)
        ksp.setOptionsPrefix(self.entries.prefix)
        ksp.setOperators(self.problem.A)
        ksp.setFromOptions()
        return ksp

    def refused(self, err: PETSc.Error) -> ValueError:
        """The error for options PETSc would not take (raised before any solve)."""
        return ValueError(f"solver.petsc_options / linear_solver: PETSc refused the options "
                          f"{_fmt_options(self.options())} (PETSc error {err.ierr}: "
                          f"{_petsc_message(err)})")

    # -- per solve -------------------------------------------------------------------------------
    def set_forcing(self, eta: float) -> None:
        """The relative tolerance of the next Krylov solve (no-op for factorisations)."""
        if self.krylov:
            self.ksp.setTolerances(rtol=eta)

    def solve(self, r: PETSc.Vec, d: PETSc.Vec) -> bool:
        """d = −J⁻¹ r with the operator assembled in ``problem.A``; whether the KSP converged
        (r is left as it was)."""
        r.scale(-1.0)
        try:
            fresh = not self.reuse or self._setup_iterations is None or self._stale()
            ok = self._solve_once(r, d, fresh)
            self.iterations = self.ksp.getIterationNumber()
            if (not ok and not fresh and self.ksp.getConvergedReason()
                    != PETSc.KSP.ConvergedReason.DIVERGED_INDEFINITE_MAT):
                # the kept hierarchy no longer fits the tangent: set it up again and repeat
                # (an indefinite matrix is the matrix's doing: switch_to_direct's case)
                fresh = True
                ok = self._solve_once(r, d, fresh)
                self.iterations += self.ksp.getIterationNumber()
            if fresh:
                self._setup_iterations = self.ksp.getIterationNumber() if ok else None
        finally:
            r.scale(-1.0)
        return ok

    def _solve_once(self, r: PETSc.Vec, d: PETSc.Vec, fresh: bool) -> bool:
        """One KSP solve, its preconditioner set up from the current matrix (``fresh``) or kept."""
        if self.reuse:
            self.ksp.getPC().setReusePreconditioner(not fresh)
        self.setups += fresh
        try:
            self.ksp.solve(r, d)
            return self.ksp.getConvergedReason() > 0
        except PETSc.Error:
            return False

    def _stale(self) -> bool:
        """The kept hierarchy needed too many more CG iterations than right after its set-up."""
        return self.iterations > REUSE_GROWTH * self._setup_iterations + REUSE_SLACK

    def failure(self) -> str:
        """The linear solver and PETSc's name of why its last solve stopped."""
        code = self.ksp.getConvergedReason()
        names = {v: k for k, v in vars(PETSc.KSP.ConvergedReason).items() if isinstance(v, int)}
        return f"{self.name}: {names.get(code, code)}"

    def switch_to_direct(self, projected: bool = False) -> bool:
        """"auto" picked CG and an exact tangent was indefinite (CG breaks down), or CG broke
        down on a projected tangent (``projected``; the matrix is PSD there, so only a
        breakdown, not a slow solve, says the preconditioner is indefinite): from now on this
        solver factorises (LDLᵀ handles indefinite tangents; projecting every such iteration
        would converge only linearly where elements stay indefinite, e.g. active muscle). False
        where the rule does not apply."""
        if self.requested != "auto" or not self.name.startswith("cg-"):
            return False
        if projected and self.ksp.getConvergedReason() not in BREAKDOWNS:
            return False
        reason = self.failure()
        self.name = DIRECT_FALLBACK
        self.reason += (f"; switched to {DIRECT_FALLBACK}: {reason} on "
                        f"{'a projected' if projected else 'an exact'} tangent")
        self.ksp.setType("preonly")
        pc = self.ksp.getPC()
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")
        self.ksp.setOperators(self.problem.A)
        self.krylov = self.reuse = False
        self.ksp.getPC().setReusePreconditioner(False)
        return True

    # -- across frames ---------------------------------------------------------------------------
    def new_frame(self) -> None:
        """Forget the set-up a resumed run could not rebuild from a checkpoint, by a new KSP for
        every Krylov solver of our own: GAMG reuses the AMG aggregation of the first tangent it
        saw (kept across frames it drifted u by 1e-13 against a resumed run, measured on a
        box), and a kept block-Jacobi ILU GMRES (the skin's) drifted u by 2e-13 a frame after
        a resume (tests/io/test_usd_export.py). Everything else stays: the matrix and its
        sparsity, the near-nullspace, the factorisations' KSP and their symbolic factorisation
        (a function of the sparsity alone; the numeric one is rebuilt from each tangent)."""
        if not self._own or self.ksp.getType() == "preonly":
            return
        # A new KSP: PCReset keeps enough of GAMG to differ from a new one by 4e-15 in u.
        self.entries.insert(self.options())
        self.ksp.destroy()
        self.ksp = self._new_ksp()
        self._setup_iterations = None

    def use(self, name: str) -> None:
        """Continue with linear solver ``name`` (a resumed run whose "auto" choice had switched
        to a factorisation): a KSP built as a new Solver set to ``name`` would build it."""
        if not self._own:
            raise ValueError(f"linear solver {self.name!r} of a PETSc SNES cannot become {name!r}")
        self.entries.release()          # the old KSP's entries, not yet read by a solve
        self.ksp.destroy()
        self.name = name
        self.reason += f"; {name}, restored from a checkpoint"
        self.entries.insert(self.options())
        self.create_ksp()


def rigid_body_modes(problem: Problem) -> PETSc.NullSpace:
    """Six rigid-body modes of the P1 displacement space (near-nullspace for AMG)."""
    coords = compat.petsc_vec(problem.u).duplicate()
    coords.setBlockSize(3)
    coords.setArray(problem.mesh.X[: problem.mesh.num_dofs_owned].ravel())
    return PETSc.NullSpace().createRigidBody(coords)


def _fmt_options(opts: dict) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in opts.items())


def _petsc_message(err: PETSc.Error) -> str:
    return {86: "unknown type name", 56: "no support for this operation",
            62: "invalid argument", 63: "argument out of range"}.get(err.ierr, "see PETSc's message above")
