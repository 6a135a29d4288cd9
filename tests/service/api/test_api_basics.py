import socket

import pytest
from fastapi.testclient import TestClient

from mdssb import teeth
from service.app import create_app


def test_health_and_readiness(client):
    assert client.get("/healthz").json() == {"status": "ok", "detail": None}
    assert client.get("/readyz").status_code == 200
    # Ready means migrated and the Zenoh session open, listening where it says.
    assert client.app.state.readiness == {"migrations": True, "zenoh": True}
    assert client.app.state.live.is_open
    live = client.get("/v1/live").json()
    assert live["mode"] == "router" and live["endpoints"][0].startswith("tcp/127.0.0.1:")


def test_a_zenoh_port_in_use_stops_start_up_with_a_clear_error(settings):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        app = create_app(settings.model_copy(update={
            "zenoh_listen": f"tcp/127.0.0.1:{port}"}))
        with pytest.raises(RuntimeError, match="MDSSB_ZENOH_LISTEN.*could not open"):
            with TestClient(app):
                pass
    assert app.state.readiness["zenoh"] is False


def test_teeth_reference_data(client):
    page = client.get("/v1/teeth", params={"limit": 5, "offset": 2}).json()
    assert page["total"] == len(teeth.all_teeth())
    assert [t["fdi"] for t in page["items"]] == [13, 14, 15, 16, 17]
    one = client.get("/v1/teeth/21").json()
    assert one["group"] == "incisor" and one["movement"] == "twist" and one["jaw"] == "upper"
    assert client.get("/v1/teeth?permanent=false").json()["total"] == 20


@pytest.mark.parametrize("code", ["19", "09", "91", "ab"])
def test_unknown_teeth_are_problems(client, code):
    r = client.get(f"/v1/teeth/{code}")
    assert r.status_code == 404
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["errors"][0]["field"] == "fdi"


def test_unknown_route_and_bad_query_are_problems(client):
    r = client.get("/v1/nothing")
    assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"
    r = client.get("/v1/teeth", params={"limit": 0})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "limit"


def test_openapi_describes_problem_responses(client):
    doc = client.get("/openapi.json").json()
    assert "ProblemDetails" in doc["components"]["schemas"]
    responses = doc["paths"]["/v1/teeth/{fdi}"]["get"]["responses"]
    assert "404" in responses and "application/problem+json" in responses["404"]["content"]


@pytest.mark.parametrize(("body", "field", "detail"), [
    ({"params": {"m_sim": -1}}, "params.m_sim", 'must be a positive number or "auto"'),
    ({"params": {"m_sim": "fast"}}, "params.m_sim", 'must be a number or "auto"'),
    ({"params": {"n_shards": 0}}, "params.n_shards", 'must be an integer of at least 1 or "auto"'),
    ({"params": {"n_shards": 2.5}}, "params.n_shards", 'must be an integer or "auto"'),
    ({"kind": "sweep", "grid": {"m_sim": ["auto", -1e-3]}}, "grid.m_sim[1]",
     'must be a positive number or "auto"'),
])
def test_a_field_of_either_kind_is_named_as_written_with_one_readable_error(client, body,
                                                                            field, detail):
    # m_sim and n_shards are a number or "auto": pydantic names each member it tried
    # ("params.m_sim.constrained-float", "params.n_shards.function-before[...]").
    r = client.post("/v1/jobs", json=body)
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["errors"] == [{"field": field, "detail": detail}]
    assert r.json()["detail"] == f"{field}: {detail}"


def test_a_body_that_is_not_json_is_named_body(client):
    r = client.post("/v1/jobs", content=b"{nope", headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body"
