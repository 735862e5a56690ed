"""Fixtures of the export tests."""

from __future__ import annotations

import pytest
from export_helpers import TRANSFER_SETS, make_network

from agvtrack.nn import MLP


@pytest.fixture(params=TRANSFER_SETS, ids=lambda t: "-".join(t))
def network(request) -> MLP:
    return make_network(request.param)
