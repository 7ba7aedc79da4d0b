"""Experiments, each one command: ``fem-skin study NAME --out DIR``.

``STUDIES`` maps a name to ``run(out_dir, comm)``; under mpirun the independent cases of a
study are spread over the ranks (each case is solved on MPI.COMM_SELF) and rank 0 writes the
CSV, plots and renders.
"""
from studies import accuracy, anchors, contact, contraction, fiber_fields, layering, models

STUDIES = {
    "accuracy": accuracy.run,
    "anchors": anchors.run,
    "contact": contact.run,
    "contraction": contraction.run,
    "fiber_fields": fiber_fields.run,
    "layering": layering.run,
    "models": models.run,
}
