"""Registry of constitutive models: name → module.

A model module (one per model, the paper's equation cited above ``psi``) provides

* ``NAME``, ``CITATION``;
* ``psi(kinematics, params)``: the energy density in UFL (tets and membranes alike);
* ``parameters(E, ν, dim, **extra) -> dict``: its constants from Young's modulus and Poisson
  ratio (and its own extra keys);
* ``needs_svd(dim)``: whether it reads signed singular values (per-cell SVD frames);
* ``PARAMETERS`` (optional): the extra scene keys of ``[[materials]]`` it takes, as
  ``Parameter`` entries; the scene schema is built from them, so a new model's keys are
  validated and listed (``fem-skin models``) without touching the scene code.

Adding a model is one module plus one entry in ``MODELS``; the patch and derivative tests
enumerate this registry.
"""
from __future__ import annotations

from forms import arap, biphasic, corotated, neohookean, snh, snh_log, stvk
from forms.parameters import Parameter

MODELS = {m.NAME: m for m in (snh, snh_log, neohookean, corotated, arap, stvk, biphasic)}


def get(name: str):
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"unknown material model {name!r}; known: {', '.join(sorted(MODELS))}") from None


def extra_parameters(name: str) -> dict[str, "Parameter"]:
    return dict(getattr(get(name), "PARAMETERS", {}))
