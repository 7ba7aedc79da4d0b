"""Test geometry for fem_skin.

``gmsh_shapes``: cached tetrahedral muscle/flesh shapes (box, cylinder, sphere, bicep, bipennate)
and ``load`` into numpy arrays. ``procedural``: analytic animated triangle surfaces for the
skin-sliding hard cases (rigid motion, folded sheet, bent tube, the raccoon limb, the LBS limb).
"""

from .gmsh_shapes import (MeshArrays, bicep, bipennate, box, cache_dir, cache_path, cylinder,
                          generate, load, sphere)
from .procedural import (AnimatedSurface, bent_tube, folded_sheet, intersecting_face_pairs,
                         lbs_limb, raccoon_limb, rigid_motion)

__all__ = ["MeshArrays", "bicep", "bipennate", "box", "cache_dir", "cache_path", "cylinder",
           "generate", "load", "sphere",
           "AnimatedSurface", "bent_tube", "folded_sheet", "intersecting_face_pairs",
           "lbs_limb", "raccoon_limb", "rigid_motion"]
