"""The soak of benchmarks/bench_soak.py in three minutes (docs/benchmarks.md has the
30-minute one): a class's rhythm against a real `mdssb serve` with its labelling
processes, and what the service keeps once the load stops."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SOAK = Path(__file__).resolve().parents[3] / "benchmarks" / "bench_soak.py"


# Not alone: what it checks is what is kept and stored, not how fast, and most of its
# three minutes the machine has room for other tests.
@pytest.mark.first
@pytest.mark.timeout(600)
def test_three_minutes_of_classes_keep_every_sample_and_leave_nothing_behind():
    run = subprocess.run([sys.executable, str(SOAK), "--minutes", "3", "--seats", "20",
                          "--warm-up", "1", "--processes", "2"],
                         capture_output=True, text=True, timeout=540)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    # Sessions started and ended all the time, uploads and jobs, streams dropped.
    assert report["sessions"] >= 40, report
    assert report["uploads"] >= 6 and report["streams"] >= 5, report
    assert report["errors"] == [], report["errors"]
    # Every session's samples stored, none left running.
    assert report["incomplete_sessions"] == 0, report["incomplete"]
    assert report["samples_stored"] == report["samples_sent"] > 0
    assert report["active_sessions_after"] == 0
    # The instance and its labelling process: nothing grows but what is stored.
    warm, _, after = report["threads"]
    assert after <= warm, report["threads"]
    warm, _, after = report["open_files"]
    assert after <= warm, report["open_files"]
    assert report["rss_growth_after_warm_up_pct"] < 5, report["records"]
