"""The blocking client's REST calls against a real service."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from mdssb_client import (
    Conflict,
    Extraction,
    JobFailed,
    Library,
    NotFound,
    Prevalence,
    Sweep,
    SweepScores,
    ValidationFailed,
)
from mdssb_client._flow import Request, json_request
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sdk_support import LIBRARY_SIZE, upload

from mdssb import synthetic

ROS2 = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(21, seed=7, duration_s=6)


def assert_same_samples(samples, e):
    for name in ("t", "position", "force", "torque"):
        got = np.asarray(getattr(samples, name))
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, getattr(e, name), err_msg=name)
    # The service stores quaternions normalised, to the last bit of the division.
    q = e.quaternion / np.linalg.norm(e.quaternion, axis=1)[:, None]
    np.testing.assert_allclose(np.asarray(samples.quaternion), q, rtol=0, atol=4e-16)


def test_health_readiness_and_teeth(client):
    assert client.health().status == "ok"
    assert client.ready().status == "ready"
    teeth = client.teeth()
    assert len(teeth) == 52 and {t.group for t in teeth} == {"incisor", "canine", "premolar",
                                                             "molar"}
    assert len(client.teeth(permanent=True)) == 32
    incisor = client.tooth(11)
    assert incisor.group == "incisor" and incisor.jaw == "upper" and incisor.permanent


@pytest.mark.parametrize("format", ["npz", "json"])
def test_an_upload_comes_back_bit_for_bit(client, recording, format):
    stored = upload(client, recording, operator=f"bits-{format}", format=format,
                    notes="a note")
    assert isinstance(stored, Extraction)
    assert stored.tooth == 21 and stored.group == "incisor" and stored.notes == "a note"
    assert stored.n_samples == len(recording.t) and stored.tooth_frame is not None
    assert client.extraction(stored.id) == stored
    as_arrays = client.samples(stored.id)
    assert isinstance(as_arrays.t, np.ndarray) and len(as_arrays) == len(recording.t)
    assert_same_samples(as_arrays, recording)
    as_lists = client.samples(stored.id, as_numpy=False)
    assert isinstance(as_lists.t, list)
    for name in ("t", "position", "quaternion", "force", "torque"):
        np.testing.assert_array_equal(np.asarray(getattr(as_lists, name)),
                                      getattr(as_arrays, name))


def test_plain_lists_upload_too(client, recording):
    e = recording
    stored = client.upload_extraction(
        tooth=e.tooth, operator="lists", operator_level="student", successful=False,
        specimen="jaw-1", t=e.t.tolist(), position=e.position.tolist(),
        quaternion=[tuple(q) for q in e.quaternion], force=e.force.tolist(),
        torque=e.torque.tolist(), format="json")
    assert stored.operator_level == "student" and stored.successful is False
    assert stored.tooth_frame is None
    assert_same_samples(client.samples(stored.id), e)


def test_a_csv_upload_comes_back_bit_for_bit(client, recording, tmp_path):
    e = recording
    rows = np.column_stack([e.t, e.position, e.quaternion, e.force, e.torque])
    path = tmp_path / "recording.csv"
    path.write_text("t,px,py,pz,qw,qx,qy,qz,fx,fy,fz,tx,ty,tz\n"
                    + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in rows))
    stored = client.upload_csv(path, tooth=21, operator="csv-op", operator_level="expert",
                               successful=True, specimen="jaw-9",
                               tooth_frame=e.tooth_frame, notes="from a file")
    assert stored.specimen == "jaw-9" and stored.notes == "from a file"
    assert stored.tooth_frame.position == list(e.tooth_frame["position"])
    assert_same_samples(client.samples(stored.id), e)


def test_an_mcap_upload_is_stored_as_its_pose_with_the_wrench_on_its_clock(client,
                                                                          recording,
                                                                          tmp_path):
    from service.ingest import parse_mcap
    from service.tools.rig import ros_messages

    messages = ros_messages(recording, wrench_hz=500.0)
    with Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        topics = {kind: w.add_connection(f"/{kind}", "geometry_msgs/msg/" + (
            "PoseStamped" if kind == "pose" else "WrenchStamped"), typestore=ROS2)
            for kind in messages}
        for ns, kind, payload in sorted((ns, kind, p) for kind, items in messages.items()
                                        for ns, p in items):
            w.write(topics[kind], ns, payload)
    path = tmp_path / "bag" / "bag.mcap"
    meta = {"tooth": 21, "operator": "mcap-op", "operator_level": "expert",
            "successful": True, "specimen": "jaw-ros"}
    stored = client.upload_mcap(path, **meta, pose_topic="/pose", frame_id="ft_sensor")
    want = parse_mcap(path.read_bytes(), {k: str(v).lower() for k, v in meta.items()})
    assert stored.n_samples == want.n_samples == len(recording.t)
    samples = client.samples(stored.id)
    for name, values in want.arrays().items():
        np.testing.assert_array_equal(np.asarray(getattr(samples, name)), values)
    with pytest.raises(ValidationFailed) as e:
        client.upload_mcap(path, **meta, wrench_topic="/pose")
    assert e.value.errors[0]["field"] == "wrench_topic"


def test_filters_and_pages(client):
    operator = f"pager-{uuid.uuid4().hex[:6]}"
    made = []
    for k, tooth in enumerate((11, 13, 36, 11, 21)):
        made.append(upload(client, synthetic.extraction(tooth, seed=k, duration_s=5),
                           operator=operator, successful=k != 3).id)
    listed = client.extractions(operator=operator, page_size=2)
    assert not isinstance(listed, list)  # an iterator, fetched page by page
    assert [e.id for e in listed] == made
    assert [e.id for e in client.extractions(operator=operator, tooth=11)] == made[0::3]
    assert [e.id for e in client.extractions(operator=operator, group="molar")] == [made[2]]
    assert [e.id for e in client.extractions(operator=operator, jaw="upper",
                                             successful=True)] == [made[0], made[1], made[4]]
    assert [e.id for e in client.extractions(operator=operator, successful=False,
                                             page_size=1)] == [made[3]]
    assert list(client.extractions(operator=operator, operator_level="student")) == []
    with pytest.raises(TypeError, match="unknown extraction filter"):
        client.extractions(oprator=operator)
    client.delete_extraction(made[0])
    with pytest.raises(NotFound):
        client.extraction(made[0])
    assert [e.id for e in client.extractions(operator=operator, page_size=3)] == made[1:]


def test_a_job_builds_a_library_and_its_tables(client, library_job, tmp_path):
    job, ids = library_job
    assert job.status == "succeeded" and job.progress == 1.0 and job.library_id
    assert job.filter == {"ids": ids, "operator_level": "expert", "successful": True}
    assert client.job(job.id).library_id == job.library_id
    assert job.id in {j.id for j in client.jobs(status="succeeded", page_size=1)}

    library = client.library(job.library_id)
    assert isinstance(library, Library) and library.job_id == job.id
    assert library.extraction_ids == ids and len(library.groups) == LIBRARY_SIZE
    assert library.primitives, "the synthetic library has primitives"
    for p in library.primitives:
        assert p.kind and p.labels and p.n_instances == len(p.instances) >= 2
        assert all(i.extraction_id in ids and i.end > i.start for i in p.instances)
    assert library.primitive(library.primitives[0].id) is library.primitives[0]
    summaries = {s.id: s for s in client.libraries(page_size=1)}
    assert summaries[library.id].n_primitives == len(library.primitives)

    prevalence = client.prevalence(library.id)
    assert isinstance(prevalence, Prevalence)
    assert prevalence.primitives == [p.id for p in library.primitives]
    assert np.shape(prevalence.values) == (len(prevalence.groups), len(prevalence.primitives))
    assert np.shape(prevalence.ci_low) == np.shape(prevalence.ci_high) == \
        np.shape(prevalence.values)
    group, first = prevalence.groups[0], prevalence.primitives[0]
    assert prevalence.value(group, first) == prevalence.values[0][0]
    occurrence = client.occurrence(library.id)
    assert occurrence.primitives == prevalence.primitives
    fourier = client.fourier(library.id)
    assert fourier.channels == ["rx", "ry", "rz"] and fourier.frequency_hz

    labels = client.labels(library.id, ids[0])
    assert labels.source == "training" and labels.extraction_id == ids[0]
    assert len(labels.segment_labels) == labels.n_samples // labels.l_seg
    assert all(span.end > span.start for span in labels.primitive_spans)
    new = upload(client, synthetic.extraction(11, seed=99, duration_s=5), operator="new")
    predicted = client.labels(library.id, new.id)
    assert predicted.source == "predicted" and len(predicted.segment_labels) == 5

    png = client.figure(library.id, "prevalence", tmp_path / "prevalence.png")
    assert png == tmp_path / "prevalence.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = client.figure(library.id, f"primitive-{first}", tmp_path / "p.svg")
    assert b"<svg" in svg.read_bytes()[:1000]


def test_a_sweep_scores_its_grid_and_draws_it(client, library_job, tmp_path):
    _, ids = library_job
    job = client.submit_sweep({"l_seg": [50, 100], "representation": ("shape", "spectrum")},
                              params={"n_bootstrap": 0}, filter={"ids": ids})
    assert job.kind == "sweep" and job.grid["l_seg"] == [50, 100]
    assert job.grid["representation"] == ["shape", "spectrum"] and job.grid["q"] == [0.5]
    done = client.wait_for_job(job, progress=False, timeout=120, poll_s=0.1)
    assert done.sweep_id and done.library_id is None and done.executor == "process"
    sweep = client.sweep(done.sweep_id)
    assert isinstance(sweep, Sweep) and sweep.job_id == job.id
    assert sweep.n_extractions == len(ids)
    assert [(r.l_seg, r.representation) for r in sweep.rows] == [
        (50, "shape"), (50, "spectrum"), (100, "shape"), (100, "spectrum")]
    assert all(0 <= r.explained <= 1 and r.stability is None for r in sweep.rows)
    assert done.sweep_id in {s.id for s in client.sweeps(page_size=1)}
    png = client.sweep_figure(done.sweep_id, tmp_path / "scores.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = client.sweep_figure(done.sweep_id, tmp_path / "scores.svg")
    assert b"<svg" in svg.read_bytes()[:1000]
    with pytest.raises(ValidationFailed) as refused:
        client.submit_sweep({"q": [2.0]})
    assert "q" in str(refused.value)
    with pytest.raises(ValidationFailed) as refused:
        client.submit_job(params={"representation": "phase"})
    assert refused.value.fields == ["params.representation"]
    assert "spectrum+level" in str(refused.value)


def test_sweep_rows_of_a_service_without_representations_read_as_shape():
    row = {"l_seg": 100, "m_sim": "auto", "q": 0.5, "m_sim_used": 0.01, "n_clusters": 3,
           "n_primitives": 1, "explained": 0.5}
    assert SweepScores.model_validate(row).representation == "shape"
    assert SweepScores.model_validate({**row, "representation": "spectrum"}
                                      ).representation == "spectrum"


def test_a_failing_job_raises_job_failed_with_the_servers_error(client):
    job = client.submit_job(params={"n_bootstrap": 0}, filter={"ids": ["no-such-extraction"]})
    assert job.status == "queued"
    with pytest.raises(JobFailed, match="no extraction matches") as caught:
        client.wait_for_job(job.id, progress=False, timeout=60, poll_s=0.1)
    assert caught.value.job.status == "failed" and caught.value.job.id == job.id
    assert "no extraction matches" in caught.value.job.error
    with pytest.raises(Conflict) as conflict:
        client.cancel_job(job.id)
    assert conflict.value.status == 409 and conflict.value.fields == ["job_id"]


def test_wait_for_job_draws_a_progress_bar(client, library_job, capsys):
    job = client.wait_for_job(library_job[0].id, poll_s=0.1)
    assert job.status == "succeeded"
    err = capsys.readouterr().err
    assert "[" + "#" * 30 + "] 100% succeeded" in err


def test_errors_carry_the_servers_problem(client, recording):
    with pytest.raises(NotFound) as missing:
        client.extraction("no-such-id")
    e = missing.value
    assert e.status == 404 and e.problem["status"] == 404 and e.fields == ["extraction_id"]
    assert "no extraction with id 'no-such-id'" in str(e)
    for call in (lambda: client.job("nope"), lambda: client.library("nope"),
                 lambda: client.tooth(19), lambda: client.session("nope")):
        with pytest.raises(NotFound):
            call()
    with pytest.raises(ValidationFailed) as bad:
        upload(client, recording, tooth=19)
    assert bad.value.status == 422 and bad.value.fields == ["tooth"]
    assert bad.value.errors[0]["detail"] and bad.value.problem["title"] == "Invalid request"
    with pytest.raises(ValidationFailed) as bad_job:
        client.submit_job(params={"l_seg": 1})
    assert bad_job.value.fields == ["params.l_seg"]


def test_a_resent_post_with_the_same_key_creates_nothing_new(client, recording):
    operator = f"resend-{uuid.uuid4().hex[:6]}"
    body = recording.to_dict() | {"operator": operator}
    key = {"Idempotency-Key": str(uuid.uuid4())}
    request = json_request("POST", "/v1/extractions", body, headers=key)
    parse = lambda r: Extraction.model_validate(r.json())  # noqa: E731
    first, again = client._send(request, parse), client._send(request, parse)
    assert first == again
    assert [e.id for e in client.extractions(operator=operator)] == [first.id]
    changed = json_request("POST", "/v1/extractions", body | {"tooth": 22}, headers=key)
    with pytest.raises(Conflict) as conflict:
        client._send(changed, parse)
    assert conflict.value.fields == ["Idempotency-Key"]
    # The SDK sends a new key with every call: two calls are two recordings.
    upload(client, recording, operator=operator)
    assert len(list(client.extractions(operator=operator))) == 2
    # And the key it is given, on every attempt.
    a = upload(client, recording, operator=operator, idempotency_key=key["Idempotency-Key"]
               + "-sdk")
    b = upload(client, recording, operator=operator, idempotency_key=key["Idempotency-Key"]
               + "-sdk")
    assert a.id == b.id and len(list(client.extractions(operator=operator))) == 3
    assert not a.replayed and b.replayed  # the second answer says it stored nothing new
    assert isinstance(request, Request)
