"""Sealed live payloads (docs/live.md, "Sealed payloads"): the format, its test vectors in
both implementations, and a service with tokens that refuses what is not sealed for the
session, over real Zenoh on loopback."""

from __future__ import annotations

import hashlib
import re
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from fastapi.testclient import TestClient
from mdssb_client.sealing import SealedKey
from mdssb_client.sealing import SealError as ClientSealError
from support import expert_library, wait_until

from mdssb import synthetic
from service.app import create_app
from service.live.sealing import OVERHEAD, Seal, SealError, derive_key
from service.live.transport import zenoh_config
from service.live.wire import encode_rows, session_key
from service.settings import Settings
from service.tools.rig import Rig, ros_messages, rows_of

DOC = Path(__file__).resolve().parents[3] / "docs" / "live.md"
TOKEN = "a-session-token"
SESSION = "5b0c8f0e-6f0e-4d53-9a47-1f2ad4a3c1de"


def digest(token: str) -> bytes:
    return hashlib.sha256(token.encode()).digest()


def seal_of(kind: str, token: str = TOKEN, session: str = SESSION) -> Seal:
    return Seal(session_key(session, kind), digest(token))


# -- the format -----------------------------------------------------------------------------


def test_what_one_side_seals_the_other_opens_in_both_directions():
    rows = encode_rows(np.arange(30.0).reshape(2, 15))
    for kind in ("samples", "labels", "feedback"):
        key = session_key(SESSION, kind)
        client = SealedKey(key, TOKEN)
        assert seal_of(kind).open(client.seal(rows)) == rows
        assert client.open(seal_of(kind).seal(rows)) == rows
        assert len(client.seal(rows)) == len(rows) + OVERHEAD


@pytest.mark.parametrize("other", [
    {"token": "another-token"}, {"session": "5b0c8f0e-6f0e-4d53-9a47-1f2ad4a3c1df"}])
def test_a_message_sealed_for_another_session_or_token_does_not_open(other):
    message = seal_of("samples", **other).seal(b"[]")
    with pytest.raises(SealError, match="does not verify"):
        seal_of("samples").open(message)


def test_a_message_sealed_for_one_direction_does_not_open_on_another():
    # The service's own labels, sent back to it as samples, are no samples.
    with pytest.raises(SealError, match="does not verify"):
        seal_of("samples").open(seal_of("labels").seal(b"[]"))


@pytest.mark.parametrize("where", [4, 11, 12, 23, 24, -1])  # counter, nonce, text, tag
def test_any_byte_changed_breaks_the_seal(where):
    message = bytearray(seal_of("samples").seal(encode_rows(np.zeros(15))))
    message[where] ^= 0x01
    with pytest.raises(SealError, match="does not verify"):
        seal_of("samples").open(bytes(message))


@pytest.mark.parametrize("message", [encode_rows(np.zeros(15)), b'{"seq": 0}', b"MDS\x01",
                                     b""])
def test_plain_or_truncated_payloads_are_refused_as_unsealed(message):
    with pytest.raises(SealError, match="not sealed|shorter"):
        seal_of("samples").open(message)
    with pytest.raises(ClientSealError):
        SealedKey(session_key(SESSION, "samples"), TOKEN).open(message)


def test_a_replayed_or_older_message_is_refused():
    sender, receiver = seal_of("samples"), seal_of("samples")
    first, second = sender.seal(b"1"), sender.seal(b"2")
    assert receiver.open(second) == b"2"
    for again in (second, first):
        with pytest.raises(SealError, match="replay"):
            receiver.open(again)
    client = SealedKey(session_key(SESSION, "labels"), TOKEN)
    message = seal_of("labels").seal(b"[]")
    client.open(message)
    with pytest.raises(ClientSealError, match="replays"):
        client.open(message)


def test_counters_keep_rising_when_a_second_sender_takes_over():
    # Two instances in turn publish one session's labels: the second knows nothing of
    # the first's counters, yet the receiver opens what it sends.
    receiver = SealedKey(session_key(SESSION, "labels"), TOKEN)
    for _ in range(3):
        receiver.open(seal_of("labels").seal(b"[]"))
        receiver.open(seal_of("labels").seal(b"[]"))
    many = seal_of("labels")
    counters = [int.from_bytes(many.seal(b"")[4:12], "big") for _ in range(1000)]
    assert counters == sorted(set(counters))


def _doc_vectors() -> dict[str, dict[str, str]]:
    text = DOC.read_text()
    section = text[text.index("**Test vectors.**"):]
    blocks = ["".join(b.split()) for b in re.findall(r"```\n(.*?)```", section, re.S)]
    return {
        "token": re.search(r"Token `([^`]+)`", section).group(1),
        "session": re.search(r"session\s+`([0-9a-f-]{36})`", section).group(1),
        "counter": int(re.search(r"counter `(\d+)`", section).group(1)),
        "nonce": bytes.fromhex(re.search(r"nonce `([0-9a-f]{24})`", section).group(1)),
        "digest": re.search(r"SHA-256 of the token: `([0-9a-f]{64})`", section).group(1),
        "keys": re.findall(r"key `([0-9a-f]{64})`", section),
        "samples": (bytes.fromhex(blocks[0]), bytes.fromhex(blocks[1])),
        "labels": (re.search(r"plain payload\s+`(\[.*?\])`", section, re.S).group(1)
                   .encode(), bytes.fromhex(blocks[2])),
    }


def test_the_documented_vectors_hold_for_the_service_and_the_sdk():
    v = _doc_vectors()
    assert hashlib.sha256(v["token"].encode()).hexdigest() == v["digest"]
    for kind, key in zip(("samples", "labels"), v["keys"], strict=True):
        key_expr = session_key(v["session"], kind)
        assert derive_key(bytes.fromhex(v["digest"]), key_expr).hex() == key
        plain, sealed = v[kind]
        seal = Seal(key_expr, bytes.fromhex(v["digest"]))
        assert seal.seal(plain, counter=v["counter"], nonce=v["nonce"]) == sealed
        assert Seal(key_expr, bytes.fromhex(v["digest"])).open(sealed) == plain
        assert SealedKey(key_expr, v["token"]).open(sealed) == plain
    # The samples vector is the row the document describes.
    row = np.frombuffer(v["samples"][0], "<f8")
    assert row.tolist() == [0, 0, 0.01, 0.02, 0.03, 1, 0, 0, 0, 0.5, -0.5, 2, 0.01, 0, -0.01]


# -- a service with tokens --------------------------------------------------------------------

TOKENS = "admin:sealing-admin,student:sealing-student"
ADMIN = {"Authorization": "Bearer sealing-admin"}


@pytest.fixture(scope="module")
def sealed_client(tmp_path_factory):
    data = tmp_path_factory.mktemp("sealed")
    settings = Settings(database_url=f"sqlite:///{data / 'mdssb.db'}", data_dir=data,
                        workers=0, tokens=TOKENS)
    with TestClient(create_app(settings), headers=ADMIN) as c:
        yield c


@pytest.fixture(scope="module")
def library_id(sealed_client):
    return expert_library(sealed_client, n=12, seed=4, headers=ADMIN)


@pytest.fixture(scope="module")
def endpoint(sealed_client):
    return sealed_client.get("/v1/live").json()["endpoints"][0]


def start(client, library_id, tooth=11) -> dict:
    r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": tooth,
                                          "student": "student-sealed"})
    assert r.status_code == 201, r.text
    return r.json()


def state(client, session_id) -> dict:
    return client.get(f"/v1/sessions/{session_id}").json()


def labelled_and_sealed(client, endpoint: str, s: dict, n: int, send) -> dict:
    """Stream a session with ``send(rig)``, wait for its ``n`` samples and end it: its
    rig opens segment events and an ``ended``, a peer without the token hears only
    ciphertext. The session's final state."""
    rig, spy = Rig(endpoint), Rig(endpoint)  # spy: a peer without the token
    try:
        rig.seal(s["id"], s["token"])
        rig.listen(s["id"])
        spy.listen(s["id"])
        send(rig)
        wait_until(lambda: state(client, s["id"])["counts"]["stored"] == n,
                   "every sample stored", timeout=30)
        client.post(f"/v1/sessions/{s['id']}/end")
        assert rig.wait_for(s["id"], "ended", timeout=10)
        assert any(e["type"] == "segment" for _, e in rig.events(s["id"]))
        # What the spy got is ciphertext: no JSON, no event names.
        heard = [p for key, got in spy.received.items() for _, p in got]
        assert heard and all(p.startswith(b"MDS\x01") and b"segment" not in p for p in heard)
    finally:
        rig.close()
        spy.close()
    return state(client, s["id"])


def test_a_sealed_session_is_labelled_and_answers_sealed(sealed_client, library_id, endpoint):
    s = start(sealed_client, library_id)
    assert s["sealing"] == "mdssb.sealed.v1"
    assert state(sealed_client, s["id"])["sealing"] == "mdssb.sealed.v1"
    rows = rows_of(synthetic.extraction(11, seed=5, duration_s=6))
    final = labelled_and_sealed(sealed_client, endpoint, s, len(rows), lambda rig: rig.stream(
        s["id"], rows, batch=50, speed=0))
    assert final["counts"]["rejected"] == 0 and final["counts"]["stored"] == len(rows)


def test_a_session_fed_by_ros_topics_on_a_sealed_service_answers_sealed(
        sealed_client, library_id, endpoint):
    """CDR from Zenoh's ROS 2 bridge carries no seal (docs/ros2.md): the samples are
    taken as they come; the labels and feedback are sealed with the session's token."""
    keys = {"pose": "sealed-rig/pose", "wrench": "sealed-rig/wrench"}
    r = sealed_client.post("/v1/sessions", json={
        "library_id": library_id, "tooth": 11, "student": "student-ros",
        "ros": {"pose_key": keys["pose"], "wrench_key": keys["wrench"]}})
    assert r.status_code == 201, r.text
    s = r.json()
    e = synthetic.extraction(11, seed=7, duration_s=6)
    final = labelled_and_sealed(sealed_client, endpoint, s, len(e.t), lambda rig: rig.stream_ros(
        keys, ros_messages(e, wrench_hz=500.0), speed=0))
    assert final["counts"]["rejected"] == 0


def test_unsealed_forged_and_replayed_samples_are_refused_and_never_stored(
        sealed_client, library_id, endpoint):
    s = start(sealed_client, library_id, tooth=21)
    rows = rows_of(synthetic.extraction(21, seed=6, duration_s=5))
    good = Seal(session_key(s["id"], "samples"), digest(s["token"]))
    forged = Seal(session_key(s["id"], "samples"), digest("guessed-token"))
    attacker = zenoh.open(zenoh_config("client", [], [endpoint]))
    rig = Rig(endpoint)
    try:
        first = good.seal(encode_rows(rows[:100]))
        rig.publisher(s["id"])
        attacker_pub = attacker.declare_publisher(session_key(s["id"], "samples"))
        wait_until(lambda: attacker_pub.matching_status.matching, "the attacker matched", 10)
        rig.publisher(s["id"]).put(first)
        wait_until(lambda: state(sealed_client, s["id"])["counts"]["stored"] == 100,
                   "the sealed rows stored", timeout=20)
        # 2,000 junk rows and a seq of 1e12 in the clear; the same sealed with a wrong
        # token; and the student's own first message again.
        junk = np.tile(rows[:1], (2000, 1))
        junk[:, 0] = np.arange(200, 2200)
        far = rows[100:101].copy()
        far[0, 0] = 1e12
        for payload in (encode_rows(junk), encode_rows(far), forged.seal(encode_rows(junk)),
                        first):
            attacker_pub.put(payload)
        rig.publisher(s["id"]).put(good.seal(encode_rows(rows[100:])))
        wait_until(lambda: state(sealed_client, s["id"])["counts"]["rejected"] >= 4,
                   "the refusals counted", timeout=20)
        wait_until(lambda: state(sealed_client, s["id"])["counts"]["stored"] == len(rows),
                   "the rest stored", timeout=20)
    finally:
        attacker.close()
        rig.close()
    ended = sealed_client.post(f"/v1/sessions/{s['id']}/end").json()
    counts = ended["counts"]
    assert counts["stored"] == len(rows) and counts["rejected"] == 4
    assert counts["missing"] == 0 and counts["duplicates"] == 0
    assert ended["last_seq"] == len(rows) - 1
    rejected = [e for e in sealed_client.get(f"/v1/sessions/{s['id']}/events")
                .iter_lines() if e.startswith("data:") and "rejected" in e]
    reasons = " ".join(rejected)
    assert "not sealed" in reasons and "does not verify" in reasons and "replay" in reasons
    live = sealed_client.get("/v1/live").json()["stats"]
    assert live["unsealed_messages"] >= 4


def test_a_repeated_start_gives_a_token_whose_keys_the_running_session_opens(
        sealed_client, library_id, endpoint):
    body = {"library_id": library_id, "tooth": 11, "student": "student-retry"}
    key = {"Idempotency-Key": "sealed-retry-1"}
    first = sealed_client.post("/v1/sessions", json=body, headers=key).json()
    again = sealed_client.post("/v1/sessions", json=body, headers=key).json()
    assert again["id"] == first["id"] and again["token"] != first["token"]
    rows = rows_of(synthetic.extraction(11, seed=9, duration_s=5))
    rig = Rig(endpoint)
    try:
        rig.seal(first["id"], again["token"])
        rig.stream(first["id"], rows, batch=50, speed=0)
        wait_until(lambda: state(sealed_client, first["id"])["counts"]["stored"] == len(rows),
                   "rows sealed with the new token stored", timeout=20)
    finally:
        rig.close()
    time.sleep(0.1)
    assert state(sealed_client, first["id"])["counts"]["rejected"] == 0


def test_a_token_another_instance_handed_out_is_taken_when_its_seal_comes(
        sealed_client, library_id, endpoint):
    # A repeated start answered by another instance stores a new token hash that this
    # one, which labels the session, was never told of.
    from service.store import queries
    from service.store.engine import transaction

    s = start(sealed_client, library_id)
    new_token = "a-token-another-instance-gave"
    with transaction(sealed_client.app.state.sessions) as db:
        queries.get_live_session(db, s["id"]).token_hash = digest(new_token).hex()
    rows = rows_of(synthetic.extraction(11, seed=10, duration_s=5))
    rig = Rig(endpoint)
    try:
        rig.seal(s["id"], new_token)
        rig.stream(s["id"], rows, batch=50, speed=0)
        wait_until(lambda: state(sealed_client, s["id"])["counts"]["stored"] == len(rows),
                   "rows sealed with the new token stored", timeout=20)
    finally:
        rig.close()
    assert state(sealed_client, s["id"])["counts"]["rejected"] == 0

