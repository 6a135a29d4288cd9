"""The whole story on one machine: ``mdssb demo`` (what ``make demo`` runs).

Starts the service on the embedded defaults (SQLite in a temporary folder, its Zenoh
router on a free loopback port), uploads a synthetic expert library that follows the
paper's Table I, runs an MDSSB job and follows its progress, prints the primitives and
the prevalence table with confidence intervals, writes the figures to a folder, streams
a synthetic student's extraction live over Zenoh and prints the labels and feedback as
they arrive, then shuts the service down. Everything goes through the client SDK
(`mdssb_client`), as a teaching tool would.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from mdssb import synthetic
from mdssb.analysis import movement_label
from mdssb.demo import format_table
from mdssb.teeth import tooth
from service.live.transport import free_port
from service.tools.replay import rehearse

STUDENT_TOOTH = 11


def _share(value) -> str:
    return "-" if value is None else f"{value:.0%}"  # JSON has no NaN: no estimate


def _start_service(data_dir: str, port: int, zenoh_port: int) -> subprocess.Popen:
    # The embedded defaults whatever the user's shell says (a MDSSB_DATABASE_URL there
    # must not receive the demo's data); loopback only, no tokens.
    env = {k: v for k, v in os.environ.items() if not k.startswith("MDSSB_")}
    env["MDSSB_TOKENS"] = ""
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--data-dir",
         data_dir, "--workers", "1", "--log-level", "warning",
         "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"],
        env=env, start_new_session=True)


def _stop_service(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def _wait_ready(client, process: subprocess.Popen, timeout_s: float = 120.0) -> None:
    from mdssb_client import WaitTimeout

    deadline = time.monotonic() + timeout_s
    # Short waits, so a service that died at start-up is reported at once.
    while process.poll() is None:
        try:
            client.wait_until_ready(timeout=1.0)
            return
        except WaitTimeout:
            if time.monotonic() >= deadline:
                raise SystemExit(f"mdssb demo: the service was not ready within "
                                 f"{timeout_s:.0f} s") from None
    raise SystemExit(f"mdssb demo: the service exited with code {process.returncode}")


def _upload_experts(client, n: int, seed: int) -> None:
    experts = synthetic.library(n, seed=seed)
    groups = [e.group for e in experts]
    print(f"Uploading {n} synthetic expert extractions "
          f"({', '.join(f'{g}: {groups.count(g)}' for g in dict.fromkeys(groups))}) ...",
          flush=True)
    started = time.perf_counter()
    for e in experts:
        client.upload_extraction(
            tooth=e.tooth, operator=e.operator, operator_level=e.operator_level,
            successful=e.successful, specimen=e.specimen, t=e.t, position=e.position,
            quaternion=e.quaternion, force=e.force, torque=e.torque,
            tooth_frame=e.tooth_frame)
    print(f"  {n} recordings stored in {time.perf_counter() - started:.1f} s", flush=True)


def _interval(value, low, high) -> str:
    return f"{_share(value)} [{_share(low)}-{_share(high)}]"


def _print_table(table, columns, names) -> None:
    """A prevalence table (by primitive or by movement) with its unexplained column."""
    unexplained = table.unexplained
    rows = []
    for i, g in enumerate(table.groups):
        cells = [_interval(table.values[i][k], table.ci_low[i][k], table.ci_high[i][k])
                 for k in range(len(columns))]
        if unexplained is not None:
            cells.append(_interval(unexplained[i], table.unexplained_ci_low[i],
                                   table.unexplained_ci_high[i]))
        rows.append((g, *cells, table.n_extractions[i]))
    heads = (*names, *(["unexplained"] if unexplained is not None else []))
    print(format_table(rows, ("group", *heads, "recordings"), "  "))


def _print_library(library, prevalence) -> None:
    print(f"\nLibrary {library.id}: {len(library.primitives)} primitives from "
          f"{len(library.groups)} expert recordings (m_sim {library.m_sim:.5f}, "
          f"{library.n_clusters} clusters)")
    print(format_table(
        [(p.name, p.n_instances, f"{p.duration_s['median']:.1f} s",
          "-".join(map(str, p.labels))) for p in library.primitives],
        ("primitive", "instances", "median duration", "clusters (for researchers)"), "  "))
    names = {p.id: p.name for p in library.primitives}
    print(f"\nPrevalence: the share of each tooth group's motion a primitive explains, "
          f"with its {prevalence.confidence:.0%} bootstrap interval over the recordings; "
          "'unexplained' is the motion no primitive matched")
    _print_table(prevalence, prevalence.primitives,
                 [names.get(p, str(p)) for p in prevalence.primitives])
    movements = prevalence.by_movement
    if movements is not None:
        print("\nBy movement: the primitives of one kind together")
        _print_table(movements, movements.movements,
                     [movement_label(k) for k in movements.movements])
    if library.warnings:
        print("\nWhere the evidence is thin:")
        for w in library.warnings:
            print(textwrap.fill(w.message, width=88, initial_indent="  ! ",
                                subsequent_indent="    "))


def _write_figures(client, library, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    names = ["library", "prevalence", "occurrence", "fourier", "segmentation-0"]
    names += [f"primitive-{p.id}" for p in library.primitives]
    for name in names:
        client.figure(library.id, name, folder / f"{name}.png")
    print(f"\nFigures ({', '.join(names)}) written to {folder.resolve()}/", flush=True)


def _live_session(client, library_id: str, seconds: float, speed: float, seed: int) -> None:
    # A student some way into training: enough of the taught motion for the feedback
    # to have something to compare (a first attempt is mostly hesitation).
    student = synthetic.student_session(STUDENT_TOOTH, seed=seed, skill=0.6,
                                        duration_s=seconds)
    print(f"\nLive: a student extracts the {tooth(STUDENT_TOOTH).name} ({seconds:.0f} s at "
          f"100 Hz, streamed {'in real time' if speed == 1 else f'at {speed:g}x real time'} "
          "over Zenoh); labels arrive as the windows complete:", flush=True)
    rehearse(client, library_id=library_id, tooth=STUDENT_TOOTH, student="student-demo",
             recording=student, speed=speed, tooth_frame=student.tooth_frame)


def run(args) -> int:
    """``mdssb demo``: see the module docstring."""
    from mdssb_client import Client

    started = time.perf_counter()
    data_dir = tempfile.mkdtemp(prefix="mdssb-demo-")
    port, zenoh_port = free_port(), free_port()
    print(f"Starting the service: http://127.0.0.1:{port}, Zenoh tcp/127.0.0.1:{zenoh_port}, "
          f"SQLite in {data_dir}", flush=True)
    service = _start_service(data_dir, port, zenoh_port)
    try:
        with Client(f"http://127.0.0.1:{port}") as client:
            _wait_ready(client, service)
            _upload_experts(client, args.experts, args.seed)
            job = client.submit_job(params={"m_sim": "auto"})
            print(f"MDSSB job {job.id} (m_sim chosen from the data):", flush=True)
            done = client.wait_for_job(job, progress=True)
            library = client.library(done.library_id)
            _print_library(library, client.prevalence(library.id))
            _write_figures(client, library, Path(args.output))
            _live_session(client, library.id, args.student_seconds, args.speed, args.seed + 1)
    finally:
        _stop_service(service)
        shutil.rmtree(data_dir, ignore_errors=True)
    print(f"\nThe service has stopped. The demo took {time.perf_counter() - started:.0f} s.")
    return 0
