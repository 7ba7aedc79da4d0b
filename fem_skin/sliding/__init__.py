"""Skin sliding (I2 "Robust Skin Tracking"): kinematic surface sources, anchor updaters,
stiffness maps, anchor metrics and the skin state the ``skin`` effect drives."""
