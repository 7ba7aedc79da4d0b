"""Experiments, each one command: ``fem-skin study NAME --out DIR``, plus the demo and the benchmarks.

* ``registry.py``: the one list of studies (``fem-skin study`` and ``make figures`` read it);
* one subpackage per study, ``NAME/study.py`` its entry point ``run(out_dir, comm)`` beside its
  own helpers: ``models/``, ``accuracy/``, ``anchors/``, ``contact/``, ``contraction/``,
  ``fiber_fields/``, ``layering/``;
* ``common.py``: what several of them share (paths, the plotting backend, cases over ranks,
  writers, direct problems);
* ``demo.py`` (``fem-skin demo``), ``bench/`` (``fem-skin bench``) and ``figures.py`` (copies the
  figures of ``make figures`` into docs/).

Under mpirun the independent cases of a study are spread over the ranks (each case is solved on
MPI.COMM_SELF) and rank 0 writes the CSV, plots and renders. Importing this package imports no
study.
"""
