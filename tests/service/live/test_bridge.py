"""The bridge in this process, over a real database: where its models come from."""

from __future__ import annotations

from support import expert_library

from service.store.library_models import library_models


def test_sessions_take_their_models_from_the_shared_bounded_cache(client, monkeypatch):
    libraries = [expert_library(client, n=8, seed=seed) for seed in (8, 9, 10)]
    monkeypatch.setattr(library_models, "capacity", 2)
    for library_id in [*libraries, libraries[0]]:  # the first again, once it was dropped
        r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                              "student": "student-cache"})
        assert r.status_code == 201, r.text
        assert client.post(f"/v1/sessions/{r.json()['id']}/end").status_code == 200
    assert len(library_models) == 2
