"""The client SDK against real `mdssb serve` processes on loopback ports.

One service serves the whole package (started once, restarted by the live resume
test); the auth tests start a second one with tokens.
"""

from __future__ import annotations

import pytest
from mdssb_client import Client
from sdk_support import LIBRARY_SIZE, Service, build_library


@pytest.fixture(scope="session")
def service(tmp_path_factory):
    with Service(tmp_path_factory.mktemp("client-service")) as s:
        yield s


@pytest.fixture(scope="session")
def client(service):
    with Client(service.url, retries=3, backoff=0.2) as c:
        yield c


@pytest.fixture(scope="session")
def library_job(client):
    """A library of a few synthetic expert extractions, built by a real job."""
    return build_library(client, LIBRARY_SIZE, seed=11, operator="library-expert")


@pytest.fixture(scope="session")
def library_id(library_job):
    return library_job[0].library_id
