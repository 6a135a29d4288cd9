"""Every setting of the service, read from ``MDSSB_*`` environment variables
(docs/operations.md)."""

from __future__ import annotations

import ipaddress
import socket
from functools import cached_property
from pathlib import Path
from urllib.parse import urlsplit

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

ROLES = ("admin", "researcher", "student")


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
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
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
    workers: int = Field(default=2, ge=0, le=64, description="Worker processes of the job pool.")
    executor: str = Field(
        default="process",
        description="process (the local pool) or a Dask scheduler's address, tcp://host:port")
    tokens: str = Field(default="", description="Comma-separated role:token pairs.")
    max_body_bytes: int = Field(default=256 * 1024 * 1024, ge=1024,
                                description="Largest upload (POST /v1/extractions) accepted.")
    # A job's filter may list 100,000 extraction ids (3.4 MB of JSON).
    max_request_bytes: int = Field(default=8 * 1024 * 1024, ge=1024,
                                   description="Largest body of any other request.")
    max_attempts: int = Field(default=3, ge=1, description="Attempts before a job fails.")
    worker_memory_mb: int = Field(default=0, ge=0,
                                  description="Address-space limit of a job process; 0: none.")

    @field_validator("zenoh_mode")
    @classmethod
    def _mode(cls, value: str) -> str:
        if value not in ("router", "peer", "client"):
            raise ValueError("must be router, peer or client")
        return value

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
        for pair in filter(None, (p.strip() for p in value.split(","))):
            role, _, token = pair.partition(":")
            if role not in ROLES or not token:
                raise ValueError(f"{pair!r} is not role:token with a role in {ROLES}")
        return value

    @cached_property
    def token_roles(self) -> dict[str, str]:
        """Token -> role."""
        out = {}
        for pair in filter(None, (p.strip() for p in self.tokens.split(","))):
            role, _, token = pair.partition(":")
            out[token] = role
        return out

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
    def loopback_only(self) -> bool:
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return self.host == "localhost"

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
