"""The fiber-field study (``fem-skin study fiber_fields``): study.py, Laplace fibers on three
muscle architectures."""
