"""The client SDK against real `mdssb serve` processes on loopback ports.

One service serves the whole package (started once, restarted by the live resume
test); the auth tests start a second one with tokens.
"""

from __future__ import annotations

import pytest
from mdssb_client import Client
from sdk_support import LIBRARY_SIZE, Service, upload

from mdssb import synthetic


@pytest.fixture(scope="session")
def service(tmp_path_factory):
    s = Service(tmp_path_factory.mktemp("client-service"))
    s.start()
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture(scope="session")
def client(service):
    with Client(service.url, retries=3, backoff=0.2) as c:
        yield c


@pytest.fixture(scope="session")
def library_job(client):
    """A library of a few synthetic expert extractions, built by a real job."""
    ids = [upload(client, e, operator="library-expert").id
           for e in synthetic.library(LIBRARY_SIZE, seed=11)]
    job = client.submit_job(params={"n_bootstrap": 0}, filter={"ids": ids})
    return client.wait_for_job(job, progress=False, timeout=120), ids


@pytest.fixture(scope="session")
def library_id(library_job):
    return library_job[0].library_id
