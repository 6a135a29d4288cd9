"""AsyncClient: the same calls as coroutines, lists as async iterators."""

from __future__ import annotations

import asyncio
import uuid

import numpy as np
import pytest
from mdssb_client import (
    AsyncClient,
    ConnectionFailed,
    JobFailed,
    Library,
    NotFound,
    SessionCreated,
    ValidationFailed,
)

from mdssb import synthetic
from service.live.transport import free_port


def test_the_main_flow_as_coroutines(service, library_id, tmp_path):
    operator = f"async-{uuid.uuid4().hex[:6]}"
    recordings = synthetic.library(6, seed=31)

    async def main():
        async with AsyncClient(service.url, retries=2, backoff=0.1) as c:
            assert (await c.health()).status == "ok"
            assert (await c.tooth(36)).group == "molar"
            # Concurrent uploads, each with its own Idempotency-Key.
            stored = await asyncio.gather(*(c.upload_extraction(
                tooth=e.tooth, operator=operator, operator_level="expert", successful=True,
                specimen=e.specimen, t=e.t, position=e.position, quaternion=e.quaternion,
                force=e.force, torque=e.torque, tooth_frame=e.tooth_frame,
                format="json" if k % 2 else "npz") for k, e in enumerate(recordings)))
            listed = [x async for x in c.extractions(operator=operator, page_size=4)]
            assert sorted(x.id for x in listed) == sorted(x.id for x in stored)
            samples = await c.samples(stored[0].id)
            np.testing.assert_array_equal(samples.t, recordings[0].t)
            np.testing.assert_array_equal(samples.torque, recordings[0].torque)

            job = await c.submit_job({"n_bootstrap": 0}, {"ids": [x.id for x in stored]})
            done = await c.wait_for_job(job, progress=False, timeout=120, poll_s=0.1)
            assert done.status == "succeeded" and done.id == job.id
            assert job.id in [j.id async for j in c.jobs(page_size=2)]
            library, prevalence, labels = await asyncio.gather(
                c.library(done.library_id), c.prevalence(done.library_id),
                c.labels(done.library_id, stored[0].id))
            assert isinstance(library, Library)
            assert sorted(library.extraction_ids) == sorted(x.id for x in stored)
            assert prevalence.primitives == [p.id for p in library.primitives]
            assert labels.source == "training"
            figure = await c.figure(library_id, "occurrence.png", tmp_path / "o.png")
            assert figure.read_bytes()[:4] == b"\x89PNG"

            failing = await c.submit_job({"n_bootstrap": 0}, {"ids": ["missing"]})
            with pytest.raises(JobFailed, match="no extraction matches"):
                await c.wait_for_job(failing, progress=False, timeout=60, poll_s=0.1)
            with pytest.raises(NotFound):
                await c.extraction("missing")
            with pytest.raises(ValidationFailed) as bad:
                await c.start_session(library_id, 19, "async-student")
            assert bad.value.fields == ["tooth"]
            session = await c.start_session(library_id, 21, "async-student")
            assert isinstance(session, SessionCreated) and session.endpoints
            assert (await c.session(session.id)).state == "active"
            assert [s.id async for s in c.sessions(student="async-student")] == [session.id]
            ended = await c.end_session(session.id)
            assert ended.state == "ended" and ended.counts.stored == 0
            assert (await c.live()).endpoints == [service.endpoint]

        async with AsyncClient(f"http://127.0.0.1:{free_port()}", retries=1,
                               backoff=0.05) as closed:
            with pytest.raises(ConnectionFailed) as caught:
                await closed.teeth()
            assert caught.value.attempts == 2

    asyncio.run(main())
