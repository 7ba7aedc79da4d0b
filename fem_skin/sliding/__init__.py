"""Skin sliding (I2 "Robust Skin Tracking"): the skin's state (``skin.Skin``, which the ``skin``
effect drives) and its parts: kinematic surface sources, stiffness maps, projection springs,
anchors and their updates (``anchors``, ``anchor_updates``, ``reseat``), and anchor metrics
(``metrics``, ``frame_metrics``). Nothing here imports ``fem_skin.effects``."""
