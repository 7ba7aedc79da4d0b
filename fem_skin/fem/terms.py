"""The Python-layer term protocol: an energy written in numpy beside the UFL energies.

Projection springs (``fem_skin.sliding.springs``) and IPC contact (``fem_skin.contact.barrier``)
are such terms. ``Problem.add_python_term`` takes one; the solver then adds its energy to the
total, its gradient to the residual and its Hessian blocks to the Jacobian at every Newton
iterate, through the Problem's stencil methods (``add_stencil_forces``, ``add_element_matrices``,
``add_residual_blocks``, ``add_jacobian_blocks``), which keep Dirichlet rows intact.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from petsc4py import PETSc


class PythonTerm(Protocol):
    """An energy evaluated in numpy on the local displacement blocks (n_local_dofs, 3).

    ``problem`` is the ``fem_skin.fem.problem.Problem`` the term was added to (typed by name:
    problem.py imports this module)."""
    name: str

    def energy(self, u: np.ndarray) -> float: ...          # owned contribution on this rank
    def add_residual(self, problem, u: np.ndarray, b: np.ndarray) -> None: ...
    def add_jacobian(self, problem, u: np.ndarray, A: "PETSc.Mat") -> None: ...
