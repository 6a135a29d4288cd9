"""Bearer tokens with roles, and the loopback-only rule without them."""

import pytest
from fastapi.testclient import TestClient

from mdssb import synthetic
from service.app import create_app
from service.settings import Settings

TOKENS = "admin:a-secret,researcher:r-secret,student:s-secret"


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("auth"), workers=0, tokens=TOKENS)
    with TestClient(create_app(settings)) as client:
        yield client


def auth(token):
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def body():
    return synthetic.extraction(11, seed=2, duration_s=6).to_dict()


def test_no_or_unknown_token_is_401(secured):
    r = secured.get("/v1/teeth")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert r.headers["content-type"] == "application/problem+json"
    assert secured.get("/v1/teeth", headers=auth("wrong")).status_code == 401
    assert secured.get("/v1/teeth", headers={"Authorization": "Basic abc"}).status_code == 401
    assert secured.get("/healthz").status_code == 200  # probes need no token


@pytest.mark.parametrize("token", ["a-secret", "r-secret"])
def test_admins_and_researchers_upload_and_run_jobs(secured, body, token):
    assert secured.post("/v1/extractions", json=body, headers=auth(token)).status_code == 201
    assert secured.post("/v1/jobs", json={}, headers=auth(token)).status_code == 202
    assert secured.get("/v1/extractions", headers=auth(token)).status_code == 200


def test_students_read_reference_data_but_cannot_upload_or_run_jobs(secured, body):
    before = secured.get("/v1/extractions", headers=auth("a-secret")).json()["total"]
    assert secured.get("/v1/teeth/21", headers=auth("s-secret")).status_code == 200
    r = secured.post("/v1/extractions", json=body, headers=auth("s-secret"))
    assert r.status_code == 403 and r.json()["title"] == "Forbidden"
    assert secured.post("/v1/jobs", json={}, headers=auth("s-secret")).status_code == 403
    listed = secured.get("/v1/extractions", headers=auth("s-secret"))
    assert listed.status_code == 200
    assert secured.get("/v1/extractions", headers=auth("a-secret")).json()["total"] == before


def test_without_tokens_only_loopback_is_served(tmp_path):
    assert "loopback only" in Settings(data_dir=tmp_path, host="127.0.0.1").check_bind()
    with pytest.raises(SystemExit, match="refusing to bind 0.0.0.0"):
        Settings(data_dir=tmp_path, host="0.0.0.0").check_bind()
    assert Settings(data_dir=tmp_path, host="0.0.0.0", tokens=TOKENS).check_bind() is None
    with pytest.raises(ValueError, match="role:token"):
        Settings(data_dir=tmp_path, tokens="wizard:x")
