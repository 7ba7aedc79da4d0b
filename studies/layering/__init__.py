"""The layering study (``fem-skin study layering``): study.py, bone → muscle → skin in one
command."""
