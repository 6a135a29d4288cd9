"""Every setting of the service, read from ``MDSSB_*`` environment variables
(docs/operations.md)."""

from __future__ import annotations

import hashlib
import ipaddress
import os
import socket
from functools import cached_property
from pathlib import Path
from urllib.parse import urlsplit

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

ROLES = ("admin", "researcher", "student")


#: The longest name a token may have: that of a session's student.
MAX_NAME_CHARS = 200


def _token_entries(value: str) -> list[tuple[str, str, str | None]]:
    """``(role, token, name or None)`` of each comma-separated entry of MDSSB_TOKENS:
    ``role:token`` or ``role:token:name`` (so a token holds no ``:``)."""
    out = []
    for entry in filter(None, (p.strip() for p in value.split(","))):
        role, _, rest = entry.partition(":")
        token, named, name = rest.partition(":")
        out.append((role, token, name.strip() if named else None))
    return out


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address, IPv6 without brackets) is this machine's
    loopback: ``localhost`` or an address of 127.0.0.0/8 or ::1."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host.lower() == "localhost"


class Settings(BaseSettings):
    """Service configuration.

    Each field is read from the environment variable ``MDSSB_<NAME>``; `mdssb serve`
    flags override them.
    """

    model_config = SettingsConfigDict(env_prefix="MDSSB_", extra="ignore")

    data_dir: Path = Field(default=Path("./mdssb-data"),
                           description="Folder for the default SQLite database and figures.")
    database_url: str | None = Field(
        default=None, description="SQLAlchemy URL; default a SQLite file under data_dir.")
    host: str = Field(default="127.0.0.1",
                      description="Address the HTTP API listens on; an address beyond "
                                  "loopback needs tokens.")
    port: int = Field(default=8000, ge=0, le=65535, description="Port of the HTTP API.")
    advertise_url: str | None = Field(
        default=None,
        description="The URL other instances use to reach this one (they forward requests "
                    "for the live sessions it owns to it); default http://{host}:{port}.")
    zenoh_mode: str = Field(default="router", description="router, peer or client.")
    zenoh_listen: str = Field(
        default="tcp/127.0.0.1:7447",
        description="Comma-separated Zenoh listen endpoints; port 0 picks a free port.")
    zenoh_connect: str = Field(default="", description="Comma-separated endpoints to connect to.")
    zenoh_multicast: bool = Field(default=False, description="Zenoh multicast scouting.")
    # service.live.transport.MAX_MESSAGE_BYTES: the 4 MiB payload limit and 64 KiB.
    zenoh_max_message_bytes: int = Field(
        default=4 * 1024 * 1024 + 64 * 1024, ge=64 * 1024,
        description="Largest Zenoh message taken in; a larger one is dropped unread.")
    zenoh_config: Path | None = Field(
        default=None,
        description="A Zenoh JSON5 configuration file (authentication, access control, "
                    "TLS); the other zenoh_* settings are set over it.")
    workers: int = Field(default=2, ge=0, le=64, description="Worker processes of the job pool.")
    executor: str = Field(
        default="process",
        description="process (the local pool) or a Dask scheduler's address, tcp://host:port")
    tokens: str = Field(default="", description="Comma-separated role:token or "
                        "role:token:name entries.")
    max_body_bytes: int = Field(default=256 * 1024 * 1024, ge=1024,
                                description="Largest upload (POST /v1/extractions) accepted.")
    # A job's filter may list 100,000 extraction ids (3.4 MB of JSON).
    max_request_bytes: int = Field(default=8 * 1024 * 1024, ge=1024,
                                   description="Largest body of any other request.")
    max_attempts: int = Field(default=3, ge=1, description="Attempts before a job fails.")
    worker_memory_mb: int = Field(default=0, ge=0,
                                  description="Address-space limit of a job process; 0: none.")
    # Bounded live sessions (docs/live.md, "Limits"). 720,000 is 2 h at 100 Hz, as
    # service.live.core.MAX_SAMPLES.
    session_max_samples: int = Field(
        default=720_000, ge=1, le=2**53,
        description="Samples a live session holds at most: seq 0 to this minus 1.")
    session_idle_s: float = Field(
        default=600.0, ge=1.0,
        description="A live session that took no new sample for this long ends by itself.")
    max_sessions_per_student: int = Field(
        default=3, ge=1, description="Active live sessions a student token may have at once.")
    max_sessions_per_teacher: int = Field(
        default=250, ge=1,
        description="Active live sessions an admin or researcher token (without tokens: "
                    "everyone together) may have at once.")
    live_max_sessions: int = Field(
        default=250, ge=1,
        description="Active live sessions one labelling process labels at most; a start "
                    "past it in every process, or while their live paths are measured "
                    "full, is answered 503 with Retry-After.")
    live_processes: int = Field(
        default=0, ge=0, le=64,
        description="Processes that label this instance's live sessions, each on a core "
                    "of its own (docs/live.md, Labelling processes); 0: one per core.")
    instance_name: str | None = Field(
        default=None, max_length=200,
        description="Set by `mdssb serve` for the labelling processes it starts (their "
                    "instance names); leave it unset.")
    max_streams_per_student: int = Field(
        default=10, ge=1,
        description="Open event streams a student token, or a session token, may hold on "
                    "one instance.")
    max_streams_per_teacher: int = Field(
        default=100, ge=1,
        description="Open event streams an admin or researcher token (without tokens: "
                    "everyone together) may hold on one instance.")

    @field_validator("zenoh_mode")
    @classmethod
    def _mode(cls, value: str) -> str:
        if value not in ("router", "peer", "client"):
            raise ValueError("must be router, peer or client")
        return value

    @field_validator("zenoh_config", mode="before")
    @classmethod
    def _zenoh_config(cls, value) -> Path | None:
        if value is None or not str(value).strip():
            return None
        path = Path(str(value).strip()).expanduser()
        if not path.is_file():
            raise ValueError(f"MDSSB_ZENOH_CONFIG: {path} is not a file")
        import zenoh  # the service extra, needed only when a file is named

        try:
            zenoh.Config.from_file(str(path))
        except zenoh.ZError as e:
            raise ValueError(f"MDSSB_ZENOH_CONFIG: {path} is not a Zenoh configuration "
                             f"({e})") from None
        return path

    @field_validator("executor")
    @classmethod
    def _executor(cls, value: str) -> str:
        value = value.strip()
        if value == "process":
            return value
        # tcp only: TLS to the scheduler would need certificates, which are not wired.
        scheme, sep, rest = value.partition("://")
        if not sep or scheme != "tcp" or not rest:
            raise ValueError(f"{value!r} is neither process nor a Dask scheduler address "
                             "(tcp://host:port)")
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ValueError(f"{value!r} needs the dask extra: pip install "
                             "'mdssb[dask]'") from None
        return value

    @field_validator("advertise_url")
    @classmethod
    def _advertise_url(cls, value: str | None) -> str | None:
        if value is None or not value.strip():
            return None
        value = value.strip()
        parts = urlsplit(value)
        if parts.scheme not in ("http", "https") or not parts.hostname or parts.query \
                or parts.fragment:
            raise ValueError(f"{value!r} is not an http:// or https:// URL with a host and "
                             "no query, e.g. http://10.0.0.5:8000")
        try:
            parts.port  # noqa: B018 -- raises on a port that is not a number
        except ValueError:
            raise ValueError(f"{value!r}: the port is not a number") from None
        # Request paths are appended to it.
        return value.rstrip("/")

    @field_validator("tokens")
    @classmethod
    def _tokens(cls, value: str) -> str:
        for k, (role, token, name) in enumerate(_token_entries(value), start=1):
            if role not in ROLES or not token:
                raise ValueError(f"entry {k} is not role:token or role:token:name with a "
                                 f"role in {ROLES}")
            if name is not None and not 0 < len(name) <= MAX_NAME_CHARS:
                raise ValueError(f"entry {k} ({role}): a name after the token must have 1 to "
                                 f"{MAX_NAME_CHARS} characters")
        return value

    @cached_property
    def token_roles(self) -> dict[str, str]:
        """Token -> role."""
        return {token: role for role, token, _ in _token_entries(self.tokens)}

    @cached_property
    def token_names(self) -> dict[str, str]:
        """Token -> the name of whoever holds it: the one given (``role:token:name``),
        else ``<role>-`` and the first 12 hex digits of the token's SHA-256, the same on
        every start and telling nothing of the token."""
        return {token: name if name is not None else
                f"{role}-{hashlib.sha256(token.encode()).hexdigest()[:12]}"
                for role, token, name in _token_entries(self.tokens)}

    @property
    def url(self) -> str:
        """The database URL in use."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'mdssb.db').resolve()}"

    @property
    def api_url(self) -> str:
        """Where other instances reach this one: `advertise_url`, else host and port."""
        if self.advertise_url:
            return self.advertise_url
        # Nobody can connect to a wildcard address; the host's name is the best guess.
        host = socket.gethostname() if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://{f'[{host}]' if ':' in host else host}:{self.port}"

    @property
    def labelling_processes(self) -> int:
        """`live_processes`, with 0 resolved to the cores this process may run on."""
        if self.live_processes:
            return self.live_processes
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            cores = os.cpu_count() or 1
        return min(cores, 64)  # as many as the setting may ask for

    @property
    def loopback_only(self) -> bool:
        return is_loopback(self.host)

    def check_bind(self) -> str | None:
        """Refuse to serve beyond loopback without tokens; say so when open on loopback."""
        if self.token_roles:
            return None
        if not self.loopback_only:
            raise SystemExit(
                f"refusing to bind {self.host}: no MDSSB_TOKENS configured, and without "
                "tokens the service only serves on loopback (127.0.0.1)"
            )
        return "no MDSSB_TOKENS configured: serving on loopback only, without authentication"
