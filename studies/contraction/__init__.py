"""The contraction study (``fem-skin study contraction``): study.py, active-strain contraction of
the muscle scenes against the closed form 1 − a."""
