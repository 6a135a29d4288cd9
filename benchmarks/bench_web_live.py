"""The web view's live session page following a 100 Hz session: memory and lag over time.

    .venv/bin/python benchmarks/bench_web_live.py [--duration 600]

Starts `mdssb serve` (SQLite in a temporary folder, no tokens: the page opens without a
sign-in) in its own process, builds a library of 24 synthetic expert extractions with a
real job, starts one session, opens `#/sessions/<id>` in Debian's Chromium (headless,
through Playwright) and then starts a rig process (tests/service/rig.py: plain
eclipse-zenoh, 5 samples a message every 50 ms, real time) streaming a synthetic
recording of ``--duration`` seconds. Every 10 s, after a garbage collection, it samples
the page's JS heap (CDP ``Performance.getMetrics``: JSHeapUsedSize) and its DOM node
count (``Nodes``, and the elements in the document). At the end it compares the time
each label (segment and primitive event) first appears in the page (a MutationObserver)
with when the rig received it.

Reported: heap and nodes at 1 min and at the end, their growth after the first minute,
and the label lag (p50, p99, max, and of the last label). The page keeps the last 10 s
of motion, 120 windows and 40 primitive names, so both should stay flat.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import httpx

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from _service import build_library, serve  # noqa: E402

from mdssb import synthetic  # noqa: E402
from service.live.transport import free_port  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
RIG = os.path.join(os.path.dirname(__file__), "..", "tests", "service", "rig.py")
TOOTH, SEED = 11, 41
SAMPLE_EVERY_S = 10.0

# Before the page's own scripts: when each label first appears (epoch ms).
with open(os.path.join(os.path.dirname(__file__), "..", "tests", "web",
                       "label_times.js")) as _file:
    OBSERVER = _file.read()


def metrics(cdp, page) -> dict:
    cdp.send("HeapProfiler.collectGarbage")
    values = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
    return {"heap_mb": values["JSHeapUsedSize"] / 1e6, "nodes": int(values["Nodes"]),
            "elements": page.evaluate("document.getElementsByTagName('*').length"),
            "labels": page.evaluate(
                "+document.querySelector('section.timeline').dataset.segments")}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--duration", type=float, default=600.0,
                        help="seconds of the session (real time at 100 Hz)")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    port, zenoh_port = free_port(), free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as folder:
        service = serve(folder, port, zenoh_port=zenoh_port)
        try:
            client = httpx.Client(base_url=base, timeout=120)
            library_id = build_library(client, 24, seed=3)
            frame = synthetic.extraction(TOOTH, seed=SEED, duration_s=args.duration).tooth_frame
            session = client.post("/v1/sessions", json={
                "library_id": library_id, "tooth": TOOTH, "student": "bench",
                "tooth_frame": frame}).json()
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True)
                page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
                page.add_init_script(OBSERVER)
                page.goto(f"{base}/#/sessions/{session['id']}")
                page.wait_for_selector('.connection[data-connection="open"]')
                cdp = page.context.new_cdp_session(page)
                cdp.send("Performance.enable")
                out = os.path.join(folder, "rig.json")
                rig = subprocess.Popen(
                    [sys.executable, RIG, "--endpoint", f"tcp/127.0.0.1:{zenoh_port}",
                     "--session", session["id"], "--tooth", str(TOOTH), "--seed", str(SEED),
                     "--duration", str(args.duration), "--speed", "1", "--batch", "5",
                     "--linger", "2", "--out", out,
                     "--end-url", f"{base}/v1/sessions/{session['id']}/end"])
                started = time.monotonic()
                samples = []
                while rig.poll() is None:
                    time.sleep(max(0.0, started + SAMPLE_EVERY_S * (len(samples) + 1)
                                   - time.monotonic()))
                    if rig.poll() is not None:
                        break
                    sample = {"t": round(time.monotonic() - started), **metrics(cdp, page)}
                    samples.append(sample)
                    print(json.dumps(sample), flush=True)
                assert rig.returncode == 0
                page.wait_for_selector('.session-state[data-state="ended"]', timeout=30_000)
                final = metrics(cdp, page)
                seen = page.evaluate("window.__labelTimes")
                browser.close()
            result = json.load(open(out))[session["id"]]
        finally:
            service.kill()
            service.wait()
    labels = {}
    for arrived, e in result["labels"]:
        if e["type"] == "segment":
            labels[f"segment:{e['segment']}"] = arrived
        elif e["type"] == "primitive":
            labels[f"primitive:{e['start']}:{e['primitive']}"] = arrived
    lags = sorted(seen[k] / 1000 - arrived for k, arrived in labels.items() if k in seen)
    last_key = max(labels, key=labels.get)
    after_minute = [s for s in samples if s["t"] >= 60]
    first = after_minute[0] if after_minute else samples[0]
    report = {
        "duration_s": args.duration, "labels": len(labels), "labels_shown": len(lags),
        "lag_p50_s": round(lags[len(lags) // 2], 3),
        "lag_p99_s": round(lags[min(len(lags) - 1, int(len(lags) * 0.99))], 3),
        "lag_max_s": round(lags[-1], 3),
        "last_label_lag_s": round(seen[last_key] / 1000 - labels[last_key], 3)
        if last_key in seen else None,
        "at_1_min": first, "at_end": final,
        "heap_growth_after_1_min_mb": round(final["heap_mb"] - first["heap_mb"], 3),
        "node_growth_after_1_min": final["nodes"] - first["nodes"],
        "element_growth_after_1_min": final["elements"] - first["elements"],
        "heap_max_mb": round(max(s["heap_mb"] for s in samples), 3),
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
