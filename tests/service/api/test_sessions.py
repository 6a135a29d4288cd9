"""Live sessions through REST and a real Zenoh client on loopback (in this process)."""

from __future__ import annotations

import json
import uuid

import numpy as np
import pytest
from support import wait_until

from mdssb import synthetic
from service.tools.rig import rows_of

PROBLEM = "application/problem+json"


def start(client, library_id, tooth=11, **extra) -> dict:
    r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": tooth,
                                          "student": "student-a", **extra})
    assert r.status_code == 201, r.text
    return r.json()


def windows_of(e, l_seg=100, fs=100.0) -> int:
    """Whole windows on the uniform grid of a recording (its last t may fall short)."""
    return (int(np.floor((e.t[-1] - e.t[0]) * fs + 1e-9)) + 1) // l_seg


def stored(client, session_id) -> dict:
    return client.get(f"/v1/sessions/{session_id}").json()["counts"]


def is_problem(r, status, field=None):
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == PROBLEM
    if field is not None:
        assert r.json()["errors"][0]["field"] == field, r.json()


def test_start_returns_the_keys_a_token_and_where_to_connect(client, library_id):
    s = start(client, library_id, tooth=21)
    assert s["samples_key"] == f"mdssb/sessions/{s['id']}/samples"
    assert s["labels_key"] == f"mdssb/sessions/{s['id']}/labels"
    assert s["feedback_key"] == f"mdssb/sessions/{s['id']}/feedback"
    assert s["group"] == "incisor" and s["state"] == "active" and s["last_seq"] is None
    assert len(s["token"]) >= 32
    assert all(e.startswith("tcp/127.0.0.1:") for e in s["endpoints"])
    got = client.get(f"/v1/sessions/{s['id']}").json()
    assert got["counts"]["stored"] == 0 and got["labels"]["segment_labels"] == []
    assert "token" not in got


@pytest.mark.parametrize(("body", "status", "field"), [
    ({"tooth": 11, "student": "x"}, 422, "library_id"),
    ({"library_id": "nope", "tooth": 11, "student": "x"}, 404, "library_id"),
    ({"library_id": None, "tooth": 19, "student": "x"}, 422, "tooth"),
    ({"library_id": None, "tooth": "11", "student": "x"}, 422, "tooth"),
    ({"library_id": None, "tooth": 11, "student": ""}, 422, "student"),
    ({"library_id": None, "tooth": 11, "student": "x", "lookahead_s": 0}, 422, "lookahead_s"),
    ({"library_id": None, "tooth": 11, "student": "x", "colour": 1}, 422, "colour"),
    ({"library_id": None, "tooth": 11, "student": "x",
      "tooth_frame": {"position": [0, 0, 0], "quaternion": [0, 0, 0, 0]}}, 422, "tooth_frame"),
])
def test_start_refuses_bad_input_naming_the_field(client, library_id, body, status, field):
    if "library_id" in body and body["library_id"] is None:
        body = {**body, "library_id": library_id}
    before = client.get("/v1/sessions").json()["total"]
    r = client.post("/v1/sessions", json=body)
    is_problem(r, status)
    assert field in json.dumps(r.json()["errors"])
    assert client.get("/v1/sessions").json()["total"] == before


def test_unknown_session_ids_answer_404(client):
    for method, path in (("get", "/v1/sessions/nope"), ("post", "/v1/sessions/nope/end"),
                         ("get", "/v1/sessions/nope/events")):
        is_problem(getattr(client, method)(path), 404, "session_id")


def test_a_streamed_session_is_labelled_stored_ended_and_promoted(client, library_id, rig):
    s = start(client, library_id, tooth=11)
    rig.listen(s["id"])
    e = synthetic.extraction(11, seed=7, duration_s=20.0)
    rows = rows_of(e)
    rig.stream(s["id"], rows, batch=10, speed=0)
    wait_until(lambda: stored(client, s["id"])["stored"] == len(rows))
    # Labels arrive as their look-ahead does, before the end.
    assert wait_until(lambda: [ev for _, ev in rig.events(s["id"]) if ev["type"] == "segment"])
    assert wait_until(lambda: rig.events(s["id"], "feedback"))
    ended = client.post(f"/v1/sessions/{s['id']}/end")
    assert ended.status_code == 200, ended.text
    out = ended.json()
    assert out["state"] == "ended" and out["last_seq"] == len(rows) - 1
    n_windows = windows_of(e)
    assert out["counts"]["segments"] == n_windows == len(out["labels"]["segment_labels"])
    assert out["counts"]["stored"] == len(rows) and out["counts"]["duplicates"] == 0
    assert rig.wait_for(s["id"], "ended")
    segments = [ev for _, ev in rig.events(s["id"]) if ev["type"] == "segment"]
    assert [ev["segment"] for ev in segments] == list(range(n_windows))
    assert [ev["cluster"] for ev in segments] == out["labels"]["segment_labels"]
    feedback = out["feedback"]
    assert feedback["group"] == "incisor" and feedback["summary"]
    # After the end: refused, and the state survives in the database.
    is_problem(client.post(f"/v1/sessions/{s['id']}/end"), 409, "session_id")
    again = client.get(f"/v1/sessions/{s['id']}").json()
    assert again["labels"] == out["labels"] and again["counts"] == out["counts"]

    promoted = client.post(f"/v1/sessions/{s['id']}/promote", json={"successful": True})
    assert promoted.status_code == 201, promoted.text
    extraction = promoted.json()
    assert extraction["n_samples"] == len(rows) and extraction["operator_level"] == "student"
    assert extraction["operator"] == "student-a" and extraction["tooth"] == 11
    samples = client.get(f"/v1/extractions/{extraction['id']}/samples").json()
    np.testing.assert_array_equal(samples["t"], e.t)
    np.testing.assert_allclose(samples["quaternion"], e.quaternion, rtol=0, atol=1e-15)
    is_problem(client.post(f"/v1/sessions/{s['id']}/promote", json={"successful": True}),
               409, "session_id")
    # The library labels the promoted recording in batch; live agrees on >= 95%.
    batch = client.get(f"/v1/libraries/{library_id}/extractions/{extraction['id']}/labels")
    batch_labels = batch.json()["segment_labels"]
    live = out["labels"]["segment_labels"]
    assert np.mean(np.asarray(live) == np.asarray(batch_labels[:len(live)])) >= 0.95


def test_hostile_traffic_leaves_a_good_session_intact(client, library_id, rig):
    good = start(client, library_id, tooth=16)
    rig.listen(good["id"])
    e = synthetic.extraction(16, seed=8, duration_s=10.0)
    rows = rows_of(e)
    half = len(rows) // 2
    spoilt = rows[half:half + 20].copy()
    spoilt[::2, 7] = np.nan  # every other row; the rig resends those below
    before = client.get("/v1/live").json()["stats"]
    for _ in range(3):
        rig.send(good["id"], b"\xde\xad\xbe\xef" * 7)             # garbage
        rig.send(good["id"], rows[:3].tobytes()[:-8])                # a wrong row width
        rig.send(good["id"], b'[{"seq": 1, "t": "soon"}]')           # a bad JSON item
    for _ in range(300):                                             # a flood of strangers
        rig.send(uuid.uuid4().hex, rows[:5].tobytes())
    rig.stream(good["id"], rows[:half], batch=10, speed=0)
    rig.send(good["id"], spoilt.tobytes())
    rig.stream(good["id"], rows[half - 50:], batch=10, speed=0)      # a replay from half-50
    wait_until(lambda: stored(client, good["id"])["stored"] == len(rows))
    counts = stored(client, good["id"])
    assert counts["rejected"] == 3 * 3 + 10
    assert counts["duplicates"] == 50 + 10 and counts["gaps"] == 0
    after = wait_until(lambda: (lambda st: st if st["unknown_session_messages"]
                                >= before["unknown_session_messages"] + 300 else None)(
        client.get("/v1/live").json()["stats"]))
    assert after["unreadable_messages"] - before["unreadable_messages"] == 9
    out = client.post(f"/v1/sessions/{good['id']}/end").json()
    assert out["counts"]["segments"] == windows_of(e)
    reasons = " ".join(" ".join(ev["reasons"]) for _, ev in rig.events(good["id"])
                       if ev["type"] == "rejected")
    assert "not a whole number of 120-byte" in reasons and "qy is not finite" in reasons
    assert "samples[0]: missing keys" in reasons
    promoted = client.post(f"/v1/sessions/{good['id']}/promote", json={"successful": False})
    assert promoted.status_code == 201 and promoted.json()["n_samples"] == len(rows)


def test_bad_rows_of_one_session_cost_no_good_row_of_another(client, library_id, rig):
    # The two sessions' messages alternate, so most ticks hold both: good rows are
    # checked for many sessions at once, and one NaN among them must not refuse any.
    good, spoilt = start(client, library_id, tooth=13), start(client, library_id, tooth=33)
    rig.listen(spoilt["id"])
    rows = rows_of(synthetic.extraction(13, seed=4, duration_s=6.0))
    bad = rows.copy()
    bad[5::40, 9] = np.nan  # one row in four messages: fx
    for lo in range(0, len(rows), 10):
        rig.send(good["id"], rows[lo:lo + 10].tobytes())
        rig.send(spoilt["id"], bad[lo:lo + 10].tobytes())
    refused = int(np.isnan(bad[:, 9]).sum())
    wait_until(lambda: stored(client, good["id"])["stored"] == len(rows)
               and stored(client, spoilt["id"])["stored"] == len(rows) - refused)
    assert stored(client, good["id"])["rejected"] == 0
    assert stored(client, spoilt["id"])["rejected"] == refused
    reasons = " ".join(" ".join(ev["reasons"]) for _, ev in rig.events(spoilt["id"])
                       if ev["type"] == "rejected")
    assert "seq 5: fx is not finite" in reasons


def test_gaps_are_reported_and_late_rows_kept(client, library_id, rig):
    s = start(client, library_id, tooth=36, lookahead_s=0.5)
    rig.listen(s["id"])
    rows = rows_of(synthetic.extraction(36, seed=9, duration_s=8.0))
    rig.stream(s["id"], rows[:300], batch=10, speed=0)
    rig.stream(s["id"], rows[320:], batch=10, speed=0)
    assert rig.wait_for(s["id"], "gap")
    gaps = [ev for _, ev in rig.events(s["id"]) if ev["type"] == "gap"]
    assert gaps == [{"type": "gap", "from_seq": 300, "to_seq": 319}]
    rig.stream(s["id"], rows[300:320], batch=10, speed=0)  # the missing rows, late
    wait_until(lambda: stored(client, s["id"])["stored"] == len(rows))
    counts = client.post(f"/v1/sessions/{s['id']}/end").json()["counts"]
    assert counts["gaps"] == 1 and counts["late"] == 20 and counts["missing"] == 0


def test_the_event_stream_carries_the_published_events(client, library_id, rig):
    s = start(client, library_id, tooth=44)
    rig.listen(s["id"])
    rig.stream(s["id"], rows_of(synthetic.extraction(44, seed=10, duration_s=6.0)), batch=20,
               speed=0)
    wait_until(lambda: stored(client, s["id"])["stored"] == 600)
    client.post(f"/v1/sessions/{s['id']}/end")
    assert rig.wait_for(s["id"], "ended")
    published = [ev for _, ev in rig.events(s["id"])]
    with client.stream("GET", f"/v1/sessions/{s['id']}/events") as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        text = "".join(r.iter_text())
    blocks = [b for b in text.split("\n\n") if b.strip()]
    streamed = [json.loads(line[5:]) for b in blocks for line in b.splitlines()
                if line.startswith("data:")]
    assert streamed == published
    ids = [line[3:].strip() for b in blocks for line in b.splitlines() if line.startswith("id:")]
    assert ids == [str(i) for i in range(len(published))]
    with client.stream("GET", f"/v1/sessions/{s['id']}/events",
                       headers={"Last-Event-ID": "3"}) as r:
        resumed = [json.loads(line[5:]) for line in "".join(r.iter_text()).splitlines()
                   if line.startswith("data:")]
    assert resumed == published[4:]


def test_the_listing_filters_and_pages(client, library_id):
    mine = [start(client, library_id, tooth=13, student="lister")["id"] for _ in range(3)]
    page = client.get("/v1/sessions", params={"student": "lister", "limit": 2}).json()
    assert page["total"] == 3 and [s["id"] for s in page["items"]] == mine[:2]
    client.post(f"/v1/sessions/{mine[0]}/end")
    ended = client.get("/v1/sessions", params={"student": "lister", "state": "ended"}).json()
    assert [s["id"] for s in ended["items"]] == mine[:1]


def test_a_retried_start_with_the_same_idempotency_key_gets_the_same_session(client,
                                                                             library_id):
    body = {"library_id": library_id, "tooth": 12, "student": "retrier"}
    key = {"Idempotency-Key": f"session-{uuid.uuid4()}"}
    first = client.post("/v1/sessions", json=body, headers=key)
    again = client.post("/v1/sessions", json=body, headers=key)
    assert first.status_code == again.status_code == 201, again.text
    assert again.json()["id"] == first.json()["id"]
    assert again.headers["idempotent-replayed"] == "true"
    assert again.json()["samples_key"] == first.json()["samples_key"]
    # Only the token's hash is kept, so a replay hands out a new one.
    assert len(again.json()["token"]) >= 32 and again.json()["token"] != first.json()["token"]
    is_problem(client.post("/v1/sessions", json={**body, "tooth": 13}, headers=key),
               409, "Idempotency-Key")
    listed = client.get("/v1/sessions", params={"student": "retrier"}).json()
    assert [s["id"] for s in listed["items"]] == [first.json()["id"]]


def test_a_library_stored_before_the_movement_table_still_gives_movement_feedback(
        client, rig, library_id):  # library_id: its expert uploads are this library's too
    from support import insert_library

    from service.jobs.compute import build_library
    from service.jobs.params import JobFilter, JobParams
    from service.store import queries
    from service.store.engine import transaction

    params = JobParams(n_bootstrap=0)
    with transaction(client.app.state.sessions) as session:
        ids = queries.matching_extraction_ids(session, JobFilter().model_dump())
        fields = build_library(queries.recordings(session, ids), params)
    expected = fields["prevalence"].pop("by_movement")  # as an older service stored it
    old_id = insert_library(client, fields, params, {})
    s = start(client, old_id, tooth=11)
    rig.listen(s["id"])
    e = synthetic.extraction(11, seed=8, duration_s=15.0)
    rig.stream(s["id"], rows_of(e), batch=10, speed=0)
    wait_until(lambda: stored(client, s["id"])["stored"] == len(e.t))
    feedback = client.post(f"/v1/sessions/{s['id']}/end").json()["feedback"]
    assert feedback["final"] and feedback["evidence"]
    row = expected["groups"].index("incisor")
    for m, kind in enumerate(expected["movements"]):
        # Made from the stored model by the same rule the job uses.
        assert feedback["experts"][kind]["value"] == pytest.approx(expected["values"][row][m])
