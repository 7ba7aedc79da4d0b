"""Registry of constitutive models: name → module with ``parameters(E, ν, dim, **extra)``,
``psi(kinematics, params)``, ``needs_svd(dim)``, ``CITATION``."""
from forms import arap, biphasic, corotated, neohookean, snh, snh_log, stvk

MODELS = {m.NAME: m for m in (snh, snh_log, neohookean, corotated, arap, stvk, biphasic)}


def get(name: str):
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"unknown material model {name!r}; known: {', '.join(sorted(MODELS))}") from None
