"""Simulator fixtures: every world is closed, even when a test fails."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from config import GraspdSettings, load_settings
from sim.world import SimWorld


@pytest.fixture(scope="session")
def settings() -> GraspdSettings:
    return load_settings(env={})


@pytest.fixture
def empty_world(settings: GraspdSettings) -> Iterator[SimWorld]:
    world = SimWorld(settings, "tiny")
    try:
        yield world
    finally:
        world.close()
