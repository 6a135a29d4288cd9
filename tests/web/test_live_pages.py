"""The class grid and a session's page, following sessions a rig streams from a process
of its own over real Zenoh on loopback."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mdssb import synthetic

RIG = Path(__file__).resolve().parents[1] / "service" / "rig.py"
#: The page must show each label within this long of the rig receiving it.
MAX_LAG_S = 2.0

#: Records when each timeline label first appears in the page (epoch ms), before any
#: page script runs; keeps each EventSource, so a test can drop one, and each feedback
#: event the page received.
OBSERVER = """
window.__sources = [];
window.__feedback = [];
const NativeEventSource = window.EventSource;
window.EventSource = class extends NativeEventSource {
  constructor(...args) {
    super(...args);
    window.__sources.push(this);
    this.addEventListener("feedback", (e) => window.__feedback.push(JSON.parse(e.data)));
  }
};
""" + (Path(__file__).with_name("label_times.js")).read_text()


def frame(tooth: int, seed: int, duration: float) -> dict:
    """The tooth frame of the recording a `rig` sends: the session's, so that its
    primitives are found."""
    return synthetic.extraction(tooth, seed=seed, duration_s=duration).tooth_frame


def start_session(web, role: str, tooth: int = 11, student: str | None = None,
                  tooth_frame: dict | None = None) -> dict:
    body = {"library_id": web.library_id, "tooth": tooth}
    if tooth_frame is not None:
        body["tooth_frame"] = tooth_frame
    if student:
        body["student"] = student
    r = web.client(role).post("/v1/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def rig(web, sessions, out: Path, *, duration: float, speed: float = 1.0, seed: int = 7,
        tooth: int = 11, ender: str = "admin", end: bool = True) -> subprocess.Popen:
    """A rig process streaming one recording into ``sessions``, ending each over REST
    (unless not ``end``)."""
    command = [sys.executable, str(RIG), "--endpoint", web.zenoh_endpoint,
               "--tooth", str(tooth), "--seed", str(seed), "--duration", str(duration),
               "--speed", str(speed), "--batch", "5", "--linger", "1", "--out", str(out),
               f"--bearer={web.tokens[ender]}"]
    for s in sessions:
        # In one argument: a session's token may begin with "-", which argparse would
        # take for an option.
        command += ["--session", s["id"], f"--token={s['token']}"]
        if end:
            command += ["--end-url", f"{web.url}/v1/sessions/{s['id']}/end"]
    return subprocess.Popen(command)


def finished(process: subprocess.Popen, out: Path, timeout: float) -> dict:
    assert process.wait(timeout=timeout) == 0
    return json.loads(out.read_text())


def label_keys(events) -> dict[str, float]:
    """The page's key of each label event, with when the rig received it (epoch s)."""
    keys = {}
    for arrived, e in events:
        if e["type"] == "segment":
            keys[f"segment:{e['segment']}"] = arrived
        elif e["type"] == "primitive":
            keys[f"primitive:{e['start']}:{e['primitive']}"] = arrived
    return keys


def open_session(page, web, role, session_id):
    page.add_init_script(OBSERVER)
    sign_in_page(page, web, role)
    page.goto(f"{web.url}/#/sessions/{session_id}")
    page.wait_for_selector("#timeline-title")
    page.wait_for_selector('.connection[data-connection="open"]')


def sign_in_page(page, web, role):
    page.goto(f"{web.url}/")
    page.fill("#token", web.tokens[role])
    page.click("form.sign-in button[type=submit]")
    page.wait_for_selector("#nav a")


def timeline(page) -> dict:
    return page.eval_on_selector("section.timeline", "el => ({...el.dataset})")


@pytest.mark.timeout(240)
def test_a_teacher_follows_a_session_live_on_the_grid_and_its_page(
        web, page, tablet_page, tmp_path, check_a11y, screenshot):
    session = start_session(web, "student", tooth=11, tooth_frame=frame(11, 41, 20.0))
    open_session(page, web, "admin", session["id"])
    sign_in_page(tablet_page, web, "admin")
    tablet_page.goto(f"{web.url}/#/class")
    card = f'.session-card[data-session-id="{session["id"]}"]'
    tablet_page.wait_for_selector(card)
    out = tmp_path / "rig.json"
    # Twice real time: what the page shows is on the recording's clock (the light after
    # 10 s of motion, the motion plot's last 10 s), and a label's lag is measured from
    # the rig receiving it, whatever the pace; ten wall seconds leave the grid's 1.5 s
    # polls time to show the light before the session ends.
    process = rig(web, [session], out, duration=20.0, speed=2.0, seed=41)
    try:
        # The grid: its student, tooth, and a light once 10 s of motion are compared.
        try:
            lit = tablet_page.wait_for_selector(
                f'{card} [data-light]:not([data-light="none"])', timeout=40_000)
        except Exception as e:
            raise AssertionError(f"no light: {tablet_page.inner_text('main')!r}, rig "
                                 f"{process.poll()}") from e
        text = tablet_page.inner_text(card)
        assert "Sam" in text and "11" in text
        assert lit.inner_text().split(":")[0] in ("Green", "Amber", "Red")
        assert tablet_page.inner_text(f"{card} .movement") != ""
        check_a11y(tablet_page)
        screenshot(tablet_page, "class")
        result = finished(process, out, timeout=120)[session["id"]]
    finally:
        if process.poll() is None:
            process.kill()
    page.wait_for_selector('.session-state[data-state="ended"]', timeout=20_000)
    page.wait_for_selector(".final-summary:not([hidden])", timeout=20_000)
    # Every label in the page within MAX_LAG_S of its event reaching the rig.
    want = label_keys(result["labels"])
    seen = page.evaluate("window.__labelTimes")
    assert sum(k.startswith("segment:") for k in want) >= 15
    assert any(k.startswith("primitive:") for k in want)
    missing = sorted(set(want) - set(seen))
    assert not missing, missing
    lags = sorted(seen[k] / 1000 - arrived for k, arrived in want.items())
    print(f"label lag over {len(lags)} labels: p50 {lags[len(lags) // 2]:.3f} s, "
          f"p100 {lags[-1]:.3f} s")
    assert lags[-1] < MAX_LAG_S, f"p100 {lags[-1]:.3f} s, p50 {lags[len(lags) // 2]:.3f} s"
    state = web.client("admin").get(f"/v1/sessions/{session['id']}").json()
    marks = timeline(page)
    assert int(marks["segments"]) == state["counts"]["segments"]
    assert marks["duplicates"] == marks["missing"] == "0"
    # The feedback, the comparison with the experts, the summary in the past tense.
    sentences = page.locator(".feedback-sentences p").all_inner_texts()
    assert any("recommended movement" in s for s in sentences)
    assert page.locator(".feedback-sentences").get_attribute("aria-live") is None
    announced = page.locator(".feedback-announce.visually-hidden")
    assert announced.get_attribute("aria-live") == "polite"
    assert announced.text_content() == " ".join(sentences)  # the final feedback is new
    assert page.locator(".bar-row").count() >= 2
    assert "were labelled" in page.inner_text(".final-summary")
    names = page.locator(".timeline-primitives .prim-name").all_inner_texts()
    assert names and all(n.split()[0] in ("twist", "rock", "compound") for n in names), names
    assert page.locator('.timeline-strip .seg[data-kind="twist"]').count() >= 1
    points = int(page.get_attribute(".chart-wrap.motion", "data-points"))
    assert 50 <= points <= 110  # the last 10 s at 10 Hz, older points dropped
    assert page.locator(".chart-wrap.motion svg path.series").count() == 3
    check_a11y(page)
    screenshot(page, "session")
    # The grid lets the ended session go.
    tablet_page.wait_for_selector(card, state="detached", timeout=10_000)


@pytest.mark.timeout(240)
def test_a_dropped_stream_resumes_without_a_duplicate_or_a_missing_window(web, page,
                                                                          tmp_path):
    session = start_session(web, "student", tooth=21,
                            tooth_frame=frame(21, 42, 14.0))
    open_session(page, web, "admin", session["id"])
    out = tmp_path / "rig.json"
    # Twice real time: the 14 s recording still outlasts the 2 s outage by seconds, and
    # a resumed stream replays what it missed whenever it comes back.
    process = rig(web, [session], out, duration=14.0, speed=2.0, seed=42, tooth=21)
    try:
        page.wait_for_function(
            "document.querySelector('section.timeline').dataset.segments >= 3", timeout=30_000)
        events = "**/v1/sessions/*/events*"
        # The connection drops and cannot come back for 2 s; the core then opens a new
        # EventSource, which resumes with ?last_event_id=.
        page.route(events, lambda route: route.abort())
        page.evaluate("""() => {
            const source = window.__sources[window.__sources.length - 1];
            source.close();
            source.dispatchEvent(new Event("error"));
        }""")
        page.wait_for_selector('.connection[data-connection="reconnecting"]')
        before = int(timeline(page)["segments"])
        time.sleep(2.0)
        page.unroute(events)
        page.wait_for_function(f"document.querySelector('section.timeline').dataset.segments"
                               f" > {before}", timeout=20_000)
        finished(process, out, timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    page.wait_for_selector('.session-state[data-state="ended"]', timeout=20_000)
    assert page.evaluate("window.__sources.length") >= 2
    assert any("last_event_id=" in s for s in page.evaluate(
        "window.__sources.map((s) => s.url)"))
    state = web.client("admin").get(f"/v1/sessions/{session['id']}").json()
    marks = timeline(page)
    assert int(marks["segments"]) == state["counts"]["segments"]
    assert marks["duplicates"] == marks["missing"] == "0"
    shown = [int(k) for k in page.eval_on_selector_all(
        ".timeline-strip .seg", "els => els.map((e) => e.dataset.segment)")]
    assert shown == list(range(shown[0], state["counts"]["segments"]))


@pytest.mark.timeout(120)
def test_a_student_sees_only_their_own_sessions(web, page, check_a11y):
    sams = start_session(web, "student", tooth=36)
    kims = start_session(web, "student2", tooth=46)
    try:
        sign_in_page(page, web, "student2")
        page.goto(f"{web.url}/#/sessions/{sams['id']}")
        alert = page.wait_for_selector(".error-view[data-status='403']")
        assert "belongs to someone else" in alert.inner_text()
        assert page.locator("section.timeline, .chart-wrap, .feedback-sentences").count() == 0
        assert "Sam" not in page.inner_text("main")
        check_a11y(page)
        page.goto(f"{web.url}/#/class")
        page.wait_for_selector(f'.session-card[data-session-id="{kims["id"]}"]')
        assert page.inner_text("h1") == "My sessions"
        ids = page.eval_on_selector_all(".session-card",
                                        "els => els.map((e) => e.dataset.sessionId)")
        assert ids == [kims["id"]]
        check_a11y(page)
    finally:
        web.client("student").post(f"/v1/sessions/{sams['id']}/end")
        web.client("student2").post(f"/v1/sessions/{kims['id']}/end")


#: The light's cases, each a feedback (or glance) made by hand: what
#: `mdssb.analysis.feedback` reports once there are 10 s of motion.
EXPERTS = {"value": 0.5, "ci_low": 0.4, "ci_high": 0.6, "n_extractions": 12, "too_few": False}
LIGHT_CASES = {
    "green": ({"recommended": "twist", "movements": ["twist", "rock"], "group": "incisor",
               "assessment": {"twist": "as much", "rock": "as much"}},
              "green", "Green: like the experts", "every movement within"),
    "amber": ({"recommended": "twist", "movements": ["twist", "rock"], "group": "incisor",
               "assessment": {"twist": "as much", "rock": "more"}},
              "amber", "Amber: partly like the experts", "rocking: more than the experts"),
    "red": ({"recommended": "twist", "movements": ["twist", "rock"], "group": "incisor",
             "assessment": {"twist": "less", "rock": "as much"}},
            "red", "Red: off the experts", "twisting: less than the experts"),
    "too few": ({"recommended": "compound", "movements": ["twist", "rock", "compound"],
                 "group": "canine", "assessment": {"twist": None, "rock": None, "compound": None},
                 "experts": {k: {**EXPERTS, "n_extractions": 2, "too_few": True}
                             for k in ("twist", "rock", "compound")}},
                "none", "Not compared", "too few expert recordings of canines"),
    "no experts": ({"recommended": "rock", "movements": ["twist", "rock"], "group": "molar",
                    "assessment": {"twist": None, "rock": None},
                    "experts": {"twist": None, "rock": None}},
                   "none", "Not compared", "no expert recordings of molars"),
    "not in the library": ({"recommended": "compound", "movements": ["twist", "rock"],
                            "group": "canine",
                            "assessment": {"twist": "as much", "rock": "as much"}},
                           "none", "Not compared", "the library has no rock+twist primitive"),
    # A glance (GET /v1/sessions): its assessment's keys are the library's kinds.
    "glance, not in the library": ({"recommended": "compound",
                                    "assessment": {"twist": "as much"}},
                                   "none", "Not compared",
                                   "the library has no rock+twist primitive"),
    "glance, no verdict": ({"recommended": "twist", "assessment": {"twist": None}},
                           "none", "Not compared", "no verdict on twisting"),
    "early": ({"recommended": "twist", "evidence": False, "assessment": {"twist": None}},
              "none", "Not compared yet", "after 10 s of motion"),
}


def test_the_light_is_lit_only_by_a_comparison(page, web):
    page.goto(f"{web.url}/")
    page.locator("#token").wait_for()
    reports = {name: {"evidence": True, **report}
               for name, (report, *_) in LIGHT_CASES.items()}
    lights = page.evaluate("""async (reports) => {
        const { light } = await import('/static/js/live.js');
        return Object.fromEntries(Object.entries(reports).map(([k, r]) => [k, light(r)]));
    }""", reports)
    for name, (_, level, text, detail) in LIGHT_CASES.items():
        got = lights[name]
        assert (got["level"], got["text"]) == (level, text), (name, got)
        assert detail in got["detail"], (name, got)


def test_a_refused_class_listing_is_not_asked_again(page, web):
    sign_in_page(page, web, "researcher")
    asked = []
    problem = {"type": "about:blank", "title": "Forbidden", "status": 403,
               "detail": "the researcher role may not do this"}

    def refuse(route):
        asked.append(route.request.url)
        route.fulfill(status=403, content_type="application/problem+json",
                      body=json.dumps(problem))

    page.route("**/v1/sessions?*", refuse)
    page.goto(f"{web.url}/#/class")
    page.locator("main .error-view[data-status='403']").wait_for()
    page.wait_for_timeout(3500)  # two polls' time
    assert len(asked) == 1, asked
    assert "may not do this" in page.inner_text("main")


@pytest.mark.timeout(180)
def test_the_feedback_shown_is_the_latest_and_the_primitives_read_at_tablet_width(
        web, tablet_page, tmp_path, check_a11y):
    """Every feedback updates the sentences, not only one whose meaning changed
    (`new`); and the list of primitives found lays each item apart at 768 px."""
    page = tablet_page
    session = start_session(web, "student", tooth=11, tooth_frame=frame(11, 45, 30.0))
    try:
        open_session(page, web, "researcher", session["id"])
        out = tmp_path / "rig.json"
        # Eight times real time, and not ended: the session stays active, and once the
        # motion stops its feedback keeps coming (once a second), none of it new.
        finished(rig(web, [session], out, duration=30.0, speed=8, seed=45, end=False), out,
                 timeout=120)
        api = web.client("researcher")
        page.wait_for_function("window.__feedback.length >= 2 && "
                               "!window.__feedback[window.__feedback.length - 1].new",
                               timeout=20_000)
        latest = api.get(f"/v1/sessions/{session['id']}").json()["feedback"]
        assert latest["evidence"] and not latest["new"]
        received = page.evaluate("window.__feedback")
        last_new = [f for f in received if f["new"]][-1]
        assert last_new["sentences"] != latest["sentences"]  # else nothing would show it
        page.wait_for_function(
            "(want) => [...document.querySelectorAll('.feedback-sentences p')]"
            ".map((p) => p.textContent).join('\\n') === want.join('\\n')",
            arg=latest["sentences"], timeout=5_000)
        # The announcement is of the last feedback that was new, and no later one.
        assert page.text_content(".feedback-announce") == " ".join(last_new["sentences"])
        # The primitives: each its own box, apart from the next, its number inside it.
        boxes = page.eval_on_selector_all(".timeline-primitives .prim", """els => els.map((e) => {
            const r = e.getBoundingClientRect();
            return {left: r.left, right: r.right, top: r.top, bottom: r.bottom,
                    marker: getComputedStyle(e).listStylePosition,
                    oneLine: r.height < 2.2 * parseFloat(getComputedStyle(e).fontSize)};
        })""")
        assert len(boxes) >= 3, boxes
        width = page.viewport_size["width"]
        for a, b in zip(boxes, boxes[1:], strict=False):
            if abs(a["top"] - b["top"]) < 1:  # on one row: apart by the gap
                assert b["left"] - a["right"] >= 8, (a, b)
            else:  # the next row: below it
                assert b["top"] >= a["bottom"], (a, b)
        assert all(b["marker"] == "inside" and b["right"] <= width and b["oneLine"]
                   for b in boxes), boxes
        assert page.evaluate("document.documentElement.scrollWidth") <= width
        check_a11y(page)
    finally:
        web.client("student").post(f"/v1/sessions/{session['id']}/end")
