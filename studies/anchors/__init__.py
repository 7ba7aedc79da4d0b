"""The anchor-update study (``fem-skin study anchors``): scenes.py builds the synthetic surfaces
with known leaves, study.py measures each update on them and runs the full scenes, report.py
draws the plot and the summary's tables."""
