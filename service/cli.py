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
                 "pydantic_settings", "httpx", "msgspec", "matplotlib", "zenoh", "cryptography",
                 "rosbags", "mcap")
#: The client SDK with its ``live`` extra, which demo, import and replay are written on.
CLIENT_SDK = ("mdssb_client", "zenoh", "cryptography")
_INSTALL_SERVICE = "pip install 'mdssb[service]'"
_INSTALL_SDK = "pip install -e 'clients/python[live]'"

_FLAGS = ("host", "port", "database_url", "data_dir", "workers", "zenoh_mode", "zenoh_listen",
          "zenoh_connect", "zenoh_config", "executor", "advertise_url", "live_processes")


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
    if settings.instance_name:  # a labelling process of another `mdssb serve`
        from service.live.processes import end_with_parent

        end_with_parent()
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


def _tool(module: str, probe: bool = True):
    """The ``run`` of ``service.tools.<module>``, imported only when that command runs.

    With ``probe``, a command that talks to the service at ``--url`` first checks that
    something answers there, and says how to fix it in one line (exit code 1) if not,
    instead of each of its requests failing after the client's retries. (`mdssb import`
    checks its files first, then the service, itself.)"""
    def run(args) -> int:
        if probe and getattr(args, "url", None):
            from service.tools.importer import unreachable

            problem = unreachable(args.url, args.token)
            if problem:
                print(f"mdssb {args.command}: {problem}", file=sys.stderr)
                return 1
        return importlib.import_module(f"service.tools.{module}").run(args)
    return _requires(run, sdk=True)


#: The settings `mdssb serve`, `worker` and `migrate` take as flags, and the flags' help
#: when the service extra (pydantic-settings) is not installed to describe them.
_FALLBACK_HELP = {"host": "address of the HTTP API", "port": "port of the HTTP API",
                  "database_url": "SQLAlchemy URL", "data_dir": "folder for the data",
                  "workers": "job worker processes", "zenoh_mode": "router, peer or client",
                  "zenoh_listen": "comma-separated Zenoh listen endpoints",
                  "zenoh_connect": "comma-separated Zenoh endpoints to connect to",
                  "zenoh_config": "a Zenoh JSON5 configuration file",
                  "executor": "process or a Dask scheduler, tcp://host:port",
                  "advertise_url": "the URL other instances reach this one at",
                  "live_processes": "processes labelling live sessions; 0: one per core"}
_LOG_LEVELS = ("critical", "error", "warning", "info", "debug", "trace")

_IMPORT_EPILOG = """\
FOLDER holds one CSV file per recording and a metadata file describing them.

A recording: a header row naming the columns (any order, case-insensitive), then
one row per sample:
  t                 seconds, strictly increasing (100 Hz is what the study used)
  px, py, pz        the forceps' position, metres
  qw, qx, qy, qz    the forceps' orientation, a unit quaternion
  fx, fy, fz        the force on the jaw, newtons
  tx, ty, tz        the torque on the jaw, newton metres

The metadata: metadata.csv (or metadata.json, a list of objects) in FOLDER, or the
file --metadata names; one row per recording, with
  file              the recording's CSV file, relative to FOLDER
  tooth             FDI code, e.g. 11, 36
  operator          who extracted it, up to 200 characters
  operator_level    expert or student
  successful        true or false
and optionally
  specimen          the jaw specimen (default empty)
  notes             free text (default empty)
  tooth_frame       the tooth's pose in the sensor frame, JSON (default none):
                    {"position": [x, y, z], "quaternion": [w, x, y, z]}
  pose_topic, wrench_topic, frame_id
                    of a rosbag2 recording (default: as the options below say)

A recording may also be a rosbag2 recording, a bag folder or an .mcap file, with
the forceps' pose (PoseStamped or TransformStamped) and the jaw's wrench
(WrenchStamped) on two topics; its samples are the pose's, the wrench on the
pose's clock (docs/ros2.md). --list-topics shows what a bag holds.

Every file is checked before anything is uploaded; a problem stores nothing and
is named with its file, line and field. Running the same import again stores
nothing twice. A sample folder: examples/recordings; the whole format, with
examples and the errors: docs/import.md.

  mdssb import examples/recordings --url http://127.0.0.1:8000
"""


def _setting_fields() -> tuple[dict, str]:
    """The service's settings (name -> pydantic field) and their environment prefix;
    no fields when the service extra is not installed (``--help`` works without it)."""
    try:
        from service.settings import Settings
    except ImportError:
        return {}, "MDSSB_"
    return Settings.model_fields, Settings.model_config.get("env_prefix", "")


def _shown(value) -> str:
    if value is None or value == "":
        return "none"
    if isinstance(value, os.PathLike) and not os.path.isabs(value):
        return os.path.join(".", value)  # relative to the working folder
    return str(value)


def _setting_help(fields: dict, prefix: str, name: str, text: str | None = None) -> str:
    """Help for the flag of setting ``name``: what it is, its default and the
    environment variable it overrides, all from `service.settings.Settings`."""
    field = fields.get(name)
    what = text or (field.description if field is not None else None) \
        or _FALLBACK_HELP.get(name, name.replace("_", " "))
    where = f"env {prefix}{name.upper()}"
    # A default of None is described by the setting itself ("default a SQLite file").
    if field is not None and not (field.default is None and "default" in what):
        where += f"; default {_shown(field.default)}"
    return f"{what.rstrip('.')} ({where})".replace("%", "%%")


def build_parser() -> argparse.ArgumentParser:
    """The ``mdssb`` command line: every option says its default and, where it has
    one, its environment variable."""
    fields, prefix = _setting_fields()

    def setting(parser, name: str, text: str | None = None, **kw) -> None:
        parser.add_argument("--" + name.replace("_", "-"),
                            help=_setting_help(fields, prefix, name, text), **kw)

    parser = argparse.ArgumentParser(
        prog="mdssb", description="MDSSB analysis service",
        epilog="Every setting of the service: docs/operations.md#settings.")
    sub = parser.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    setting(common, "database_url")
    setting(common, "data_dir")
    setting(common, "executor")
    p = sub.add_parser("serve", parents=[common], help="run the service",
                       description="Run the service: the HTTP API, the job dispatcher and "
                       "the Zenoh live bridge. A flag overrides its environment variable; "
                       "every other setting is read from MDSSB_* variables "
                       "(docs/operations.md#settings).")
    setting(p, "host")
    setting(p, "port", type=int)
    setting(p, "workers", type=int)
    p.add_argument("--log-level", choices=_LOG_LEVELS,
                   default=os.environ.get("MDSSB_LOG_LEVEL", "info"),
                   help="the least severe log lines printed, the service's and its "
                        "frameworks' (env MDSSB_LOG_LEVEL; default info)")
    setting(p, "zenoh_mode", choices=("router", "peer", "client"))
    setting(p, "zenoh_listen")
    setting(p, "zenoh_connect")
    setting(p, "zenoh_config")
    setting(p, "advertise_url")
    setting(p, "live_processes", type=int)
    p.set_defaults(run=_requires(serve))
    p = sub.add_parser("worker", parents=[common], help="run jobs from the database",
                       description="Run the job loop alone, for more job slots on one "
                       "database.")
    setting(p, "workers", "job slots of this worker", type=int)
    p.set_defaults(run=_requires(worker))
    p = sub.add_parser("migrate", parents=[common], help="bring the database up to date")
    p.set_defaults(run=_requires(migrate))
    p = sub.add_parser("demo", help="the whole story on synthetic data: service, library, "
                       "job, primitives, figures and a live student session")
    p.add_argument("--experts", type=int, default=110,
                   help="synthetic expert extractions in the library (default 110)")
    p.add_argument("--student-seconds", type=float, default=30.0,
                   help="length of the live student session (default 30 s)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="1 = real time, 2 twice as fast (default 1)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the synthetic data (default 0)")
    p.add_argument("--output", default="demo-output",
                   help="folder for the figures (default demo-output)")
    p.set_defaults(run=_tool("demo"))
    client = argparse.ArgumentParser(add_help=False)
    client.add_argument("--url", default=os.environ.get("MDSSB_URL", "http://127.0.0.1:8000"),
                        help="the service (env MDSSB_URL; default http://127.0.0.1:8000)")
    client.add_argument("--token", default=os.environ.get("MDSSB_TOKEN"),
                        help="bearer token, one of the service's MDSSB_TOKENS (env "
                             "MDSSB_TOKEN; default none)")
    p = sub.add_parser("import", parents=[client],
                       help="upload a folder of recordings (CSV, rosbag2) described by a "
                            "metadata file",
                       description="Upload a folder of recordings (CSV or rosbag2), described by a "
                       "metadata file, to a running service.",
                       epilog=_IMPORT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="the folder of recordings and their metadata file (with "
                                  "--list-topics: a rosbag2 folder or .mcap file)")
    p.add_argument("--metadata", help="the metadata file, a path or a name in FOLDER "
                                      "(default metadata.csv, else metadata.json, in FOLDER)")
    p.add_argument("--list-topics", action="store_true",
                   help="list the topics of the bag FOLDER names, with their types and "
                        "counts, and stop (default: import)")
    for option, what, default in (
            ("pose-topic", "the forceps' pose (PoseStamped or TransformStamped)",
             "the one topic of a pose type"),
            ("wrench-topic", "the jaw's wrench (WrenchStamped)", "the one wrench topic"),
            ("frame-id", "the frame both must be given in", "the pose's frame")):
        p.add_argument(f"--{option}", help=f"of a rosbag2 recording: {what}, for every row "
                                           f"that names none (default: {default})")
    p.set_defaults(run=_tool("importer", probe=False))
    p = sub.add_parser("replay", parents=[client],
                       help="stream a stored or CSV recording as a live session",
                       description="Stream a stored extraction, or a CSV recording, into "
                       "a new live session of a running service, and print its labels and "
                       "feedback.", epilog="The CSV format: docs/import.md.")
    p.add_argument("--library", required=True, help="the library to label with (required)")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--extraction", help="a stored extraction's id (required, or --csv)")
    source.add_argument("--csv", help="a CSV recording, columns t,px,py,pz,qw,qx,qy,qz,"
                                      "fx,fy,fz,tx,ty,tz (docs/import.md; required, or "
                                      "--extraction)")
    p.add_argument("--tooth", type=int, help="FDI code (default: the stored extraction's; "
                                             "required with --csv)")
    p.add_argument("--tooth-frame", help="the tooth's pose in the sensor frame, as JSON "
                                         "{\"position\": [..], \"quaternion\": [w, x, y, z]}"
                                         " (default: the stored extraction's; none with "
                                         "--csv)")
    p.add_argument("--student", help="whose session: with a student's --token, that "
                                     "student (the default); else required, or 'replay' "
                                     "without a token")
    p.add_argument("--speed", type=float, default=1.0,
                   help="1 = real time, 2 twice as fast (default 1)")
    p.add_argument("--zenoh-config", help="the rig's Zenoh configuration file, for a "
                                          "service that requires a password, rules or TLS "
                                          "(default none)")
    p.set_defaults(run=_tool("replay"))
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    # `mdssb serve --log-level warning` (what the demo starts) prints no framework INFO
    # lines either: Alembic's migrations at start-up, the Zenoh bridge's, the jobs'.
    level = getattr(args, "log_level", "info")
    if level not in _LOG_LEVELS:  # a default from MDSSB_LOG_LEVEL, which argparse takes as is
        print(f"mdssb {args.command}: MDSSB_LOG_LEVEL: {level!r} is not one of "
              f"{', '.join(_LOG_LEVELS)}", file=sys.stderr)
        return 2
    logging.basicConfig(level=5 if level == "trace" else level.upper(),
                        format="%(levelname)s %(name)s %(message)s")
    # One line per request would bury what demo, import and replay print.
    logging.getLogger("httpx").setLevel(logging.WARNING)
    return args.run(args)


if __name__ == "__main__":
    raise SystemExit(main())
