"""The ``mdssb`` command: serve, migrate (worker, demo, import and replay follow)."""

from __future__ import annotations

import argparse
import logging
import sys

from .settings import Settings

log = logging.getLogger("mdssb.service")


_FLAGS = ("host", "port", "database_url", "data_dir", "workers", "zenoh_mode", "zenoh_listen",
          "zenoh_connect")


def _settings(args) -> Settings:
    """Settings from the environment, with the command's flags taking precedence."""
    overrides = {name: getattr(args, name) for name in _FLAGS
                 if getattr(args, name, None) is not None}
    return Settings(**overrides)


def serve(args) -> int:
    import uvicorn

    from .app import create_app

    settings = _settings(args)
    warning = settings.check_bind()
    if warning:
        print(f"mdssb: {warning}", file=sys.stderr, flush=True)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port,
                log_level=args.log_level, timeout_graceful_shutdown=10)
    return 0


def worker(args) -> int:
    """Run the job loop alone: more workers for one database."""
    import signal
    import threading

    from . import migrate as migrations
    from .jobs import Dispatcher

    settings = _settings(args)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    migrations.upgrade(settings.url)
    dispatcher = Dispatcher(settings.url, settings.workers or 1, settings.max_attempts,
                            settings.worker_memory_mb)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    dispatcher.start()
    print(f"mdssb worker {dispatcher.name}: {dispatcher.slots} slots on {settings.url}",
          flush=True)
    done.wait()
    dispatcher.stop()
    return 0


def migrate(args) -> int:
    from . import migrate as migrations

    settings = _settings(args)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    migrations.upgrade(settings.url)
    print(f"database at revision {migrations.current(settings.url)}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="mdssb", description="MDSSB analysis service")
    sub = parser.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--database-url")
    common.add_argument("--data-dir")
    p = sub.add_parser("serve", parents=[common], help="run the service")
    p.add_argument("--host")
    p.add_argument("--port", type=int)
    p.add_argument("--workers", type=int)
    p.add_argument("--log-level", default="info")
    p.add_argument("--zenoh-mode", choices=("router", "peer", "client"))
    p.add_argument("--zenoh-listen", help="comma-separated endpoints, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-connect", help="comma-separated endpoints")
    p.set_defaults(run=serve)
    p = sub.add_parser("worker", parents=[common], help="run jobs from the database")
    p.add_argument("--workers", type=int)
    p.set_defaults(run=worker)
    p = sub.add_parser("migrate", parents=[common], help="bring the database up to date")
    p.set_defaults(run=migrate)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s %(message)s")
    return args.run(args)


if __name__ == "__main__":
    raise SystemExit(main())
