"""Shared fixtures: the rendered room (built once per test session, about 2 s)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def world():
    from epihome.world import RoomWorld

    with RoomWorld() as w:
        yield w
