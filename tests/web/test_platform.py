"""The web view's platform: sign-in and roles, sign-out, the token-less service, the
offline API reference, the router's not-found and error views, accessibility, the
tablet layout and the keyboard."""

from __future__ import annotations

import io
from urllib.parse import urlsplit

import httpx
import pytest
from PIL import Image, ImageStat
from support import kill_all, start_service

from service.live.transport import free_port

TABLET = {"width": 768, "height": 1024}

NAV = {
    "admin": ["Libraries", "Jobs", "Recordings", "Class", "Progress"],
    "researcher": ["Libraries", "Jobs", "Recordings", "Class", "Progress"],
    "student": ["Libraries", "Recordings", "My sessions", "Progress"],
}


def nav_texts(page) -> list[str]:
    return [t.strip() for t in page.locator("#nav a").all_inner_texts()]


@pytest.mark.parametrize("role", ["admin", "researcher", "student"])
def test_each_role_sees_the_nav_it_may_use(page, web, sign_in, role, screenshot):
    sign_in(page, web, role)
    assert nav_texts(page) == NAV[role]
    name = {"admin": "Ada", "researcher": "Rui", "student": "Sam"}[role]
    assert page.locator("#who .name").inner_text() == name
    assert page.locator("#who .role").inner_text() == role
    assert page.locator("main h1").inner_text() == f"Welcome, {name}"
    if role == "admin":
        screenshot(page, "home")
    page.click("#nav a:text('Libraries')")
    page.wait_for_function("location.hash === '#/libraries'")
    assert page.locator("#nav a[aria-current=page]").inner_text() == "Libraries"


def test_a_session_token_signs_in_straight_to_its_session(page, web, sign_in):
    with web.client("student") as student:
        r = student.post("/v1/sessions", json={"library_id": web.library_id, "tooth": 11})
        assert r.status_code == 201, r.text
        started = r.json()
    try:
        sign_in(page, web, started["token"])
        page.wait_for_function(f"location.hash === '#/sessions/{started['id']}'")
        assert nav_texts(page) == ["This session"]
        assert page.locator("#who .role").inner_text() == "session token"
        # The start page is no page of a session's token: back to its session.
        page.goto(f"{web.url}/#/")
        page.wait_for_function(f"location.hash === '#/sessions/{started['id']}'")
    finally:
        with web.client("student") as student:
            student.post(f"/v1/sessions/{started['id']}/end")


def test_a_wrong_token_is_refused_with_the_services_words(page, web, screenshot):
    page.goto(f"{web.url}/")
    page.fill("#token", "not-a-token")
    page.click("form.sign-in button[type=submit]")
    message = page.locator("form.sign-in .problem-summary[role=alert]")
    message.wait_for()
    assert "unknown token" in message.inner_text()
    assert page.locator("#nav").is_hidden()
    assert page.evaluate("sessionStorage.getItem('mdssb.token')") is None
    screenshot(page, "sign-in-refused")
    # An empty field is refused in the page, beside the field.
    page.fill("#token", "")
    page.click("form.sign-in button[type=submit]")
    page.locator("#token[aria-invalid=true]").wait_for()
    assert page.locator(".field-error").inner_text() == "a token is required"


def test_signing_out_forgets_the_token(page, web, sign_in):
    sign_in(page, web, "researcher")
    page.click("#sign-out")
    page.locator("#token").wait_for()
    assert page.locator("#nav").is_hidden()
    assert page.evaluate("sessionStorage.getItem('mdssb.token')") is None
    page.reload()
    page.locator("#token").wait_for()
    assert page.locator("#nav").is_hidden()


def test_without_tokens_there_is_no_sign_in(browser, tmp_path):
    port = free_port()
    process = start_service(tmp_path, port, workers=0, zenoh_port=free_port())
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    errors = []
    try:
        page = context.new_page()
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: m.type == "error" and errors.append(m.text))
        page.goto(f"http://127.0.0.1:{port}/")
        page.wait_for_selector("#nav a")
        assert nav_texts(page) == NAV["admin"]
        assert page.locator("#token").count() == 0
        assert page.locator("#sign-out").count() == 0
        assert page.locator("#who .role").inner_text() == "admin"
        assert httpx.get(f"http://127.0.0.1:{port}/v1/me").json() == {
            "role": "admin", "name": None, "session_id": None, "auth": False}
    finally:
        context.close()
        kill_all(process)
    assert errors == []


def _variance(png: bytes) -> float:
    return ImageStat.Stat(Image.open(io.BytesIO(png)).convert("L")).var[0]


@pytest.mark.parametrize("path, shown", [
    ("/docs", ".opblock-tag-section .opblock"),
    ("/redoc", ".api-content h1"),
])
def test_the_api_reference_renders_with_no_network(page, web, path, shown, screenshot):
    elsewhere = []

    def only_loopback(route):
        if urlsplit(route.request.url).hostname == "127.0.0.1":
            route.continue_()
        else:
            elsewhere.append(route.request.url)
            route.abort()

    page.context.route("**/*", only_loopback)
    page.goto(f"{web.url}{path}")
    page.locator(shown).first.wait_for(timeout=30_000)
    assert page.locator(shown).first.is_visible()
    if path == "/docs":
        assert page.locator(".opblock").count() > 20  # every operation, listed
        assert "MDSSB service" in page.locator(".info .title").inner_text()
    else:
        assert "MDSSB service" in page.locator(".api-content h1").first.inner_text()
        assert page.locator(".menu-content li").count() > 10
    page.wait_for_load_state("networkidle")
    assert _variance(page.screenshot()) > 100  # not a blank page
    assert elsewhere == []
    screenshot(page, f"api-{path.strip('/')}", full_page=False)


def test_an_unknown_route_says_so(page, web, sign_in, check_a11y):
    sign_in(page, web, "admin")
    page.goto(f"{web.url}/#/no/such/page")
    page.locator("main h1:text('Page not found')").wait_for()
    assert "/no/such/page" in page.locator("main").inner_text()
    assert page.locator("#nav a[aria-current]").count() == 0
    check_a11y(page)


@pytest.mark.parametrize("status, words", [
    (404, "This does not exist"), (403, "Your role may not see or do this")])
def test_an_api_refusal_becomes_an_error_view_in_plain_words(page, web, sign_in, status,
                                                              words):
    sign_in(page, web, "student")
    # A view that lets the API's refusal through, as the page modules do.
    call = (["/v1/libraries/no-such-library", {}] if status == 404
            else ["/v1/jobs", {"method": "POST", "body": {}}])
    page.evaluate("""async ([path, options]) => {
        const core = await import('/static/js/core.js');
        core.route('/failing', async () => { await core.api(path, options); });
        core.navigate('#/failing');
    }""", call)
    view = page.locator(f"main .error-view[data-status='{status}']")
    view.wait_for()
    assert words in view.inner_text()
    assert "The service said" in view.inner_text()


def test_sign_in_and_home_pass_axe(page, web, sign_in, check_a11y, screenshot):
    page.goto(f"{web.url}/")
    page.locator("#token").wait_for()
    check_a11y(page)
    screenshot(page, "sign-in")
    sign_in(page, web, "admin")
    check_a11y(page)


def test_the_tablet_layout_keeps_the_nav_and_scrolls_down_only(tablet_page, web, sign_in,
                                                              check_a11y, screenshot):
    page = tablet_page
    page.goto(f"{web.url}/")
    page.locator("#token").wait_for()
    assert page.evaluate("document.documentElement.scrollWidth") <= TABLET["width"]
    sign_in(page, web, "researcher")
    for link in page.locator("#nav a").all():
        assert link.is_visible()
        box = link.bounding_box()
        assert box["x"] >= 0 and box["x"] + box["width"] <= TABLET["width"]
    assert page.evaluate("document.documentElement.scrollWidth") <= TABLET["width"]
    check_a11y(page)
    screenshot(page, "home-tablet")


def test_the_keyboard_signs_in(page, web):
    page.goto(f"{web.url}/")
    page.locator("#token").wait_for()
    # From the page's first stop, the skip link, Tab goes through the header to the field.
    page.focus(".skip-link")
    focused = []
    for _ in range(10):
        page.keyboard.press("Tab")
        focused.append(page.evaluate(
            "document.activeElement.id || document.activeElement.className"))
        if focused[-1] == "token":
            break
    assert focused == ["brand", "token"]
    page.keyboard.type(web.tokens["admin"])
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.textContent") == "Sign in"
    page.keyboard.press("Shift+Tab")
    page.keyboard.press("Enter")
    page.wait_for_selector("#nav a")
    # The skip link moves focus into the view, and is not taken for a route.
    page.focus(".skip-link")
    page.keyboard.press("Enter")
    assert page.evaluate("document.activeElement.closest('main') !== null")
    assert page.evaluate("location.hash") in ("", "#/")


def test_the_page_names_channels_as_the_library_does():
    """core.js's copy of `mdssb.CHANNEL_LABELS`: one wording wherever a person reads."""
    import json
    import re
    from pathlib import Path

    from mdssb import CHANNEL_LABELS

    core = (Path(__file__).resolve().parents[2] / "service" / "web" / "static" / "js"
            / "core.js").read_text()
    body = re.search(r"export const CHANNEL_LABELS = \{(.*?)\};", core, re.S).group(1)
    pairs = re.findall(r'^\s*(\w+): ("[^"]*"),$', body, re.M)
    assert {k: json.loads(v) for k, v in pairs} == CHANNEL_LABELS


def test_a_fresh_page_asks_who_it_is_without_a_refusal(page, web):
    """The first GET /v1/me carries no token: answered 200 with no role, so the browser
    logs nothing (the `page` fixture fails on a failed /v1/me) and the sign-in shows."""
    answers = []
    page.on("response", lambda r: r.url.startswith(f"{web.url}/v1/") and answers.append(r))
    page.goto(f"{web.url}/")
    page.locator("#token").wait_for()
    assert [(urlsplit(r.url).path, r.status) for r in answers] == [("/v1/me", 200)]
    assert answers[0].json() == {"role": None, "name": None, "session_id": None, "auth": True}
    assert page.locator("#nav").is_hidden()


#: Routes a session's token cannot use, and the API each would have asked.
REFUSED_ROUTES = ["#/libraries", "#/recordings", "#/class", "#/progress", "#/jobs",
                  "#/libraries/some-library"]


@pytest.fixture
def session_token(web):
    with web.client("student") as student:
        r = student.post("/v1/sessions", json={"library_id": web.library_id, "tooth": 12})
        assert r.status_code == 201, r.text
        started = r.json()
    yield started
    with web.client("student") as student:
        student.post(f"/v1/sessions/{started['id']}/end")


def test_a_session_token_is_told_plainly_what_it_cannot_open(page, web, sign_in,
                                                             session_token, check_a11y):
    sign_in(page, web, session_token["token"])
    page.wait_for_selector('.connection[data-connection="open"]')
    asked = []
    page.on("request", lambda r: r.url.startswith(f"{web.url}/v1/") and asked.append(r.url))
    for hash_ in REFUSED_ROUTES:
        page.evaluate("(h) => { location.hash = h; }", hash_)
        view = page.locator("main .not-available[data-role='session']")
        view.wait_for()
        assert page.locator("main h1").inner_text() == "Not available to a session token"
        assert "not available to a session token" in view.inner_text()
        assert "Signed out" not in page.inner_text("main")
        link = view.locator("a")
        assert link.get_attribute("href") == f"#/sessions/{session_token['id']}"
    check_a11y(page)
    page.wait_for_timeout(2000)  # long enough for a poll (1.5 s) to show itself
    assert asked == [], asked
    # Still signed in, with the nav of a session's token.
    assert nav_texts(page) == ["This session"]
    assert page.evaluate("sessionStorage.getItem('mdssb.token')") == session_token["token"]
    page.click("main .not-available a")
    page.wait_for_selector('.connection[data-connection="open"]')


def test_a_session_tokens_401_outside_its_session_is_the_same_plain_view(
        page, web, sign_in, session_token):
    sign_in(page, web, session_token["token"])
    page.wait_for_selector('.connection[data-connection="open"]')
    # A view asking what a session's token is unknown to (a 401), as a page module might.
    page.evaluate("""async () => {
        const core = await import('/static/js/core.js');
        const main = document.getElementById('main');
        try {
            await core.api('/v1/libraries');
        } catch (err) {
            main.replaceChildren();
            core.errorView(main, err);
        }
    }""")
    page.locator("main .not-available[data-role='session']").wait_for()
    assert "Signed out" not in page.inner_text("main")
    page.wait_for_timeout(1000)  # the page's own check of the token (GET /v1/me) is done
    assert page.locator("main .not-available").count() == 1
    assert page.locator("#token").count() == 0
    assert nav_texts(page) == ["This session"]
    assert page.evaluate("sessionStorage.getItem('mdssb.token')") == session_token["token"]


def test_a_chart_of_counts_has_whole_number_ticks(page, web):
    page.goto(f"{web.url}/")
    page.locator("#token").wait_for()
    ticks = page.evaluate("""async () => {
        const core = await import('/static/js/core.js');
        const ticks = (options) => [...core.lineChart({
            series: [{ label: 'share', values: options.t.map(() => 0.5) }], ...options,
        }).querySelectorAll('text.x-tick')].map((t) => t.textContent);
        return {
            two: ticks({ t: [1, 2], integerX: true }),
            one: ticks({ t: [1], integerX: true }),
            many: ticks({ t: Array.from({ length: 37 }, (_, i) => i + 1), integerX: true }),
            plain: ticks({ t: [1, 2] }),
        };
    }""")
    assert ticks["two"] == ["1", "2"]
    assert ticks["one"] == ["1"]
    assert ticks["many"] and all(t.isdigit() for t in ticks["many"]), ticks["many"]
    assert "1.2" in ticks["plain"]  # what the option is for
