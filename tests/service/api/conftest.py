"""Fixtures of the session tests: an expert library and a rig on the service's Zenoh."""

from __future__ import annotations

import pytest
from support import expert_library

from service.tools.rig import Rig


@pytest.fixture(scope="module")
def library_id(client):
    """A library of 24 synthetic expert extractions (modules with their own service
    define their own)."""
    return expert_library(client, n=24, seed=3)


@pytest.fixture(scope="module")
def rig(client):
    """A rig (`service.tools.rig.Rig`) connected to the service's first endpoint."""
    endpoint = client.get("/v1/live").json()["endpoints"][0]
    r = Rig(endpoint)
    yield r
    r.close()
