"""The one list of studies. ``fem-skin study NAME`` runs one, ``make figures`` runs them all.

A study NAME is the subpackage ``studies/NAME/``; its ``study.py`` opens with the question it
answers and how to read its plot, and holds ``run(out_dir, comm)`` (``run(out_dir, comm,
full=True)`` where it has a bigger variant). Adding a study takes its folder and its line here.
The study is imported only when it runs (a study imports dolfinx and its own helpers), so this
list costs nothing to read.

    python -m studies.registry      # NAME:RANKS per study, for the Makefile's figures target
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass


@dataclass(frozen=True)
class Study:
    name: str
    full: bool = False    # has a bigger variant, ``--full``
    ranks: int = 1        # the ranks ``make figures`` runs it on (its cases spread over them)


STUDIES = {s.name: s for s in (
    Study("models", full=True),
    Study("accuracy", full=True),
    Study("contraction", ranks=2),
    Study("fiber_fields", ranks=2),
    Study("anchors", full=True),
    Study("contact"),
    Study("layering"),
)}
WITH_FULL = tuple(n for n, s in STUDIES.items() if s.full)


def entry(name: str):
    """Study `name`'s ``run``, imported now."""
    return importlib.import_module(f"studies.{name}.study").run


if __name__ == "__main__":
    for s in STUDIES.values():
        print(f"{s.name}:{s.ranks}")
