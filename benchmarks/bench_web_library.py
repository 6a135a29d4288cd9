"""The web view's library page over loopback: time until it is fully drawn in Chromium.

    .venv/bin/python benchmarks/bench_web_library.py

Starts `mdssb serve` (SQLite in a temporary folder, no tokens: the page opens without a
sign-in) in its own process, uploads the study's 110 synthetic extractions, builds a
library with a real job, then opens `#/libraries/<id>` in Debian's Chromium (headless,
through Playwright) five times, each in a new browser context (an empty cache, as a
new visitor has). A load is timed from the navigation's start until the page has
drawn every primitive's mean curve and the heatmaps (the page's `data-ready`) and the
browser has painted that frame. Target: median < 1 s.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time

# No BLAS threads for the service and its job processes, as in bench_api.py; no CPU
# pinning: the browser and the service are meant to run side by side here.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import httpx  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from _service import build_library, serve  # noqa: E402

from service.live.transport import free_port  # noqa: E402

PORT = free_port()
LOADS = 5
CHROMIUM = "/usr/bin/chromium"
TARGET_S = 1.0

# Set before the page's own scripts run: the time of the first painted frame after the
# library page says it is complete (two animation frames: the next one starts after
# the paint of the frame holding the change).
WATCH = """
new MutationObserver((_, observer) => {
  if (document.querySelector('[data-page=library][data-ready=true]')) {
    observer.disconnect();
    window.__built = performance.now();
    requestAnimationFrame(() => requestAnimationFrame(() => {
      window.__painted = performance.now();
    }));
  }
}).observe(document, {subtree: true, childList: true, attributes: true});
"""


def one_load(browser, url: str) -> dict:
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        page = context.new_page()
        page.add_init_script(WATCH)
        page.goto(url)
        page.wait_for_function("window.__painted !== undefined", timeout=30_000)
        timing = page.evaluate("""() => ({
            built: window.__built, painted: window.__painted,
            primitives: document.querySelectorAll('article.primitive svg.chart path.series').length,
            cells: document.querySelectorAll('#prevalence-table td.heat').length,
            api: performance.getEntriesByType('resource')
              .filter(e => e.name.includes('/v1/'))
              .map(e => ({path: new URL(e.name).pathname, ms: e.duration,
                          bytes: e.encodedBodySize})),
        })""")
        assert timing["primitives"] > 0 and timing["cells"] > 0, timing
        return timing
    finally:
        context.close()


def main():
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as folder:
        service = serve(folder, PORT)
        try:
            with httpx.Client(base_url=f"http://127.0.0.1:{PORT}", timeout=300) as client:
                start = time.perf_counter()
                library_id = build_library(client, 110)
                setup_s = time.perf_counter() - start
                detail = client.get(f"/v1/libraries/{library_id}").json()
            url = f"http://127.0.0.1:{PORT}/#/libraries/{library_id}"
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True)
                try:
                    loads = [one_load(browser, url) for _ in range(LOADS)]
                finally:
                    browser.close()
        finally:
            os.killpg(service.pid, 9)
            service.wait(timeout=10)

    painted = [load["painted"] / 1000 for load in loads]
    built = [load["built"] / 1000 for load in loads]
    by_path: dict[str, list] = {}
    for load in loads:
        for entry in load["api"]:
            key = entry["path"].replace(library_id, "{id}")
            by_path.setdefault(key, []).append(entry)
    api = {path: {"median_ms": round(statistics.median(e["ms"] for e in entries), 1),
                  "bytes": entries[0]["bytes"]} for path, entries in sorted(by_path.items())}
    out = {
        "extractions": len(detail["extraction_ids"]),
        "primitives": len(detail["primitives"]),
        "instances": sum(len(p["instances"]) for p in detail["primitives"]),
        "setup_s (upload 110 + job)": round(setup_s, 1),
        "loads_painted_s": [round(s, 3) for s in painted],
        "median_painted_s": round(statistics.median(painted), 3),
        "median_built_s": round(statistics.median(built), 3),
        "api": api,
        "target_s": TARGET_S,
        "met": statistics.median(painted) < TARGET_S,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
