"""What the web view reads of live sessions: resuming a stream by query, each session's
glance in the listing, and the motion each segment event carries."""

from __future__ import annotations

import json
import threading
import time

import pytest
from support import wait_until

from mdssb import synthetic
from service.tools.rig import rows_of


def start(client, library_id, tooth=11, student="viewer") -> dict:
    r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": tooth,
                                          "student": student})
    assert r.status_code == 201, r.text
    return r.json()


def streamed(client, session_id, **kw) -> list[tuple[str | None, dict]]:
    """(id, event) of each event the stream gives, until it ends."""
    with client.stream("GET", f"/v1/sessions/{session_id}/events", **kw) as r:
        assert r.status_code == 200, r.read()
        text = "".join(r.iter_text())
    out = []
    for block in (b for b in text.split("\n\n") if b.strip()):
        fields = dict(line.split(":", 1) for line in block.splitlines() if ":" in line)
        out.append((fields["id"].strip() if "id" in fields else None,
                    json.loads(fields["data"])))
    return out


def labels(events):
    return [(i, e) for i, e in events if e["type"] != "feedback"]


@pytest.fixture(scope="module")
def ended_session(client, library_id, rig):
    s = start(client, library_id, tooth=44)
    rig.listen(s["id"])
    rig.stream(s["id"], rows_of(synthetic.extraction(44, seed=10, duration_s=8.0)), batch=20,
               speed=0)
    wait_until(lambda: client.get(f"/v1/sessions/{s['id']}").json()["counts"]["stored"] == 800)
    client.post(f"/v1/sessions/{s['id']}/end")
    assert rig.wait_for(s["id"], "ended")
    return s, [e for _, e in rig.events(s["id"])]


def test_the_query_resumes_like_the_header(client, ended_session):
    s, published = ended_session
    for k in (0, 3, len(published) - 2):
        resumed = labels(streamed(client, s["id"], params={"last_event_id": str(k)}))
        assert [e for _, e in resumed] == published[k + 1:]
        assert [i for i, _ in resumed] == [str(i) for i in range(k + 1, len(published))]


def test_the_header_wins_over_the_query(client, ended_session):
    s, published = ended_session
    resumed = labels(streamed(client, s["id"], params={"last_event_id": "1"},
                              headers={"Last-Event-ID": "5"}))
    assert [e for _, e in resumed] == published[6:]


@pytest.mark.parametrize("bad", ["x", "-1", ""])
def test_an_unreadable_id_starts_from_the_first_event(client, ended_session, bad):
    s, published = ended_session
    assert [e for _, e in labels(streamed(client, s["id"], params={"last_event_id": bad}))] \
        == published


def test_a_live_stream_resumed_by_query_gives_exactly_the_events_after_it(client, library_id,
                                                                           rig):
    s = start(client, library_id, tooth=21)
    rig.listen(s["id"])
    rows = rows_of(synthetic.extraction(21, seed=12, duration_s=8.0))
    rig.stream(s["id"], rows[:500], batch=20, speed=0)
    wait_until(lambda: client.get(f"/v1/sessions/{s['id']}").json()["counts"]["segments"] >= 3)
    # The rest comes, and the session ends, while the resumed stream is open.
    def finish():
        time.sleep(0.5)
        rig.stream(s["id"], rows[500:], batch=20, speed=0)
        wait_until(lambda: client.get(f"/v1/sessions/{s['id']}").json()["counts"]["stored"]
                   == len(rows))
        client.post(f"/v1/sessions/{s['id']}/end")

    thread = threading.Thread(target=finish)
    thread.start()
    try:
        resumed = streamed(client, s["id"], params={"last_event_id": "1"})
    finally:
        thread.join()
    assert rig.wait_for(s["id"], "ended")
    published = [e for _, e in rig.events(s["id"])]
    got = labels(resumed)
    assert [e for _, e in got] == published[2:]
    assert len({i for i, _ in got}) == len(got)  # no event twice
    assert any(e["type"] == "feedback" for _, e in resumed)


def test_segment_events_carry_the_motion_at_ten_hertz(client, ended_session):
    s, published = ended_session
    segments = [e for e in published if e["type"] == "segment"]
    assert segments
    for e in segments:
        assert {c: len(values) for c, values in e["motion"].items()} == {
            "rx": 10, "ry": 10, "rz": 10}
    stored = [e for _, e in labels(streamed(client, s["id"]))]
    assert stored == published  # the stored log keeps the motion


def test_the_listing_glances_at_each_active_session_labelled_here(client, library_id, rig):
    s = start(client, library_id, tooth=13, student="glanced")
    rig.stream(s["id"], rows_of(synthetic.extraction(13, seed=14, duration_s=13.0)), batch=20,
               speed=0)
    wait_until(lambda: (client.get(f"/v1/sessions/{s['id']}").json()["feedback"] or {})
               .get("evidence"))
    item, = client.get("/v1/sessions", params={"student": "glanced"}).json()["items"]
    glance = item["glance"]
    state = client.get(f"/v1/sessions/{s['id']}").json()
    assert glance["segments"] == state["counts"]["segments"] >= 10
    assert glance["seconds"] == pytest.approx(glance["segments"] * 1.0)
    primitives = state["labels"]["primitives"]
    assert glance["movement"] == (primitives[-1]["kind"] if primitives else None)
    assert glance["evidence"] is True
    assert glance["assessment"] == state["feedback"]["assessment"]
    assert glance["recommended"] == state["feedback"]["recommended"] is not None
    client.post(f"/v1/sessions/{s['id']}/end")
    item, = client.get("/v1/sessions", params={"student": "glanced"}).json()["items"]
    assert item["state"] == "ended" and item["glance"] is None
