"""The contact study (``fem-skin study contact``): study.py, the bicep on its bones with contact
off and on."""
