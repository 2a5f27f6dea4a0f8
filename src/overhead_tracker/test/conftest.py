"""Shared fixtures (test helpers are plain modules: arenas, scenes)."""

from __future__ import annotations

from arenas import make_arena
from overhead_tracker.arena import Arena
import pytest


@pytest.fixture
def arena() -> Arena:
    return make_arena()
