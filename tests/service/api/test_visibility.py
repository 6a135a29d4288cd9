"""What a student sees: the experts' extractions and the ones promoted from its own
sessions, no other student's, and no job (issue 13). Teachers see everything."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from support import insert_library, upload

from mdssb import synthetic
from service.app import create_app
from service.jobs.compute import build_library
from service.jobs.params import JobFilter, JobParams
from service.settings import Settings
from service.store import queries
from service.store.engine import transaction
from service.tools.rig import rows_of

TOKENS = "admin:a-secret,researcher:r-secret,student:s1-secret:ana,student:s2-secret:ben"
TEACHER, ANA, BEN = ({"Authorization": f"Bearer {t}"} for t in ("r-secret", "s1-secret",
                                                                "s2-secret"))


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("visibility"), workers=0,
                        tokens=TOKENS)
    with TestClient(create_app(settings)) as client:
        yield client


def promoted(client, library: str, student: dict, name: str, seed: int) -> str:
    """A session the student started and ended, its samples stored, then promoted by a
    teacher: the id of the student extraction it became."""
    r = client.post("/v1/sessions", headers=student,
                    json={"library_id": library, "tooth": 21, "student": name})
    assert r.status_code == 201, r.text
    session_id = r.json()["id"]
    assert client.post(f"/v1/sessions/{session_id}/end", headers=student).status_code == 200
    rows = rows_of(synthetic.extraction(21, seed=seed, duration_s=8.0))
    with transaction(client.app.state.sessions) as db:
        queries.add_live_session_chunks(db, [(session_id, rows)])
    r = client.post(f"/v1/sessions/{session_id}/promote", headers=TEACHER,
                    json={"successful": True})
    assert r.status_code == 201, r.text
    assert r.json()["operator_level"] == "student"
    return r.json()["id"]


@pytest.fixture(scope="module")
def world(secured):
    """Expert extractions, Ana's and Ben's promoted sessions, a student extraction a
    teacher uploaded, a library trained on all but the last, and a job."""
    experts = [upload(secured, json.dumps(e.to_dict()), TEACHER)["id"]
               for e in synthetic.library(10, seed=5)]
    experts_library = library_of(secured, experts)
    ana = promoted(secured, experts_library, ANA, "ana", 1)
    ben = promoted(secured, experts_library, BEN, "ben", 2)
    uploaded = synthetic.extraction(21, seed=3, duration_s=8.0).to_dict()
    uploaded.update(operator="carl", operator_level="student")
    carl = upload(secured, json.dumps(uploaded), TEACHER)["id"]
    trained = [*experts, ana, ben]
    job = secured.post("/v1/jobs", headers=TEACHER, json={}).json()["id"]
    return {"experts": experts, "ana": ana, "ben": ben, "carl": carl, "trained": trained,
            "library": library_of(secured, trained), "job": job}


def library_of(client, ids: list[str]) -> str:
    params = JobParams(n_bootstrap=0)
    with transaction(client.app.state.sessions) as db:
        fields = build_library(queries.recordings(db, ids), params)
    return insert_library(client, fields, params, JobFilter(ids=ids).model_dump())


def listed(client, headers, **params) -> tuple[set[str], int]:
    r = client.get("/v1/extractions", headers=headers, params={"limit": 1000, **params})
    assert r.status_code == 200, r.text
    return {e["id"] for e in r.json()["items"]}, r.json()["total"]


def is_404(r, field="extraction_id"):
    assert r.status_code == 404, r.text[:300]
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["errors"][0]["field"] == field


def test_a_student_lists_the_experts_and_its_own_promoted_sessions(secured, world):
    ids, total = listed(secured, ANA)
    assert ids == {*world["experts"], world["ana"]} and total == len(ids)
    assert listed(secured, ANA, level="student") == ({world["ana"]}, 1)
    assert listed(secured, BEN, level="student") == ({world["ben"]}, 1)
    assert listed(secured, ANA, operator="ben") == (set(), 0)
    everything, _ = listed(secured, TEACHER)
    assert {world["ana"], world["ben"], world["carl"]} <= everything


@pytest.mark.parametrize("suffix", ["", "/samples", "/samples?format=npz", "/features"])
def test_another_students_extraction_does_not_exist_for_a_student(secured, world, suffix):
    for other in ("ben", "carl"):
        r = secured.get(f"/v1/extractions/{world[other]}{suffix}", headers=ANA)
        is_404(r)
        unknown = secured.get(f"/v1/extractions/{'0' * 32}{suffix}", headers=ANA)
        assert r.json()["detail"].replace(world[other], "x") == \
            unknown.json()["detail"].replace("0" * 32, "x")
    assert secured.get(f"/v1/extractions/{world['ana']}{suffix}", headers=ANA
                       ).status_code == 200
    assert secured.get(f"/v1/extractions/{world['ben']}{suffix}", headers=TEACHER
                       ).status_code == 200


def test_library_routes_show_no_other_students_extraction(secured, world):
    base = f"/v1/libraries/{world['library']}"
    for other in ("ben", "carl"):  # a training extraction, and one labelled anew
        is_404(secured.get(f"{base}/extractions/{world[other]}/labels", headers=ANA))
        assert secured.get(f"{base}/extractions/{world[other]}/labels", headers=TEACHER
                           ).status_code == 200
    assert secured.get(f"{base}/extractions/{world['ana']}/labels", headers=ANA
                       ).json()["source"] == "training"
    index = world["trained"].index
    is_404(secured.get(f"{base}/figures/segmentation-{index(world['ben'])}", headers=ANA))
    r = secured.get(f"{base}/figures/segmentation-{index(world['ana'])}", headers=ANA)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert secured.get(f"{base}/figures/segmentation-{index(world['ben'])}", headers=TEACHER
                       ).status_code == 200
    assert secured.get(f"{base}/figures/segmentation-0", headers=ANA).status_code == 200


def test_a_library_shows_a_student_no_other_students_recording(secured, world):
    base = f"/v1/libraries/{world['library']}"
    mine, full = (secured.get(base, headers=h).json() for h in (ANA, TEACHER))
    ben = world["trained"].index(world["ben"])
    assert full["extraction_ids"] == world["trained"]
    assert mine["extraction_ids"] == [None if k == ben else x
                                      for k, x in enumerate(world["trained"])]

    def instances(library, pid=None):
        return [i for p in library["primitives"] if pid in (None, p["id"])
                for i in p["instances"]]

    assert not [i for i in instances(mine) if i["extraction_index"] == ben]
    assert instances(mine) == [i for i in instances(full) if i["extraction_index"] != ben]
    with_ben = {p["id"] for p in full["primitives"]
                if any(i["extraction_index"] == ben for i in p["instances"])}
    without = {p["id"] for p in full["primitives"]} - with_ben
    assert with_ben and without, "the fixture's library should have both kinds"

    def figure(name, headers):
        r = secured.get(f"{base}/figures/{name}.png", headers=headers)
        assert r.status_code == 200, r.text[:200]
        return r.content

    # Drawn on the same path from the same data, a figure is the same bytes: Ana's
    # differs from the teacher's exactly where Ben's instances were left out.
    for pid in sorted(with_ben)[:1]:
        assert figure(f"primitive-{pid}", ANA) != figure(f"primitive-{pid}", TEACHER)
    for pid in sorted(without)[:1]:
        assert figure(f"primitive-{pid}", ANA) == figure(f"primitive-{pid}", TEACHER)
    assert figure("library", ANA) != figure("library", TEACHER)


def test_a_student_has_no_jobs(secured, world):
    assert secured.get("/v1/jobs", headers=ANA).json() == {"items": [], "total": 0}
    assert secured.get("/v1/jobs", params={"status": "queued"}, headers=ANA
                       ).json()["total"] == 0
    is_404(secured.get(f"/v1/jobs/{world['job']}", headers=ANA), "job_id")
    assert secured.get(f"/v1/jobs/{world['job']}", headers=TEACHER).status_code == 200
    assert secured.get("/v1/jobs", headers=TEACHER).json()["total"] >= 1
