"""The two transports of the API: `Client` (blocking) and `AsyncClient` (asyncio).

Both carry out the same flows (`mdssb_client._api`); only sending and sleeping differ.
"""

from __future__ import annotations

import asyncio
import time

import httpx

from ._api import API
from ._flow import Flow, Item, Request, RetryPolicy, Send, Sleep
from ._version import __version__


def _http_options(base_url: str, token: str | None, timeout: float) -> dict:
    headers = {"user-agent": f"mdssb-client/{__version__}", "accept":
               "application/json, application/problem+json;q=0.9, */*;q=0.1"}
    if token:
        headers["authorization"] = f"Bearer {token}"
    return {"base_url": base_url.rstrip("/"), "headers": headers, "timeout": timeout}


def _request_options(request: Request) -> dict:
    return {"method": request.method, "url": request.path, "params": request.params,
            "content": request.content, "headers": request.headers}


class _Transport(API):
    _http_class: type

    def __init__(self, base_url: str, token: str | None = None, *, timeout: float = 30.0,
                 retries: int = 3, backoff: float = 0.5):
        if retries < 0 or backoff < 0:
            raise ValueError("retries and backoff must not be negative")
        self.base_url, self.token = base_url.rstrip("/"), token
        self._policy = RetryPolicy(retries=retries, backoff=backoff)
        self._http = self._http_class(**_http_options(base_url, token, timeout))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.base_url!r})"


class Client(_Transport):
    """A blocking client of the MDSSB service.

    Parameters
    ----------
    base_url : str
        e.g. ``http://127.0.0.1:8000``.
    token : str, optional
        Bearer token (``MDSSB_TOKENS`` on the service); none for a loopback service
        without tokens.
    timeout : float
        Seconds per request (connect, read, write, pool each).
    retries : int
        Resends after a failed attempt: connection errors, 429 (honouring
        ``Retry-After``) and 5xx, with exponential backoff.
    backoff : float
        Seconds before the first resend, doubled for each further one.

    Examples
    --------
    >>> with Client("http://127.0.0.1:8000") as client:        # doctest: +SKIP
    ...     job = client.wait_for_job(client.submit_job({"n_bootstrap": 0}))
    ...     library = client.library(job.library_id)
    """

    _http_class = httpx.Client

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def _step(self, step):
        if isinstance(step, Send):
            try:
                return self._http.request(**_request_options(step.request))
            except httpx.TransportError as exc:
                return exc
        if isinstance(step, Sleep):
            time.sleep(step.seconds)
            return None
        raise TypeError(f"unexpected step {step!r}")

    def _drive(self, flow: Flow):
        value = None
        while True:
            try:
                step = flow.send(value)
            except StopIteration as stop:
                return stop.value
            value = self._step(step)

    def _iterate(self, flow: Flow):
        value = None
        while True:
            try:
                step = flow.send(value)
            except StopIteration:
                return
            if isinstance(step, Item):
                yield step.value
                value = None
            else:
                value = self._step(step)


class AsyncClient(_Transport):
    """The same calls as `Client`, as coroutines; lists are async iterators.

    ``async with AsyncClient(url) as client: job = await client.job(job_id)``;
    ``async for e in client.extractions(tooth=11): ...``. The parameters are those of
    `Client`.
    """

    _http_class = httpx.AsyncClient

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Close the connection pool."""
        await self._http.aclose()

    close = aclose

    async def _step(self, step):
        if isinstance(step, Send):
            try:
                return await self._http.request(**_request_options(step.request))
            except httpx.TransportError as exc:
                return exc
        if isinstance(step, Sleep):
            await asyncio.sleep(step.seconds)
            return None
        raise TypeError(f"unexpected step {step!r}")

    async def _drive(self, flow: Flow):
        value = None
        while True:
            try:
                step = flow.send(value)
            except StopIteration as stop:
                return stop.value
            value = await self._step(step)

    async def _iterate(self, flow: Flow):
        value = None
        while True:
            try:
                step = flow.send(value)
            except StopIteration:
                return
            if isinstance(step, Item):
                yield step.value
                value = None
            else:
                value = await self._step(step)
