"""fem_skin: a FEniCSx variational framework for skin, flesh and muscle simulation.

Data flows one way: scene (TOML) → problem (the energies the scene names, compiled once) →
SNES solver → Python-layer terms (springs, anchors) → outputs (XDMF, stats JSON, PNG).
"""
import logging as _logging
import os as _os

_os.environ.pop("PETSC_DIR", None) if _os.environ.get("PETSC_DIR", "").strip() == "" else None
__version__ = "0.1.0"
_logging.getLogger("fem_skin").addHandler(_logging.NullHandler())
