"""A model's own scene key (besides youngs_modulus and poisson_ratio), declared by the model."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Parameter:
    doc: str
    required: bool = False
    low: float | None = None          # numbers: exclusive lower bound
    choices: tuple | None = None      # strings: the allowed values
    default: object = None
