"""Shared fixtures. The helpers themselves live in ``tests/support/`` (scenes, elastic problems,
MPI cases, paths); the test folders mirror the source tree."""
from __future__ import annotations

import pytest

from tests.support.scenes import make_scene


@pytest.fixture
def scene_file(tmp_path):
    """scene_file({...}, name=...) -> path of the written scene TOML."""
    return lambda scene, name="scene", defaults=True: make_scene(tmp_path, scene, name, defaults)
