"""The accuracy study (``fem-skin study accuracy``): study.py solves the problems per knob,
levels.py holds their mesh levels and reference constants, cook.py Cook's membrane (mesh, load,
plain-dolfinx reference), report.py the errors, plots and summary."""
