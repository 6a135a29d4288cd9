"""The library explorer and the jobs pages in a browser: the seeded library as a
researcher and as a student, its charts' text readable on a desktop and a tablet, a job
submitted from the form and cancelled, a finished job's page, a refused parameter named
beside its input, a sweep's page, and a student kept off the jobs."""

from __future__ import annotations

from urllib.parse import urlsplit

import pytest

#: The page's --danger colour, as getComputedStyle gives it.
DANGER = "rgb(179, 38, 30)"


def pct(x: float) -> str:
    """What the page prints for a share (core.js `pct`)."""
    return f"{x * 100:.1f}%"


# The size each chart's tick labels are shown at, in CSS pixels: the font size times
# the scale of the chart's viewBox (none: drawn at its size), and the label's box.
TICK_SIZES = """(selector) => [...document.querySelectorAll(selector)].map((svg) => {
  const text = svg.querySelector("g.axes text, text.tick");
  const box = svg.viewBox && svg.viewBox.baseVal;
  const scale = box && box.width ? svg.getBoundingClientRect().width / box.width : 1;
  return {px: parseFloat(getComputedStyle(text).fontSize) * scale,
          box: text.getBoundingClientRect().height};
})"""


def tick_sizes(page, selector: str) -> list[dict]:
    sizes = page.evaluate(TICK_SIZES, selector)
    assert sizes, f"no chart at {selector}"
    return sizes


def open_library(page, web):
    page.goto(f"{web.url}/#/libraries/{web.library_id}")
    page.wait_for_selector("[data-page=library][data-ready=true]")


@pytest.fixture(scope="module")
def library(web):
    with web.client("researcher") as c:
        base = f"/v1/libraries/{web.library_id}"
        return {"detail": c.get(base).json(), "prevalence": c.get(f"{base}/prevalence").json(),
                "occurrence": c.get(f"{base}/occurrence").json()}


def test_the_libraries_list_links_each_library_and_its_job(page, web, sign_in, check_a11y):
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/libraries")
    row = page.locator(f"tr[data-library-id='{web.library_id}']")
    row.wait_for()
    with web.client("researcher") as c:
        summary = next(i for i in c.get("/v1/libraries", params={"limit": 1000}).json()["items"]
                       if i["id"] == web.library_id)
    assert row.locator(f"a[href='#/jobs/{summary['job_id']}']").count() == 1
    cells = row.locator("td").all_inner_texts()
    assert cells[1] == str(summary["n_extractions"])
    for kind in set(summary["kinds"]):
        assert f"{summary['kinds'].count(kind)} {kind}" in cells[2]
    check_a11y(page)
    row.locator(f"a[href='#/libraries/{web.library_id}']").click()
    page.wait_for_selector("[data-page=library][data-ready=true]")


def test_a_researcher_browses_the_library(page, web, sign_in, library, check_a11y, screenshot):
    sign_in(page, web, "researcher")
    open_library(page, web)
    detail = library["detail"]

    # Primitives grouped by kind, each named as teachers name it, its mean curve drawn.
    for kind in {p["kind"] for p in detail["primitives"]}:
        group = page.locator(f"section.kind[data-kind='{kind}']")
        names = group.locator("article.primitive h4").all_inner_texts()
        assert names == [p["name"] for p in detail["primitives"] if p["kind"] == kind]
    for p in detail["primitives"]:
        card = page.locator(f"article.primitive[data-primitive-id='{p['id']}']")
        assert card.locator("svg.chart path.series").count() == len(detail["channels"])
        assert card.locator("svg.chart path.spread").count() == len(detail["channels"])
        assert card.locator("svg.chart path.series").first.get_attribute("d").count("L") > 10
        assert str(p["n_instances"]) in card.locator("dl.facts").first.inner_text()
        # Cluster labels only for researchers, collapsed.
        details = card.locator("details.researchers")
        assert details.get_attribute("open") is None
        assert " → ".join(map(str, p["labels"])) in details.text_content()

    # The evidence warnings, in full, where they are seen first.
    assert detail["warnings"], "the seeded library has thin groups"
    warnings = page.locator("section.warnings li.warning")
    assert warnings.count() == len(detail["warnings"])
    assert warnings.first.is_visible()
    assert detail["warnings"][0]["message"] in warnings.first.inner_text()
    screenshot(page, "library")

    # The prevalence heatmap: the page's numbers are the API's.
    prev = library["prevalence"]
    table = page.locator("#prevalence-table")
    assert table.locator("thead th[scope=col]").count() == 1 + len(prev["primitives"]) + 1
    for g, group in enumerate(prev["groups"]):
        row = table.locator(f"tr[data-group='{group}']")
        assert row.locator("th[scope=row]").count() == 1
        unexplained = row.locator("td[data-col=unexplained]")
        assert unexplained.locator(".share").inner_text() == pct(prev["unexplained"][g])
        assert pct(prev["unexplained_ci_low"][g]) in unexplained.inner_text()
        shown = float(unexplained.get_attribute("data-value"))
        assert shown == pytest.approx(prev["unexplained"][g])
        for c, pid in enumerate(prev["primitives"]):
            cell = row.locator(f"td[data-col='{pid}']")
            assert cell.locator(".share").inner_text() == pct(prev["values"][g][c])
            assert cell.evaluate("td => getComputedStyle(td).backgroundColor") != ""
    movement = page.locator("#movement-table")
    bm = prev["by_movement"]
    for g, group in enumerate(bm["groups"]):
        for m, kind in enumerate(bm["movements"]):
            cell = movement.locator(f"tr[data-group='{group}'] td[data-col='{kind}']")
            assert cell.locator(".share").inner_text() == pct(bm["values"][g][m])
    occ = library["occurrence"]
    unexplained_row = page.locator("#occurrence-table tr[data-primitive-id=unexplained]")
    # text_content: the section below the first screens is not laid out until scrolled to.
    assert [t.strip() for t in unexplained_row.locator("td").all_text_contents()] == \
        [pct(v) for v in occ["unexplained"]]
    page.locator("#prevalence-heading").scroll_into_view_if_needed()
    screenshot(page, "prevalence")

    # The Fourier baseline: a peak per group and channel, one density chart per channel.
    assert page.locator("#fourier-table tbody tr").count() == len(prev["groups"])
    assert page.locator("section.fourier svg.chart").count() == len(detail["channels"])

    # A training recording's segmentation, drawn from its labels.
    page.select_option("#segmentation-extraction", index=1)
    page.wait_for_selector("svg.timeline rect.span")
    eid = detail["extraction_ids"][0]
    with web.client("researcher") as c:
        labels = c.get(f"/v1/libraries/{web.library_id}/extractions/{eid}/labels").json()
    assert page.locator("svg.timeline rect.span").count() == len(labels["primitive_spans"])
    assert page.locator("svg.timeline rect.segment").count() == len(labels["segment_labels"])
    check_a11y(page)


@pytest.mark.parametrize("viewport", ["page", "tablet_page"])
def test_the_charts_text_is_readable_on_a_desktop_and_a_tablet(viewport, request, web, sign_in):
    page = request.getfixturevalue(viewport)
    sign_in(page, web, "researcher")
    open_library(page, web)
    page.select_option("#segmentation-extraction", index=1)
    page.wait_for_selector("svg.timeline text.tick")
    for selector in ("article.primitive svg.chart", "section.fourier svg.chart", "svg.timeline"):
        for size in tick_sizes(page, selector):
            assert 9 <= size["px"] <= 16 and 9 <= size["box"] <= 19, (selector, size)
    # Each legend is a list that wraps inside its card, not a row running past it.
    overflow = page.evaluate("""() => [...document.querySelectorAll(".chart-legend")]
      .filter((ul) => {
        const card = ul.closest("article, figure").getBoundingClientRect();
        return [...ul.children].some((li) => li.getBoundingClientRect().right > card.right + 1);
      }).length""")
    assert overflow == 0
    legend = page.locator("article.primitive .chart-legend").first.inner_text()
    assert "twisting" in legend and "rocking" in legend
    # The segmentation's caption: its kind chips on a line of their own, then the words.
    caption = page.locator(".timeline-figure figcaption")
    caption.scroll_into_view_if_needed()
    # Painted once on screen (the section's content-visibility): then it has its text.
    page.wait_for_function("document.querySelector('.timeline-caption').innerText !== ''")
    words = caption.locator("p.timeline-caption")
    assert words.inner_text().startswith("Training labels: ")
    chips = caption.locator("ul.kind-chips").bounding_box()
    assert words.bounding_box()["y"] >= chips["y"] + chips["height"] - 0.5


def test_a_student_browses_the_library_without_any_job(page, web, sign_in, library, check_a11y):
    requests = []
    page.on("request", lambda r: requests.append(urlsplit(r.url).path))
    sign_in(page, web, "student")
    open_library(page, web)
    assert page.locator("article.primitive svg.chart path.series").count() > 0
    assert page.locator("#prevalence-table td[data-col=unexplained]").count() == \
        len(library["prevalence"]["groups"])
    assert page.locator("section.warnings li.warning").count() == len(library["detail"]["warnings"])
    # The job that made it is named, not linked: a student may not open jobs.
    assert page.locator(".library-header a[href^='#/jobs']").count() == 0
    assert not [p for p in requests if p.startswith("/v1/jobs")]
    check_a11y(page)


def test_the_library_page_at_tablet_width(tablet_page, web, sign_in, check_a11y):
    sign_in(tablet_page, web, "researcher")
    open_library(tablet_page, web)
    width = tablet_page.evaluate("document.documentElement.scrollWidth")
    assert width <= 768, "the page scrolls sideways; only wide tables may, inside their box"
    check_a11y(tablet_page)


def test_a_student_gets_no_jobs_page_and_no_jobs_request(page, web, sign_in, check_a11y):
    requests = []
    page.on("request", lambda r: requests.append(urlsplit(r.url).path))
    sign_in(page, web, "student")
    assert page.locator("#nav a[href='#/jobs']").count() == 0
    page.goto(f"{web.url}/#/jobs")
    page.wait_for_selector("[data-page=jobs].not-for-role")
    assert "for teachers" in page.locator("main").inner_text()
    assert page.locator("#job-form").count() == 0
    check_a11y(page)
    assert not [p for p in requests if p.startswith("/v1/jobs")], requests


def submitted_job(page, click) -> dict:
    with page.expect_response(lambda r: urlsplit(r.url).path == "/v1/jobs"
                              and r.request.method == "POST") as answer:
        click()
    return answer.value


def test_a_job_submitted_from_the_form_is_cancelled(page, web, sign_in, check_a11y, screenshot):
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/jobs")
    page.wait_for_selector("#job-form")
    check_a11y(page)
    # Many refits: still running when it is cancelled.
    page.locator("details.more-params summary").click()
    page.fill("[name='params.n_bootstrap']", "200")
    response = submitted_job(page, lambda: page.click("#job-form button[type=submit]"))
    assert response.status == 202, response.text()
    job = response.json()
    assert job["params"]["n_bootstrap"] == 200 and job["params"]["m_sim"] == "auto"
    assert job["filter"] == {"operator_level": "expert", "successful": True}
    row = page.locator(f"tr[data-job-id='{job['id']}']")
    row.wait_for()
    screenshot(page, "jobs")
    row.locator("button.cancel").click()
    page.wait_for_selector(f"tr[data-job-id='{job['id']}'][data-status=cancelled]", timeout=60_000)
    assert row.locator(".job-status").inner_text() == "cancelled"
    assert row.locator("button.cancel").count() == 0
    with web.client("researcher") as c:
        assert c.get(f"/v1/jobs/{job['id']}").json()["status"] == "cancelled"


def test_a_finished_library_jobs_page_shows_its_facts_and_nothing_stray(page, web, sign_in,
                                                                        library, check_a11y):
    job_id = library["detail"]["job_id"]
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/jobs/{job_id}")
    page.wait_for_selector("[data-page=job][data-status=succeeded]")
    text = page.locator("main").inner_text()
    for stray in ("null", "undefined", "[object"):
        assert stray not in text, f"{stray!r} on the page:\n{text}"
    headings = page.locator(".job-detail h2").all_inner_texts()
    assert headings == ["Parameters", "Recordings used"]
    assert page.locator(".job-detail .problem-summary").count() == 0
    check_a11y(page)


def test_a_refused_parameter_is_named_beside_its_input(page, web, sign_in, check_a11y):
    sign_in(page, web, "admin")
    with web.client("admin") as c:
        before = c.get("/v1/jobs", params={"limit": 1}).json()["total"]
    page.goto(f"{web.url}/#/jobs")
    page.wait_for_selector("#job-form")
    page.fill("[name='params.m_sim']", "-1")
    # In the collapsed group: the error opens it.
    page.locator("[name='params.n_bootstrap']").evaluate("i => { i.value = '500'; }")
    page.fill("[name='filter.tooth']", "99")
    response = submitted_job(page, lambda: page.click("#job-form button[type=submit]"))
    assert response.status == 422
    # The answer is in: the page shows it once it has read it.
    page.wait_for_selector("#job-form .problem-summary")
    m_sim = page.locator("[name='params.m_sim']")
    assert m_sim.get_attribute("aria-invalid") == "true"
    message = page.locator("#" + m_sim.get_attribute("aria-describedby").split()[-1])
    assert message.is_visible() and "positive number" in message.inner_text()
    # The message follows its own input, not another one.
    assert m_sim.evaluate("i => i.nextElementSibling.classList.contains('field-error')")
    bootstrap = page.locator("[name='params.n_bootstrap']")
    assert bootstrap.is_visible() and bootstrap.get_attribute("aria-invalid") == "true"
    assert page.locator("[name='filter.tooth']").get_attribute("aria-invalid") == "true"
    # Each message once, beside its field: the summary, under the form's heading, only
    # says where to look.
    summary = page.locator("#job-form .problem-summary")
    assert summary.inner_text() == "Please correct the fields marked below."
    assert page.locator("#job-form-heading + .problem-summary").count() == 1
    # A refused text input is outlined in red, as a refused textarea is.
    assert m_sim.evaluate("i => getComputedStyle(i).borderTopColor") == DANGER
    check_a11y(page)
    with web.client("admin") as c:
        assert c.get("/v1/jobs", params={"limit": 1}).json()["total"] == before
    # Fixed, it goes through and the messages are gone.
    page.fill("[name='params.m_sim']", "auto")
    page.fill("[name='params.n_bootstrap']", "0")
    page.fill("[name='filter.tooth']", "")
    page.fill("[name='params.n_iter']", "abc")
    response = submitted_job(page, lambda: page.click("#job-form button[type=submit]"))
    assert response.status == 422
    page.wait_for_selector("[name='params.n_iter'][aria-invalid=true]")
    assert page.locator(".field-error").count() == 1
    assert page.locator("[name='params.n_iter']").get_attribute("aria-invalid") == "true"


def test_a_sweep_runs_from_the_form_and_shows_its_scores(page, web, sign_in, check_a11y):
    sign_in(page, web, "researcher")
    page.goto(f"{web.url}/#/jobs")
    page.wait_for_selector("#job-form")
    page.check("#job-kind-sweep")
    page.fill("[name='grid.l_seg']", "50, 100")
    page.fill("[name='grid.m_sim']", "auto")
    page.locator("details.more-params summary").click()
    page.fill("[name='params.n_bootstrap']", "0")
    response = submitted_job(page, lambda: page.click("#job-form button[type=submit]"))
    assert response.status == 202, response.text()
    job = response.json()
    assert job["kind"] == "sweep" and job["grid"]["l_seg"] == [50, 100]
    row = page.locator(f"tr[data-job-id='{job['id']}']")
    # Progress is polled every second until it is done; then the result is linked.
    page.wait_for_selector(f"tr[data-job-id='{job['id']}'][data-status=succeeded]", timeout=120_000)
    row.locator("a[href^='#/sweeps/']").click()
    page.wait_for_selector("[data-page=sweep][data-ready=true]", timeout=30_000)
    assert page.locator("#sweep-table tbody tr").count() == 2
    assert page.locator("img.api-figure").evaluate("img => img.complete && img.naturalWidth > 0")
    check_a11y(page)
    # The sweep job's own page lists its grid.
    page.goto(f"{web.url}/#/jobs/{job['id']}")
    page.wait_for_selector("[data-page=job][data-status=succeeded]")
    assert page.locator(".job-detail h2").all_inner_texts() == \
        ["Parameters", "Recordings used", "Grid"]
    assert "[object" not in page.locator("main").inner_text()
