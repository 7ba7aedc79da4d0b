"""The contract between an effect and the simulation.

An effect is one energy (or a group of energies) a scene may ask for. Its class declares

* ``NAME`` and ``SCHEMA`` (a ``Table`` or ``ListOfTables`` of fem_skin.run.scene): the scene keys it
  accepts, validated with the scene before any work; ``check(scene, cfg, file)`` adds the
  cross-key checks a schema cannot state;
* ``ORDER``: when it is built relative to the others (lower first); rest-state maps before
  elasticity, the skin before elasticity (it provides the membrane reference normal);
* the handles it exports: public attributes, documented on the class, that tests, studies and
  later effects read through ``sim.effects[NAME]`` (never attributes on the build context).

``__init__(ctx, cfg)`` builds it: energies go to ``ctx.problem.add_energy`` (UFL) or
``add_python_term`` (numpy terms with their own gradient and Hessian). The methods below are the
only ways an effect takes part in a run; each default does nothing.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, ClassVar

if TYPE_CHECKING:
    from fem_skin.effects.context import BuildContext

# (u_local, du_local) -> largest admissible fraction of the step du (contact's CCD)
LineSearchFilter = Callable[[Any, Any], float]


class Effect:
    NAME: ClassVar[str]
    SCHEMA: ClassVar[Any]
    ORDER: ClassVar[int] = 100

    @classmethod
    def check(cls, scene, cfg, file: str) -> None:
        """Cross-key validation before any work (raise SceneError naming file and key)."""

    def __init__(self, ctx: "BuildContext", cfg):
        self.cfg = cfg

    # -- around each solve (every substep) -------------------------------------------------------
    def before_solve(self, t: float) -> None:
        """Move targets to time ``t`` (a load parameter in (0, 1] for static scenes)."""

    def after_solve(self, t: float) -> None:
        """React to the converged state (velocities, anchor updates)."""

    def after_frame(self, frame: int) -> None:
        """Once per completed frame, after its last substep (exports for the next layer)."""

    # -- what a run reports and writes -------------------------------------------------------------
    def output_fields(self) -> list:
        """dolfinx Functions written to the XDMF every frame."""
        return []

    def frame_stats(self) -> dict:
        """Merged into the frame's record in stats.json (nested dicts merge)."""
        return {}

    def finish(self, out_dir, frames_done: int) -> None:
        """At the end of a run (also a failed one): files next to the main outputs."""

    def output_files(self) -> list[str]:
        """The names (relative to the run's folder) ``finish`` writes: the run's manifest names
        them before they are written, so a later run may delete them and nothing else."""
        return []

    def line_search_filters(self) -> list[LineSearchFilter]:
        """Step-length limits applied before the energy line search (continuous collision)."""
        return []

    def prescribed_motions(self) -> list:
        """State outside u that each solve moves to a target inside Newton (contact's rigid
        bones; the protocol is in fem_skin.solver.newton, "Prescribed motions")."""
        return []

    def solve_accuracy(self) -> float | None:
        """A length the Newton updates must fall below before a solve may stop
        (``Solver.require_update_below``: the skin's anchors need it), or None."""
        return None

    # -- resume --------------------------------------------------------------------------------------
    def checkpoint(self) -> dict:
        """numpy arrays and plain values the next frame reads (anchors, velocities, counters)."""
        return {}

    def restore(self, state: dict) -> None:
        """Inverse of ``checkpoint``."""
