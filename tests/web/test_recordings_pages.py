"""The recordings pages in a browser: the API's filters and paging, one recording's
curves with a library's primitives over them, timed at the features' own rate, and the
upload form: a mistake named beside its field with nothing stored, and a good CSV that
appears in the list."""

from __future__ import annotations

import json
import re
import uuid
from urllib.parse import urlsplit

import numpy as np
import pytest

from mdssb import SAMPLE_ARRAYS, synthetic

COLUMNS = "t,px,py,pz,qw,qx,qy,qz,fx,fy,fz,tx,ty,tz"
#: The page's --danger colour, as getComputedStyle gives it.
DANGER = "rgb(179, 38, 30)"


def shown_seconds(text: str) -> float:
    """A duration as core.js `seconds` writes it ("1.25 s", "1 min 05 s")."""
    m = re.fullmatch(r"(?:(\d+) min )?([\d.]+) s", text)
    assert m, text
    return 60 * int(m.group(1) or 0) + float(m.group(2))


def csv_text(extraction, n: int = 400) -> str:
    """The first ``n`` samples of a synthetic extraction as an upload's CSV."""
    s = extraction.to_dict()["samples"]
    rows = [COLUMNS]
    for i in range(min(n, len(s["t"]))):
        values = [s["t"][i], *s["position"][i], *s["quaternion"][i], *s["force"][i],
                  *s["torque"][i]]
        rows.append(",".join(repr(float(v)) for v in values))
    return "\n".join(rows) + "\n"


@pytest.fixture(scope="module")
def operator_recordings(web):
    """Three recordings of an operator of this module's own, teeth 11, 21 and 36."""
    operator = f"web-rec-{uuid.uuid4().hex[:8]}"
    ids = []
    with web.client("admin") as c:
        for tooth, e in zip((11, 21, 36), synthetic.library(3, seed=11), strict=True):
            body = {**e.to_dict(), "operator": operator, "tooth": tooth}
            r = c.post("/v1/extractions", json=body)
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
    return operator, ids


def shown_ids(page) -> list[str]:
    return page.locator("#recordings-table tbody tr").evaluate_all(
        "rows => rows.map(r => r.dataset.extractionId)")


def api_ids(web, **query) -> tuple[list[str], int]:
    with web.client("researcher") as c:
        page = c.get("/v1/extractions", params=query).json()
    return [e["id"] for e in page["items"]], page["total"]


def test_filters_and_pages_show_what_the_api_lists(page, web, sign_in, operator_recordings,
                                                   check_a11y, screenshot):
    operator, ids = operator_recordings
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/recordings")
    page.wait_for_selector("#recordings-table")
    first, total = api_ids(web, limit=20, offset=0)
    assert shown_ids(page) == first
    assert page.locator("#recordings-table").get_attribute("data-total") == str(total)
    check_a11y(page)
    screenshot(page, "recordings")

    # One operator's recordings, then only its incisors, from the form.
    page.fill("#filter-operator", operator)
    page.click("#recordings-filters button[type=submit]")
    page.wait_for_function(f"location.hash.includes('operator={operator}')")
    page.wait_for_selector(f"#recordings-table tr[data-extraction-id='{ids[2]}']")
    assert shown_ids(page) == ids
    page.select_option("#filter-group", "incisor")
    page.click("#recordings-filters button[type=submit]")
    page.wait_for_function("location.hash.includes('group=incisor')")
    page.wait_for_function("document.querySelectorAll('#recordings-table tbody tr').length === 2")
    assert shown_ids(page) == api_ids(web, operator=operator, group="incisor")[0] == ids[:2]
    groups = page.locator("#recordings-table td[data-col=group]").all_inner_texts()
    assert set(groups) == {"incisor"}

    # Pages of two: the second holds the third, as the API's offset 2 does.
    page.goto(f"{web.url}/#/recordings?operator={operator}&limit=2")
    page.wait_for_function("document.querySelectorAll('#recordings-table tbody tr').length === 2")
    assert shown_ids(page) == ids[:2]
    assert "1–2 of 3" in page.locator(".pager").inner_text()
    page.click(".pager a[rel=next]")
    page.wait_for_function("document.querySelectorAll('#recordings-table tbody tr').length === 1")
    assert shown_ids(page) == api_ids(web, operator=operator, limit=2, offset=2)[0] == ids[2:]
    assert "3–3 of 3" in page.locator(".pager").inner_text()

    # A tooth the API refuses is named beside the filter.
    page.goto(f"{web.url}/#/recordings?tooth=99")
    page.wait_for_selector("#filter-tooth[aria-invalid=true]")
    assert page.locator("#filter-tooth + .field-error").is_visible()


def test_a_recording_shows_its_curves_and_a_librarys_primitives(page, web, sign_in, check_a11y):
    with web.client("researcher") as c:
        eid = c.get(f"/v1/libraries/{web.library_id}").json()["extraction_ids"][0]
        labels = c.get(f"/v1/libraries/{web.library_id}/extractions/{eid}/labels").json()
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/recordings/{eid}?library={web.library_id}")
    page.wait_for_selector("[data-page=recording][data-ready=true]")
    chart = page.locator(".recording-chart svg.chart")
    assert chart.locator("path.series").count() == 3
    legend = page.locator(".recording-chart .chart-legend").text_content()
    assert "twisting" in legend and "rocking" in legend
    assert chart.locator("rect.band").count() == len(labels["primitive_spans"]) > 0
    assert "training labels" in page.locator(".spans").inner_text()
    check_a11y(page)
    # Another channel set: the force, in newtons.
    page.select_option("#recording-channels", "force")
    page.wait_for_selector("[data-page=recording][data-ready=true]")
    assert "force" in page.locator(".recording-chart .chart-legend").text_content()


def test_a_recordings_times_follow_the_rate_of_its_features(page, web, sign_in):
    with web.client("researcher") as c:
        lib = c.get(f"/v1/libraries/{web.library_id}").json()
        eid = lib["extraction_ids"][0]
        labels = c.get(f"/v1/libraries/{web.library_id}/extractions/{eid}/labels").json()
    # The same samples said to be at 50 Hz: every time on the page doubles.
    fs = 50.0

    def at_half_rate(route):
        answer = route.fetch()
        body = answer.json()
        assert body["fs"] == 100.0
        route.fulfill(response=answer, body=json.dumps({**body, "fs": fs}))

    page.route("**/v1/extractions/*/features*", at_half_rate)
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/recordings/{eid}?library={web.library_id}")
    page.wait_for_selector("[data-page=recording][data-ready=true]")
    names = {p["id"]: p["name"] for p in lib["primitives"]}
    samples = {}
    for span in labels["primitive_spans"]:
        name = names[span["primitive"]]
        samples[name] = samples.get(name, 0) + span["end"] - span["start"]
    chips = page.locator(".spans li.kind-chip").all_inner_texts()
    assert len(chips) == len(samples)
    for chip in chips:
        name, shown = re.fullmatch(r"(.+) ×\d+ \((.+)\)", chip.strip()).groups()
        assert shown_seconds(shown) == pytest.approx(samples[name] / fs, abs=0.051), chip
    # The x axis's tick labels (the y axis's are anchored at their end).
    axis = page.locator(".recording-chart svg.chart g.axes text[text-anchor=middle]")
    ticks = axis.all_text_contents()
    last = max(float(t) for t in ticks if re.fullmatch(r"[\d.]+", t))
    assert last > 0.5 * labels["n_samples"] / fs


def test_an_upload_with_mistakes_names_each_beside_its_field(page, web, sign_in, tmp_path,
                                                            check_a11y, screenshot):
    operator = f"web-bad-{uuid.uuid4().hex[:8]}"
    text = csv_text(synthetic.library(1, seed=21)[0], n=50)
    lines = text.splitlines()
    # No torque about the long axis, and a NaN in a force cell.
    header = lines[0].split(",")
    keep = [i for i, name in enumerate(header) if name != "tz"]
    rows = [",".join(line.split(",")[i] for i in keep) for line in lines]
    cells = rows[5].split(",")
    cells[header.index("fx")] = "nan"
    rows[5] = ",".join(cells)
    path = tmp_path / "broken.csv"
    path.write_text("\n".join(rows) + "\n")

    sign_in(page, web, "admin")
    page.goto(f"{web.url}/#/recordings")
    page.wait_for_selector("#upload-form")
    page.set_input_files("#upload-file", str(path))
    page.fill("#upload-tooth", "99")
    page.fill("#upload-operator", operator)
    with page.expect_response(lambda r: urlsplit(r.url).path == "/v1/extractions"
                              and r.request.method == "POST") as answer:
        page.click("#upload-form button[type=submit]")
    assert answer.value.status == 422
    page.wait_for_selector("#upload-form .problem-summary")
    tooth = page.locator("#upload-tooth")
    assert tooth.get_attribute("aria-invalid") == "true"
    assert "quadrant 9" in page.locator("#upload-tooth + .field-error").inner_text()
    file_error = page.locator("#upload-file + .field-error").inner_text()
    assert "samples.torque" in file_error and "'tz' is missing" in file_error
    assert "Nothing was stored" in page.locator("#upload-form .problem-summary").inner_text()
    # The summary is the form's, under its heading; each refused input is outlined in red.
    assert page.locator("#upload-heading + .problem-summary").count() == 1
    for field in ("#upload-tooth", "#upload-file"):
        assert page.locator(field).evaluate("i => getComputedStyle(i).borderTopColor") == DANGER
    check_a11y(page)
    screenshot(page, "upload")
    assert api_ids(web, operator=operator)[1] == 0

    # The missing column back, the NaN left: the recording check names the cell's value.
    lines[5] = ",".join("nan" if i == header.index("fx") else v
                        for i, v in enumerate(lines[5].split(",")))
    path.write_text("\n".join(lines) + "\n")
    page.set_input_files("#upload-file", str(path))
    page.fill("#upload-tooth", "11")
    page.click("#upload-form button[type=submit]")
    page.wait_for_selector("#upload-file + .field-error")
    assert "finite" in page.locator("#upload-file + .field-error").inner_text()
    assert page.locator("#upload-tooth").get_attribute("aria-invalid") is None
    assert api_ids(web, operator=operator)[1] == 0


def npz_file(path, extraction, **changed):
    """``extraction``'s five arrays as a numpy archive, with ``changed`` arrays swapped in."""
    arrays = {name: np.asarray(getattr(extraction, name)) for name in SAMPLE_ARRAYS}
    np.savez(path, **{**arrays, **changed})
    return path


@pytest.mark.parametrize("kind", ["csv", "npz"])
def test_a_good_upload_appears_in_the_list(page, web, sign_in, tmp_path, kind):
    operator = f"web-good-{uuid.uuid4().hex[:8]}"
    path = tmp_path / f"good.{kind}"
    recording = synthetic.library(1, seed=22)[0]
    if kind == "csv":
        path.write_text(csv_text(recording))
    else:
        npz_file(path, recording)
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/recordings?operator={operator}")
    page.wait_for_selector("#upload-form")
    assert page.locator("#recordings-table").count() == 0
    page.set_input_files("#upload-file", str(path))
    page.fill("#upload-tooth", "36")
    page.fill("#upload-operator", operator)
    page.select_option("#upload-level", "student")
    page.fill("#upload-specimen", "jaw-web")
    page.click("#upload-form button[type=submit]")
    page.wait_for_selector(".upload-status a[href^='#/recordings/']")
    ids, total = api_ids(web, operator=operator)
    assert total == 1
    row = page.locator(f"#recordings-table tr[data-extraction-id='{ids[0]}']")
    row.wait_for()
    assert row.locator("td[data-col=tooth]").inner_text() == "36"
    assert row.locator("td[data-col=level]").inner_text() == "student"
    assert page.locator(".field-error").count() == 0


def test_a_student_sees_recordings_but_no_upload(tablet_page, web, sign_in, check_a11y):
    requests = []
    tablet_page.on("request", lambda r: requests.append((r.method, urlsplit(r.url).path)))
    sign_in(tablet_page, web, "student")
    tablet_page.goto(f"{web.url}/#/recordings")
    tablet_page.wait_for_selector("#recordings-table")
    assert tablet_page.locator("#upload-form").count() == 0
    assert tablet_page.evaluate("document.documentElement.scrollWidth") <= 768
    check_a11y(tablet_page)
    assert ("POST", "/v1/extractions") not in requests


def test_an_npz_upload_with_a_nan_is_named_beside_the_file(page, web, sign_in, tmp_path):
    operator = f"web-nan-{uuid.uuid4().hex[:8]}"
    recording = synthetic.library(1, seed=23)[0]
    force = np.array(recording.force, dtype=float)
    force[7, 1] = np.nan
    path = npz_file(tmp_path / "nan.npz", recording, force=force)
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/recordings?operator={operator}")
    page.wait_for_selector("#upload-form")
    page.set_input_files("#upload-file", str(path))
    page.fill("#upload-tooth", "36")
    page.fill("#upload-operator", operator)
    page.select_option("#upload-level", "student")
    page.click("#upload-form button[type=submit]")
    message = page.locator("#upload-file + .field-error")
    message.wait_for()
    assert "force" in message.inner_text()
    assert page.get_attribute("#upload-file", "aria-invalid") == "true"
    assert api_ids(web, operator=operator)[1] == 0  # nothing stored
