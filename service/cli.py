"""The ``mdssb`` command: serve, worker, migrate; and demo, import and replay, which talk
to a running service through the client SDK (``clients/python``).

Nothing beyond the standard library is imported until a command runs, so ``mdssb
--help`` works on the library's own install, and a command whose packages are missing
says what to install instead of failing with a traceback.
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import sys

#: The import names of what ``pip install 'mdssb[service]'`` brings.
SERVICE_EXTRA = ("fastapi", "uvicorn", "sqlalchemy", "alembic", "pydantic",
                 "pydantic_settings", "httpx", "msgspec", "matplotlib", "zenoh", "cryptography")
#: The client SDK with its ``live`` extra, which demo, import and replay are written on.
CLIENT_SDK = ("mdssb_client", "zenoh", "cryptography")
_INSTALL_SERVICE = "pip install 'mdssb[service]'"
_INSTALL_SDK = "pip install -e 'clients/python[live]'"

_FLAGS = ("host", "port", "database_url", "data_dir", "workers", "zenoh_mode", "zenoh_listen",
          "zenoh_connect", "zenoh_config", "executor", "advertise_url")


def _installed(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # a finder that refuses it; a module without a spec
        return False


def _requires(run, sdk: bool = False):
    """``run``, or a message naming what to install (exit code 2) when the service extra
    (and, with ``sdk``, the client SDK) is not there. Checked before anything is imported,
    so a missing package is never reported halfway through a command."""
    needs = SERVICE_EXTRA + (CLIENT_SDK if sdk else ())
    install = f"{_INSTALL_SERVICE} and {_INSTALL_SDK}" if sdk else _INSTALL_SERVICE
    what = "the service extra and the client SDK" if sdk else "the service extra"

    def checked(args) -> int:
        missing = [name for name in dict.fromkeys(needs) if not _installed(name)]
        if missing:
            print(f"mdssb {args.command}: needs {what} ({missing[0]} is not installed): "
                  f"{install}", file=sys.stderr)
            return 2
        return run(args)
    return checked


def _settings(args):
    """Settings from the environment, with the command's flags taking precedence."""
    from service.settings import Settings

    overrides = {name: getattr(args, name) for name in _FLAGS
                 if getattr(args, name, None) is not None}
    return Settings(**overrides)


def serve(args) -> int:
    import uvicorn

    from service.app import create_app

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

    from sqlalchemy.engine import make_url

    from service.jobs import make_dispatcher
    from service.store import migrate as migrations

    settings = _settings(args)
    if settings.workers < 1:
        print(f"mdssb worker: --workers (MDSSB_WORKERS) is {settings.workers}; a worker "
              "needs at least 1 job slot", file=sys.stderr)
        return 2
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    migrations.upgrade(settings.url)
    dispatcher = make_dispatcher(settings)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    dispatcher.start()
    # Logs are read by more people than the database's password should be.
    where = make_url(settings.url).render_as_string(hide_password=True)
    print(f"mdssb worker {dispatcher.name}: {dispatcher.slots} slots ({dispatcher.executor}) "
          f"on {where}", flush=True)
    done.wait()
    dispatcher.stop()
    return 0


def migrate(args) -> int:
    from service.store import migrate as migrations

    settings = _settings(args)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    migrations.upgrade(settings.url)
    print(f"database at revision {migrations.current(settings.url)}")
    return 0


def _tool(module: str):
    """The ``run`` of ``service.tools.<module>``, imported only when that command runs."""
    def run(args) -> int:
        return importlib.import_module(f"service.tools.{module}").run(args)
    return _requires(run, sdk=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="mdssb", description="MDSSB analysis service")
    sub = parser.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--database-url")
    common.add_argument("--data-dir")
    common.add_argument("--executor", help="process (default) or a Dask scheduler, "
                                           "tcp://host:port")
    p = sub.add_parser("serve", parents=[common], help="run the service")
    p.add_argument("--host")
    p.add_argument("--port", type=int)
    p.add_argument("--workers", type=int)
    p.add_argument("--log-level", default="info")
    p.add_argument("--zenoh-mode", choices=("router", "peer", "client"))
    p.add_argument("--zenoh-listen", help="comma-separated endpoints, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-connect", help="comma-separated endpoints")
    p.add_argument("--zenoh-config", help="a Zenoh JSON5 configuration file (authentication, "
                                          "access control, TLS)")
    p.add_argument("--advertise-url", help="the URL other instances reach this one at "
                                           "(default http://HOST:PORT)")
    p.set_defaults(run=_requires(serve))
    p = sub.add_parser("worker", parents=[common], help="run jobs from the database")
    p.add_argument("--workers", type=int)
    p.set_defaults(run=_requires(worker))
    p = sub.add_parser("migrate", parents=[common], help="bring the database up to date")
    p.set_defaults(run=_requires(migrate))
    p = sub.add_parser("demo", help="the whole story on synthetic data: service, library, "
                       "job, primitives, figures and a live student session")
    p.add_argument("--experts", type=int, default=110,
                   help="synthetic expert extractions in the library (default 110)")
    p.add_argument("--student-seconds", type=float, default=30.0,
                   help="length of the live student session (default 30 s)")
    p.add_argument("--speed", type=float, default=1.0, help="1 = real time (default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--output", default="demo-output", help="folder for the figures")
    p.set_defaults(run=_tool("demo"))
    client = argparse.ArgumentParser(add_help=False)
    client.add_argument("--url", default=os.environ.get("MDSSB_URL", "http://127.0.0.1:8000"),
                        help="the service (default $MDSSB_URL or http://127.0.0.1:8000)")
    client.add_argument("--token", default=os.environ.get("MDSSB_TOKEN"),
                        help="bearer token (default $MDSSB_TOKEN)")
    p = sub.add_parser("import", parents=[client],
                       help="upload a folder of CSV recordings described by a metadata file")
    p.add_argument("folder")
    p.add_argument("--metadata", help="metadata file (default: metadata.csv or metadata.json "
                                      "in the folder)")
    p.set_defaults(run=_tool("importer"))
    p = sub.add_parser("replay", parents=[client],
                       help="stream a stored or CSV recording as a live session")
    p.add_argument("--library", required=True, help="the library to label with")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--extraction", help="a stored extraction's id")
    source.add_argument("--csv", help="a CSV recording (columns t,px,py,pz,qw,qx,qy,qz,"
                                      "fx,fy,fz,tx,ty,tz)")
    p.add_argument("--tooth", type=int, help="FDI code (default: the stored extraction's)")
    p.add_argument("--tooth-frame", help="the tooth's pose in the sensor frame, as JSON "
                                         "{\"position\": [..], \"quaternion\": [w, x, y, z]}"
                                         " (default: the stored extraction's)")
    p.add_argument("--student", help="whose session: with a student's --token, that "
                                     "student (the default); else required, or 'replay' "
                                     "without a token")
    p.add_argument("--speed", type=float, default=1.0, help="1 = real time")
    p.add_argument("--zenoh-config", help="the rig's Zenoh configuration file, for a "
                                          "service that requires a password, rules or TLS")
    p.set_defaults(run=_tool("replay"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s %(message)s")
    # One line per request would bury what demo, import and replay print.
    logging.getLogger("httpx").setLevel(logging.WARNING)
    return args.run(args)


if __name__ == "__main__":
    raise SystemExit(main())
