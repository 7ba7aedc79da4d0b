"""Muscle: fiber direction fields on a tet mesh (``fibers``: Laplace, axis, painted), the
input of the ``activation`` effect's active strain along the fibers."""
