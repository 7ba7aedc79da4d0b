"""fem_skin: a FEniCSx variational framework for skin, flesh and muscle simulation.

Data flows one way: scene (TOML) → effects (only those the scene names) → problem (their energies,
compiled once) → solver → frame loop → durable outputs (XDMF, stats JSON, PNG). The README's
Layout section maps each step to its package. Importing this package changes nothing global.
"""
import logging as _logging

__version__ = "0.1.0"
_logging.getLogger("fem_skin").addHandler(_logging.NullHandler())
