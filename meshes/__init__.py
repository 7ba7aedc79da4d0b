"""Test geometry for fem_skin.

``gmsh_shapes``: cached tetrahedral muscle/flesh shapes (box, cylinder, sphere, bicep, bipennate)
and ``load`` into numpy arrays. ``procedural``: analytic animated triangle surfaces for the
skin-sliding hard cases (folded sheet, bent tube, rigid motion, the raccoon limb).
"""

from .gmsh_shapes import (MeshArrays, bicep, bipennate, box, cache_dir, cache_path, cylinder,
                          generate, load, sphere)

__all__ = ["MeshArrays", "bicep", "bipennate", "box", "cache_dir", "cache_path", "cylinder",
           "generate", "load", "sphere"]
