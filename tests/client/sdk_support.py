"""What the client SDK tests share: a real `mdssb serve` process, and uploads."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))

from mdssb_client import Client  # noqa: E402
from support import kill_all, start_service  # noqa: E402

from mdssb import synthetic  # noqa: E402
from service.live.transport import free_port  # noqa: E402

LIBRARY_SIZE = 8


class Service:
    """A `mdssb serve` process on free ports, restartable on the same data and ports."""

    def __init__(self, folder: Path, tokens: str = ""):
        self.folder, self.tokens = folder, tokens
        self.port, self.zenoh_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.process: subprocess.Popen | None = None

    def start(self) -> None:
        with open(self.folder / "service.log", "a") as log:
            if not self.tokens:
                self.process = start_service(self.folder, self.port, workers=1,
                                             zenoh_port=self.zenoh_port, log=log)
                return
            # support.start_service always serves without tokens.
            command = [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1",
                       "--port", str(self.port), "--data-dir", str(self.folder),
                       "--workers", "1", "--log-level", "warning",
                       "--zenoh-listen", self.endpoint]
            self.process = subprocess.Popen(command, start_new_session=True, stdout=log,
                                            stderr=log,
                                            env={**os.environ, "MDSSB_TOKENS": self.tokens})
        with Client(self.url) as probe:
            probe.wait_until_ready(timeout=60)

    def stop(self) -> None:
        if self.process is not None:
            kill_all(self.process)
            self.process = None

    def restart(self) -> None:
        self.stop()
        self.start()

    def __enter__(self) -> Service:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def upload(client, e, **changes):
    """Store a synthetic recording through the SDK."""
    fields = {"tooth": e.tooth, "operator": e.operator, "operator_level": e.operator_level,
              "successful": e.successful, "specimen": e.specimen, "t": e.t,
              "position": e.position, "quaternion": e.quaternion, "force": e.force,
              "torque": e.torque, "tooth_frame": e.tooth_frame}
    return client.upload_extraction(**{**fields, **changes})


def build_library(client, n: int, seed: int, **changes):
    """Upload ``n`` synthetic expert recordings and build a library of them with a real
    job; the finished job and the extraction ids."""
    ids = [upload(client, e, **changes).id for e in synthetic.library(n, seed=seed)]
    job = client.submit_job(params={"n_bootstrap": 0}, filter={"ids": ids})
    return client.wait_for_job(job, progress=False, timeout=120), ids
