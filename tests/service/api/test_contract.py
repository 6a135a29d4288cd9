"""The OpenAPI document is the contract: schemathesis checks every operation against it.

All of schemathesis's phases (examples, coverage, fuzzing) and checks run, with one
exception: for POST /v1/extractions, sweep jobs (POST /v1/jobs) and sessions fed by
ROS 2 (POST /v1/sessions with ``ros``) the "schema-valid request accepted" check is left
out, because what JSON Schema cannot say is checked on arrival and refused with a 422
naming the field: for an extraction, arrays of equal length, strictly increasing t and
unit quaternions; for a sweep job, at most 200 grid points (the product of the three
axes' lengths); for a ROS key, that it is not under ``mdssb/`` and ends where its
pattern's ``$`` says (Python's regex ``$``, which schemathesis generates from, also
takes a last newline, which is not a key).
"""

import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from service.app import create_app
from service.settings import Settings

# Alone, after the others (Makefile, test): under pytest-xdist Schemathesis hands its
# operations to the workers as one test instead of one per operation.
pytestmark = pytest.mark.alone

# The schema is read when the module is collected, so the app exists from then on; the
# fixture below runs its lifespan (migrations) around the tests and removes its folder.
_FOLDER = Path(tempfile.mkdtemp(prefix="mdssb-contract-"))
app = create_app(Settings(data_dir=_FOLDER, workers=0, max_body_bytes=2_000_000))
# Without tokens the service answers requests to loopback only: not to schemathesis's
# default Host (testserver).
schema = schemathesis.openapi.from_asgi("/openapi.json", app, headers={"host": "127.0.0.1"})
schema.config.update(base_url="http://127.0.0.1")


@pytest.fixture(scope="module", autouse=True)
def running_app():
    with TestClient(app):
        yield
    shutil.rmtree(_FOLDER, ignore_errors=True)


def test_every_phase_is_enabled():
    phases = schema.config.phases
    assert phases.examples.enabled and phases.coverage.enabled and phases.fuzzing.enabled


@schema.parametrize()
# Derandomised: the same cases on every run, so a red CI is a real change, not luck.
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
def test_every_operation_keeps_its_contract(case):
    excluded = []
    sweep = isinstance(case.body, dict) and case.body.get("kind") == "sweep"
    ros = isinstance(case.body, dict) and case.body.get("ros") is not None
    if (case.method, case.path) == ("POST", "/v1/extractions") or (
            (case.method, case.path) == ("POST", "/v1/jobs") and sweep) or (
            (case.method, case.path) == ("POST", "/v1/sessions") and ros):
        excluded = [positive_data_acceptance]
    case.call_and_validate(excluded_checks=excluded)
