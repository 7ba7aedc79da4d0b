#!/usr/bin/env python3
"""Prints the SIMD features numpy dispatches to on this CPU, space-separated: the value of
``NPY_DISABLE_CPU_FEATURES`` that sends numpy's kernels down its baseline path instead.

CI runs the geometry tests a second time with that value (``make test-simd``), so every run
exercises two SIMD paths of the same machine and a decision that rests on round-off shows up as a
failure here rather than on a user's CPU (issue 17: an AVX-512 machine failed a fold test that
passed elsewhere). numpy refuses to disable a feature the CPU lacks, or one of its baseline, so
the list is what this CPU has among the dispatched ones: on AVX2 x86-64 it is
``SSSE3 SSE41 POPCNT SSE42 AVX F16C FMA3 AVX2``, on AVX-512 machines the AVX512 ones too.

``--check`` instead verifies that the variable took effect in this process (exit 1 if a feature
it names is still active), for the run that uses it.
"""
from __future__ import annotations

import os
import sys


def _umath():
    try:  # numpy >= 2 moved the core modules to numpy._core
        from numpy._core import _multiarray_umath as umath
    except ImportError:
        from numpy.core import _multiarray_umath as umath
    return umath


def dispatched_features() -> list[str]:
    """Features numpy dispatches to, that this CPU has and that are not numpy's baseline."""
    umath = _umath()
    active = umath.__cpu_features__
    baseline = set(umath.__cpu_baseline__)
    return [f for f in umath.__cpu_dispatch__ if active.get(f) and f not in baseline]


def main(argv: list[str]) -> int:
    if argv == ["--check"]:
        asked = os.environ.get("NPY_DISABLE_CPU_FEATURES", "").split()
        still = [f for f in asked if _umath().__cpu_features__.get(f)]
        if still:
            print(f"simd_features: NPY_DISABLE_CPU_FEATURES did not disable {' '.join(still)}", file=sys.stderr)
            return 1
        print(f"simd_features: numpy kernels without {' '.join(asked) or '(nothing to disable)'}")
        return 0
    if argv:
        print("usage: simd_features.py [--check]", file=sys.stderr)
        return 2
    print(" ".join(dispatched_features()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
