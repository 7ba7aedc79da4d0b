"""The solver, by job: ``options`` (what a scene may ask, the lists of choices; no PETSc),
``linear`` (which KSP solves the tangent systems, and when it changes), ``newton`` (``Solver``:
Newton with line search, convergence tests, forcing), ``snes`` (the PETSc SNES path)."""
