"""Pure UFL math of fem_skin: kinematics, constitutive models, inertia and penalties.

Nothing here imports dolfinx: every function maps UFL expressions to UFL expressions, so the
same energy serves tetrahedra and triangles of a surface embedded in 3D.
"""
from forms.kinematics import Kinematics
from forms import models

__all__ = ["Kinematics", "models"]
