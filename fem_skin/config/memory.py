"""Whether a mesh a scene asks for can fit in this machine's memory, known before anything is
allocated: a typo such as ``n = [300, 300, 300]`` or ``n_triangles = 1e9`` must be a clear error,
not a MemoryError traceback or the kernel's out-of-memory kill minutes later.

Estimates are lower bounds of what a run holds, so a refusal is certain. Measured on this project's
machine (Debian 12, a static grid box, CG + GAMG): 82,944 tets peak 128 MB above 10,368 tets, 1.8 kB per
tet; the bound is 500 B. A skin triangle holds at least its share of the membrane tangent (about
63 nonzeros per vertex at 12 bytes, half a vertex per triangle: 380 B) plus its anchors and
springs; the bound is 700 B, plus 24 B per vertex and kinematic frame.
"""
from __future__ import annotations

import os

BYTES_PER_TET = 500
BYTES_PER_TRIANGLE = 700            # without the kinematic frames (counted apart)
BYTES_PER_FRAME_VERTEX = 24         # one float64 position per vertex per kinematic frame


def available_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (Linux), else free physical pages; None when unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_fits(needed: float, what: str) -> None:
    """ValueError (the caller names the key) when at least ``needed`` bytes exceed the memory
    available now."""
    have = available_bytes()
    if have is not None and needed > have:
        raise ValueError(f"{what} needs at least {needed / 2**30:.1f} GiB of memory; "
                         f"{have / 2**30:.1f} GiB are available")
