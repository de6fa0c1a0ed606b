"""World-test fixtures: where to put robots and boxes out of a test's way (tests/world_server/helpers.py)."""

from __future__ import annotations

import pytest

from tests.world_server.helpers import boxes_far, parked


@pytest.fixture
def parked_poses():
    """parked(n): n robots' poses along the south wall."""
    return parked


@pytest.fixture
def far_boxes():
    """boxes_far(): the boxes along the north wall."""
    return boxes_far
