"""Is a USD file sound? Opened with ``Usd.Stage.Open`` it must have no composition error, and every
validator usd-core ships (``pxr.UsdValidation``: stage metadata, geometry subsets and
encapsulation, shading, skeleton, physics, packaging, attribute types, composition) must report
no error. usd-core has neither usdview nor usdchecker, so these are what a TD's tools also run.
"""
from __future__ import annotations

from pxr import Usd, UsdValidation


def problems(path) -> list[str]:
    """'NAME: message (at sites)' for every composition error and every validation error (and
    warning) of the stage at ``path``; [] when it is sound."""
    stage = Usd.Stage.Open(str(path))
    out = [f"composition: {e.GetMessage()}" for e in stage.GetCompositionErrors()]
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    for err in UsdValidation.ValidationContext(validators).Validate(stage):
        if err.GetType() in (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn):
            sites = ", ".join(str(s.GetPrim().GetPath()) for s in err.GetSites() if s.IsPrim())
            out.append(f"{err.GetName()}: {err.GetMessage()}" + (f" (at {sites})" if sites else ""))
    return out
