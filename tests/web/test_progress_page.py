"""A student's progress: their ended sessions per tooth group and the trend of their
movement shares against the experts'."""

from __future__ import annotations

import pytest
from test_live_pages import finished, frame, rig, sign_in_page, start_session


@pytest.fixture(scope="module")
def two_ended(web, tmp_path_factory):
    """Two ended sessions of Kim's (incisors, 12 s of motion each), from a rig process."""
    out = tmp_path_factory.mktemp("progress")
    sessions = []
    for tooth, seed in ((11, 43), (21, 44)):  # one after the other: two points of a trend
        s = start_session(web, "student2", tooth=tooth, tooth_frame=frame(tooth, seed, 12.0))
        finished(rig(web, [s], out / f"{seed}.json", duration=12.0, speed=0, seed=seed,
                     tooth=tooth, ender="student2"), out / f"{seed}.json", timeout=120)
        sessions.append(s)
    for s in sessions:
        state = web.client("student2").get(f"/v1/sessions/{s['id']}").json()
        assert state["state"] == "ended" and state["feedback"]["final"]
    return [s["id"] for s in sessions]


def check_progress(page, ids):
    section = page.wait_for_selector('.progress-group[data-group="incisor"]')
    rows = page.eval_on_selector_all(
        '.progress-group[data-group="incisor"] table.sessions tbody tr',
        "els => els.map((e) => e.dataset.sessionId)")
    assert [i for i in rows if i in ids] == ids  # both, oldest first
    assert section.query_selector(".trend-chart svg path.series")
    trend = page.locator('table.trend[data-group="incisor"] tbody tr')
    assert trend.count() >= 1
    words = trend.locator(".trend-word").all_inner_texts()
    assert all(w != "not compared" for w in words), words
    # Each session's light has its words, never its colour alone.
    assert all(t.split(":")[0] in ("Green", "Amber", "Red", "Not compared yet", "Not compared")
               for t in page.locator(".progress-group .light").all_inner_texts())
    # The x axis counts sessions: whole numbers only.
    ticks = section.eval_on_selector_all(".trend-chart svg text.x-tick",
                                         "els => els.map((e) => e.textContent)")
    assert ticks == ["1", "2"], ticks


@pytest.mark.timeout(180)
def test_a_student_sees_their_own_sessions_and_trend(web, page, two_ended, check_a11y,
                                                     screenshot):
    sign_in_page(page, web, "student2")
    page.goto(f"{web.url}/#/progress")
    check_progress(page, two_ended)
    assert page.inner_text("h1") == "My progress"
    assert page.locator("select#student").count() == 0
    check_a11y(page)
    screenshot(page, "progress")


@pytest.mark.timeout(180)
def test_a_teacher_picks_the_student(web, tablet_page, two_ended, check_a11y):
    sign_in_page(tablet_page, web, "researcher")
    tablet_page.goto(f"{web.url}/#/progress")
    tablet_page.wait_for_selector("select#student")
    assert "Kim" in tablet_page.locator("select#student option").all_inner_texts()
    tablet_page.select_option("select#student", "Kim")
    check_progress(tablet_page, two_ended)
    assert "student=Kim" in tablet_page.url
    check_a11y(tablet_page)
