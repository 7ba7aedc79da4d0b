"""The README's Python examples run as written and print what the README says they print, and
its solver example takes as many Newton iterations as dolfinx's own NewtonSolver on the same
problem (the obvious way to write a solve is the fast one).

A Python block's trailing comment lines are its output, one comment line per printed line:
words must match exactly, numbers to 6 significant digits (floats the README rounds).
"""
from __future__ import annotations

import contextlib
import io
import math
import re

import numpy as np
import pytest
from dolfinx import fem

from studies.bench.plain_dolfinx import newton_solver, snh_residual
from tests.support.paths import ROOT

README = ROOT / "README.md"
FLOAT_RTOL = 1e-6


def python_blocks(text: str) -> list[tuple[str, list[str]]]:
    """(code, expected output lines) of every ```python block of ``text``."""
    blocks = []
    for body in re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M):
        lines = body.rstrip("\n").split("\n")
        expected = []
        while lines and lines[-1].startswith("# "):
            expected.insert(0, lines.pop()[2:])
        blocks.append(("\n".join(lines) + "\n", expected))
    return blocks


def _token_matches(got: str, want: str) -> bool:
    if got == want:
        return True
    try:
        g, w = float(got), float(want)
    except ValueError:
        return False
    return math.isclose(g, w, rel_tol=FLOAT_RTOL, abs_tol=0.0)


def output_matches(got: list[str], want: list[str]) -> bool:
    if len(got) != len(want):
        return False
    for g, w in zip(got, want):
        gt, wt = g.split(), w.split()
        if len(gt) != len(wt) or not all(_token_matches(a, b) for a, b in zip(gt, wt)):
            return False
    return True


def _run(code: str) -> tuple[dict, list[str]]:
    namespace = {"__name__": "__readme__"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), namespace)
    return namespace, out.getvalue().splitlines()


@pytest.fixture(scope="module")
def readme_runs():
    blocks = python_blocks(README.read_text())
    assert blocks, "README.md has no ```python block"
    return [(code, expected, *_run(code)) for code, expected in blocks]


def test_every_python_block_prints_what_the_readme_shows(readme_runs):
    for code, expected, _, printed in readme_runs:
        assert expected, f"a README Python block shows no output:\n{code}"
        assert output_matches(printed, expected), (printed, expected)


def test_the_output_check_sees_a_changed_word_or_number():
    """The comparison itself: a different count, word or digit fails; round-off passes."""
    want = ["6 CONVERGED residual energy 1178.706"]
    assert output_matches(["6 CONVERGED residual energy 1178.7060001"], want)
    for wrong in ("7 CONVERGED residual energy 1178.706", "6 CONVERGED update energy 1178.706",
                  "6 CONVERGED residual energy 1178.716", "6 CONVERGED residual energy"):
        assert not output_matches([wrong], want), wrong
    assert not output_matches([], want)


def test_the_solver_example_takes_plain_newtons_iterations(readme_runs):
    """The README's solve (a Problem and a Solver as the example builds them) against dolfinx's
    NewtonSolver with LU on the example's own mesh, material and boundary conditions: the same
    Newton iterations and the same solution to the solvers' tolerance."""
    runs = [ns for _, _, ns, _ in readme_runs if "stats" in ns and "problem" in ns]
    assert runs, "no README block builds `problem` and `stats`"
    for ns in runs:
        problem, stats = ns["problem"], ns["stats"]
        (material,) = problem.materials
        assert material.model == "snh"
        u = fem.Function(problem.V)
        plain = newton_solver(problem.mesh, u, snh_residual(u, material.youngs_modulus,
                                                            material.poisson_ratio),
                              problem.bcs, "lu")
        iterations, converged = plain.solve(u)
        assert converged
        assert stats.iterations == iterations
        scale = np.abs(u.x.array).max()
        assert np.abs(problem.u.x.array - u.x.array).max() <= 1e-8 * scale
