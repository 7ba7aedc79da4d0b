"""The models study (``fem-skin study models``): study.py runs every constitutive model on the same
homogeneous problems, report.py draws its plots and writes its summary."""
