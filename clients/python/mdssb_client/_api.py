"""Every call of the REST API, written once for `Client` and `AsyncClient`.

Each method builds its request(s) and the parsing of the answer as a flow (see
`mdssb_client._flow`) and hands it to the transport: ``_drive`` (the result; a coroutine
on `AsyncClient`) or ``_iterate`` (an iterator; an async iterator on `AsyncClient`).
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import quote

import httpx

from . import _encode
from ._flow import Flow, Item, Request, RetryPolicy, Sleep, exchange, json_request
from ._progress import ProgressBar
from .errors import ConnectionFailed, JobFailed, ServerError, WaitTimeout
from .models import (
    Extraction,
    Features,
    Fourier,
    Health,
    Job,
    Labels,
    Library,
    LibrarySummary,
    LiveStatus,
    Model,
    Occurrence,
    Page,
    Prevalence,
    Samples,
    SessionCreated,
    SessionState,
    SessionSummary,
    Sweep,
    SweepSummary,
    Tooth,
)

M = TypeVar("M", bound=Model)

#: The filters each list takes (keyword -> query parameter).
EXTRACTION_FILTERS = {"tooth": "tooth", "group": "group", "jaw": "jaw", "operator": "operator",
                      "level": "level", "operator_level": "level", "successful": "successful"}
JOB_FILTERS = {"status": "status"}
SESSION_FILTERS = {"state": "state", "student": "student", "library_id": "library_id",
                   "tooth": "tooth"}
FINAL_JOB_STATES = ("succeeded", "failed", "cancelled")


def _id(value) -> str:
    """An id as one path segment (ids are opaque strings)."""
    return quote(str(getattr(value, "id", value)), safe="")


def _model(cls: type[M]) -> Callable[[httpx.Response], M]:
    return lambda response: cls.model_validate(response.json())


def _uploaded(response: httpx.Response) -> Extraction:
    # A repeated Idempotency-Key is answered with the first answer and this header: the
    # recording was stored before, not now.
    replayed = response.headers.get("idempotent-replayed") == "true"
    return Extraction.model_validate({**response.json(), "replayed": replayed})


def _page(cls: type[M]) -> Callable[[httpx.Response], Page[M]]:
    return lambda response: Page[cls].model_validate(response.json())


def _nothing(response: httpx.Response) -> None:
    return None


def _filters(allowed: dict[str, str], given: dict[str, Any], what: str) -> dict[str, Any]:
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        # The service ignores query parameters it does not know: a misspelt filter
        # would silently list everything.
        raise TypeError(f"unknown {what} filter(s) {unknown}; choose from {sorted(allowed)}")
    return {allowed[k]: v for k, v in given.items() if v is not None}


def _key(idempotency_key: str | None) -> dict[str, str]:
    # One key per logical call, sent unchanged on each of its retries.
    return {"Idempotency-Key": idempotency_key or str(uuid.uuid4())}


class API:
    """The calls of the MDSSB REST API (the service's ``docs/api.md``). See `Client` for the
    parameters."""

    _policy: RetryPolicy

    # -- transport hooks ----------------------------------------------------------------

    def _drive(self, flow: Flow):
        raise NotImplementedError

    def _iterate(self, flow: Flow):
        raise NotImplementedError

    def _send(self, request: Request, parse: Callable[[httpx.Response], Any] = _nothing):
        return self._drive(exchange(request, self._policy, parse))

    def _get(self, path: str, cls: type[M], **params):
        params = {k: v for k, v in params.items() if v is not None}
        return self._send(Request("GET", path, params=params or None), _model(cls))

    def _list(self, path: str, cls: type[M], params: dict, page_size: int):
        # Checked here, at the call, not when the iterator is first used.
        if not 1 <= page_size <= 1000:
            raise ValueError(f"page_size must be 1..1000, got {page_size}")
        return self._iterate(self._pages(path, cls, params, page_size))

    def _pages(self, path: str, cls: type[M], params: dict, page_size: int) -> Flow:
        offset = 0
        while True:
            request = Request("GET", path, params={**params, "limit": page_size,
                                                   "offset": offset})
            page = yield from exchange(request, self._policy, _page(cls))
            for item in page.items:
                yield Item(item)
            offset += len(page.items)
            if not page.items or offset >= page.total:
                return

    # -- health -------------------------------------------------------------------------

    def health(self) -> Health:
        """``GET /healthz``: the process is up."""
        return self._get("/healthz", Health)

    def ready(self) -> Health:
        """``GET /readyz``: ``status`` ``"ready"`` once migrations ran and the Zenoh
        session is open.

        Raises
        ------
        ServerError
            503 while the service is starting (``.problem["detail"]`` says what it waits
            for), after the configured retries.
        """
        return self._get("/readyz", Health)

    def wait_until_ready(self, timeout: float = 60.0, poll_s: float = 0.2) -> Health:
        """Poll `ready` until the service is ready, also while it cannot be reached yet.

        Raises
        ------
        WaitTimeout
            Not ready within ``timeout`` seconds.
        """
        return self._drive(self._ready_flow(timeout, poll_s))

    def _ready_flow(self, timeout: float, poll_s: float) -> Flow:
        deadline = time.monotonic() + timeout
        once = RetryPolicy(retries=0)
        last = "unreachable"
        while True:
            try:
                health = yield from exchange(Request("GET", "/readyz", accept=(503,)), once,
                                             _model(Health))
                if health.status == "ready":
                    return health
                last = health.detail or health.status
            except (ConnectionFailed, ServerError) as exc:
                last = str(exc)
            if time.monotonic() >= deadline:
                raise WaitTimeout(f"the service was not ready within {timeout} s: {last}")
            yield Sleep(poll_s)

    # -- teeth ---------------------------------------------------------------------------

    def teeth(self, permanent: bool | None = None) -> list[Tooth]:
        """Every tooth's reference data (``permanent``: only permanent or deciduous)."""
        return self._drive(self._collect(self._pages(
            "/v1/teeth", Tooth, {} if permanent is None else {"permanent": permanent}, 1000)))

    @staticmethod
    def _collect(pages: Flow) -> Flow:
        items, value = [], None
        while True:
            try:
                step = pages.send(value)
            except StopIteration:
                return items
            if isinstance(step, Item):
                items.append(step.value)
                value = None
            else:
                value = yield step

    def tooth(self, fdi: int | str) -> Tooth:
        """One tooth by FDI code (`NotFound` for a code that is not a tooth)."""
        return self._get(f"/v1/teeth/{_id(fdi)}", Tooth)

    # -- extractions ---------------------------------------------------------------------

    def upload_extraction(self, *, tooth: int, operator: str, operator_level: str,
                          successful: bool, specimen: str, t, position, quaternion, force,
                          torque, tooth_frame=None, notes: str = "", format: str = "auto",
                          idempotency_key: str | None = None) -> Extraction:
        """Store a recording (``POST /v1/extractions``).

        Parameters
        ----------
        tooth : int
            FDI code.
        operator, operator_level, successful, specimen, notes
            Metadata; ``operator_level`` is ``"expert"`` or ``"student"``.
        t, position, quaternion, force, torque : array-like
            (T,) seconds, (T, 3) metres, (T, 4) ``w, x, y, z``, (T, 3) newtons, (T, 3)
            newton metres; numpy arrays or nested lists.
        tooth_frame : mapping or (position, quaternion), optional
            The tooth's pose in the sensor frame.
        format : {"auto", "npz", "json"}
            The body: an ``application/x-npz`` archive (``"auto"`` when numpy can be
            imported) or the columnar JSON. Both keep every float64 bit for bit.
        idempotency_key : str, optional
            Sent as ``Idempotency-Key``; a new uuid when not given.

        Returns
        -------
        Extraction
        """
        meta = _encode.metadata(tooth, operator, operator_level, successful, specimen, notes,
                                tooth_frame)
        arrays = {"t": t, "position": position, "quaternion": quaternion, "force": force,
                  "torque": torque}
        content, content_type = _encode.recording(meta, arrays, format)
        return self._send(Request("POST", "/v1/extractions", content=content,
                                  headers={"content-type": content_type,
                                           **_key(idempotency_key)}),
                          _uploaded)

    def upload_csv(self, path: str | os.PathLike, *, tooth: int, operator: str,
                   operator_level: str, successful: bool, specimen: str, tooth_frame=None,
                   notes: str = "", idempotency_key: str | None = None) -> Extraction:
        """Store a CSV recording (``text/csv``; header
        ``t,px,py,pz,qw,qx,qy,qz,fx,fy,fz,tx,ty,tz``), the metadata as query parameters.

        Write floats with ``repr`` (or ``%.17g``) to keep them bit for bit.
        """
        content = Path(path).read_bytes()
        meta = _encode.metadata(tooth, operator, operator_level, successful, specimen, notes,
                                tooth_frame)
        return self._send(Request("POST", "/v1/extractions", params=_encode.query(meta),
                                  content=content,
                                  headers={"content-type": "text/csv",
                                           **_key(idempotency_key)}),
                          _uploaded)

    def upload_mcap(self, path: str | os.PathLike, *, tooth: int, operator: str,
                    operator_level: str, successful: bool, specimen: str, tooth_frame=None,
                    notes: str = "", pose_topic: str | None = None,
                    wrench_topic: str | None = None, frame_id: str | None = None,
                    idempotency_key: str | None = None) -> Extraction:
        """Store a rosbag2 recording in one ``.mcap`` file (``application/x-mcap``).

        The service takes the pose topic (PoseStamped or TransformStamped) and the wrench
        topic (WrenchStamped), by default the one of each kind in the bag, and stores the
        pose with the wrench on the pose's clock; ``frame_id`` is the frame both must be
        in (by default the pose's). docs/ros2.md has the rules; a bag folder in SQLite
        storage is imported with ``mdssb import``.
        """
        content = Path(path).read_bytes()
        meta = _encode.metadata(tooth, operator, operator_level, successful, specimen, notes,
                                tooth_frame)
        options = {k: v for k, v in (("pose_topic", pose_topic), ("wrench_topic",
                                                                 wrench_topic),
                                     ("frame_id", frame_id)) if v is not None}
        return self._send(Request("POST", "/v1/extractions",
                                  params={**_encode.query(meta), **options}, content=content,
                                  headers={"content-type": "application/x-mcap",
                                           **_key(idempotency_key)}),
                          _uploaded)

    def extractions(self, *, page_size: int = 100, **filters):
        """Every stored extraction matching the filters, across pages.

        Filters: ``tooth``, ``group`` (incisor, canine, premolar, molar), ``jaw`` (upper,
        lower), ``operator``, ``level`` (or ``operator_level``: expert, student),
        ``successful``.
        """
        params = _filters(EXTRACTION_FILTERS, filters, "extraction")
        return self._list("/v1/extractions", Extraction, params, page_size)

    def extraction(self, extraction_id: str) -> Extraction:
        """One extraction's metadata."""
        return self._get(f"/v1/extractions/{_id(extraction_id)}", Extraction)

    def delete_extraction(self, extraction_id: str) -> None:
        """Delete an extraction (libraries built from it keep their results)."""
        return self._send(Request("DELETE", f"/v1/extractions/{_id(extraction_id)}",
                                  replayable=False))

    def samples(self, extraction_id: str, *, as_numpy: bool | None = None) -> Samples:
        """An extraction's samples, exactly as stored.

        ``as_numpy`` (default: when numpy can be imported) reads the binary answer into
        float64 arrays; otherwise the JSON columns as lists.
        """
        if as_numpy is None:
            as_numpy = _encode.numpy() is not None
        path = f"/v1/extractions/{_id(extraction_id)}/samples"
        if as_numpy and _encode.numpy() is None:
            raise ImportError("as_numpy=True needs numpy: pip install numpy")
        if as_numpy:
            return self._send(Request("GET", path, params={"format": "npz"}),
                              lambda r: Samples(**_encode.samples_from_npz(r.content)))
        return self._get(path, Samples)

    def features(self, extraction_id: str, channels=None) -> Features:
        """An extraction's preprocessed features (default channels rx, ry, rz)."""
        if channels is not None and not isinstance(channels, str):
            channels = ",".join(channels)
        return self._get(f"/v1/extractions/{_id(extraction_id)}/features", Features,
                         channels=channels)

    # -- jobs ------------------------------------------------------------------------------

    def submit_job(self, params: dict | None = None, filter: dict | None = None, *,
                   idempotency_key: str | None = None) -> Job:
        """Queue an MDSSB run (``POST /v1/jobs``, 202).

        Parameters
        ----------
        params : dict, optional
            e.g. ``{"l_seg": 100, "m_sim": "auto", "q": 0.5, "n_bootstrap": 0}``;
            ``"representation"`` is what the clustering compares of each segment:
            ``"shape"`` (the paper, the default), ``"spectrum"``, ``"shape+level"`` or
            ``"spectrum+level"`` (the service's docs/algorithm.md says when to choose which).
        filter : dict, optional
            Which extractions, e.g. ``{"operator_level": "expert", "successful": True}`` or
            ``{"ids": [...]}``; the default is the service's (successful expert ones).
        """
        return self._submit({}, params, filter, idempotency_key)

    def submit_sweep(self, grid: dict, params: dict | None = None, filter: dict | None = None,
                     *, idempotency_key: str | None = None) -> Job:
        """Queue a parameter sweep (``POST /v1/jobs`` with kind sweep, 202).

        Parameters
        ----------
        grid : dict
            The values to try, e.g. ``{"l_seg": [50, 100], "m_sim": ["auto", 0.01],
            "q": [0.3, 0.5], "representation": ["shape", "spectrum"]}`` (their product;
            at most 200 points; ``representation`` defaults to ``["shape"]``). Each row
            of the `Sweep` names its ``representation``.
        params : dict, optional
            What holds at every point; ``n_bootstrap`` sets the resamples behind each
            point's ``stability``.
        filter : dict, optional
            Which extractions, as for `submit_job`.

        Returns
        -------
        Job
            Once it has succeeded, ``sweep_id`` names its `Sweep`.
        """
        return self._submit({"kind": "sweep", "grid": _encode.plain(dict(grid))}, params,
                            filter, idempotency_key)

    def _submit(self, body: dict[str, Any], params, filter, idempotency_key) -> Job:
        if params is not None:
            body["params"] = _encode.plain(dict(params))
        if filter is not None:
            body["filter"] = _encode.plain(dict(filter))
        return self._send(json_request("POST", "/v1/jobs", body,
                                       headers=_key(idempotency_key)), _model(Job))

    def jobs(self, *, page_size: int = 100, **filters):
        """Every job, across pages; filter ``status``."""
        params = _filters(JOB_FILTERS, filters, "job")
        return self._list("/v1/jobs", Job, params, page_size)

    def job(self, job_id: str) -> Job:
        """A job's status, progress, error, attempts and (once succeeded) library id."""
        return self._get(f"/v1/jobs/{_id(job_id)}", Job)

    def cancel_job(self, job_id: str) -> Job:
        """Cancel a queued or running job (`Conflict` once it has finished)."""
        return self._send(Request("POST", f"/v1/jobs/{_id(job_id)}/cancel", replayable=False),
                          _model(Job))

    def wait_for_job(self, job_or_id, progress=True, timeout: float | None = None,
                     poll_s: float = 0.5) -> Job:
        """Poll a job until it finishes.

        Parameters
        ----------
        job_or_id : Job or str
        progress : bool or file-like
            Draw a progress bar on stderr (True), on this stream, or not at all (False).
        timeout : float, optional
            Seconds to wait at most; forever when None.
        poll_s : float
            Seconds between polls.

        Returns
        -------
        Job
            The succeeded job (``library_id`` names its library).

        Raises
        ------
        JobFailed
            The job failed or was cancelled; ``.job.error`` is the server's error text.
        WaitTimeout
            It had not finished within ``timeout``.
        """
        return self._drive(self._wait_flow(_id(job_or_id), progress, timeout, poll_s))

    def _wait_flow(self, job_id: str, progress, timeout, poll_s: float) -> Flow:
        bar = ProgressBar(f"job {job_id[:12]}", progress)
        deadline = None if timeout is None else time.monotonic() + timeout
        try:
            while True:
                job = yield from exchange(Request("GET", f"/v1/jobs/{job_id}"), self._policy,
                                          _model(Job))
                note = f"(attempt {job.attempts})" if job.attempts > 1 else ""
                bar.update(1.0 if job.status == "succeeded" else job.progress, job.status,
                           note)
                if job.status == "succeeded":
                    return job
                if job.status in FINAL_JOB_STATES:
                    raise JobFailed(job)
                wait = poll_s
                if deadline is not None:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise WaitTimeout(f"job {job_id} still {job.status} "
                                          f"({job.progress:.0%}) after {timeout} s")
                    wait = min(wait, left)
                yield Sleep(wait)
        finally:
            bar.close()

    # -- sweeps ----------------------------------------------------------------------------

    def sweeps(self, *, page_size: int = 100):
        """Every sweep, across pages (summaries; `sweep` has the rows)."""
        return self._list("/v1/sweeps", SweepSummary, {}, page_size)

    def sweep(self, sweep_id: str) -> Sweep:
        """A sweep: every grid point with its scores, in grid order."""
        return self._get(f"/v1/sweeps/{_id(sweep_id)}", Sweep)

    def sweep_figure(self, sweep_id: str, path: str | os.PathLike, *,
                     format: str | None = None) -> Path:
        """Write a sweep's scores figure (heatmaps over l_seg x m_sim, a row per q and,
        with several representations in the grid, per representation).

        The format is ``format``, else ``path``'s suffix (``.svg`` gives SVG), else PNG.
        """
        return self._write_figure(f"/v1/sweeps/{_id(sweep_id)}/figures/", "scores", path,
                                  format)

    # -- libraries -------------------------------------------------------------------------

    def libraries(self, *, page_size: int = 100):
        """Every library, across pages (summaries; `library` has the detail)."""
        return self._list("/v1/libraries", LibrarySummary, {}, page_size)

    def library(self, library_id: str) -> Library:
        """A library: parameters, clusters, and primitives with instances and mean curves."""
        return self._get(f"/v1/libraries/{_id(library_id)}", Library)

    def prevalence(self, library_id: str) -> Prevalence:
        """Per tooth group, the share of its samples each primitive explains."""
        return self._get(f"/v1/libraries/{_id(library_id)}/prevalence", Prevalence)

    def occurrence(self, library_id: str) -> Occurrence:
        """Per primitive, the share of its instances in each tooth group."""
        return self._get(f"/v1/libraries/{_id(library_id)}/occurrence", Occurrence)

    def fourier(self, library_id: str) -> Fourier:
        """The Fourier + KDE baseline per tooth group and channel."""
        return self._get(f"/v1/libraries/{_id(library_id)}/fourier", Fourier)

    def labels(self, library_id: str, extraction_id: str) -> Labels:
        """Segment labels and primitive spans of any stored extraction under a library."""
        return self._get(f"/v1/libraries/{_id(library_id)}/extractions/{_id(extraction_id)}"
                         "/labels", Labels)

    def figure(self, library_id: str, name: str, path: str | os.PathLike, *,
               format: str | None = None) -> Path:
        """Write a figure of a library to ``path``.

        ``name``: ``library``, ``primitive-<id>``, ``occurrence``, ``prevalence``,
        ``fourier`` or ``segmentation-<index>``, optionally with ``.png``/``.svg``.
        The format is the name's suffix, else ``format``, else ``path``'s suffix
        (``.svg`` gives SVG), else PNG.

        Returns
        -------
        pathlib.Path
            ``path``.
        """
        return self._write_figure(f"/v1/libraries/{_id(library_id)}/figures/", name, path,
                                  format)

    def _write_figure(self, prefix: str, name: str, path, format: str | None) -> Path:
        path = Path(path)
        params = None
        if "." not in name:
            fmt = format or ("svg" if path.suffix.lower() == ".svg" else "png")
            params = {"format": fmt}
        request = Request("GET", prefix + quote(name), params=params)

        def write(response: httpx.Response) -> Path:
            path.write_bytes(response.content)
            return path

        return self._send(request, write)

    # -- live sessions --------------------------------------------------------------------

    def start_session(self, library_id: str, tooth: int, student: str | None = None, *,
                      idempotency_key: str | None = None, **extra) -> SessionCreated:
        """Start a live session (``POST /v1/sessions``).

        ``student``: with a student token, None (the default): the session is the
        token's own student's, and another name is refused (`AuthError`, 403); a
        teacher's token names the student (`ValidationFailed` without one). ``extra``:
        ``tooth_frame``, ``lookahead_s`` (0.1-10 s, default 1) and ``ros``, for a rig on
        ROS 2: ``{"pose_key": ..., "wrench_key": ...}`` (and ``pose_type``,
        ``frame_id``), the keys Zenoh's ROS 2 bridge puts its topics on (docs/ros2.md).
        The answer holds the session's Zenoh keys, its token and the ``endpoints`` to
        connect to; `mdssb_client.StudentSession` does the streaming of a rig that sends
        sample rows.
        """
        body = {"library_id": library_id, "tooth": tooth}
        if student is not None:
            body["student"] = student
        for key, value in extra.items():
            body[key] = _encode.tooth_frame(value) if key == "tooth_frame" else \
                _encode.plain(value)
        return self._send(json_request("POST", "/v1/sessions", body,
                                       headers=_key(idempotency_key)), _model(SessionCreated))

    def sessions(self, *, page_size: int = 100, **filters):
        """Every live session the caller may see, across pages; filters ``state``,
        ``student``, ``library_id``, ``tooth``."""
        params = _filters(SESSION_FILTERS, filters, "session")
        return self._list("/v1/sessions", SessionSummary, params, page_size)

    def session(self, session_id: str) -> SessionState:
        """A session's state, counts, ``last_seq``, labels and latest feedback."""
        return self._get(f"/v1/sessions/{_id(session_id)}", SessionState)

    def end_session(self, session_id: str) -> SessionState:
        """End a session: the rest is labelled and the final state returned (`Conflict`
        if it has ended already)."""
        return self._send(Request("POST", f"/v1/sessions/{_id(session_id)}/end",
                                  replayable=False), _model(SessionState))

    def promote_session(self, session_id: str, **metadata) -> Extraction:
        """Keep an ended session as a student extraction; ``metadata``: ``successful``
        (required), ``specimen``, ``notes``."""
        return self._send(json_request("POST", f"/v1/sessions/{_id(session_id)}/promote",
                                       _encode.plain(metadata), replayable=False),
                          _model(Extraction))

    def live(self) -> LiveStatus:
        """``GET /v1/live``: the live bridge's mode, endpoints and counters."""
        return self._get("/v1/live", LiveStatus)
