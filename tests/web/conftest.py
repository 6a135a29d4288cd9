"""Browser tests of the web view: one seeded service per run, Debian's chromium.

`web` is a real `mdssb serve` with four named tokens and a library of twelve expert
extractions; `browser` drives /usr/bin/chromium through Playwright (which downloads no
browser here); `page` and `tablet_page` fail the test on any error in the page's
console; `check_a11y` runs axe-core (tests/web/vendor) on what is shown; `screenshot`
writes docs/screenshots/ for `make screenshots` and nothing otherwise.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from support import expert_library_over_http, kill_all, start_service  # noqa: E402

from service.live.transport import free_port  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
AXE = Path(__file__).resolve().parent / "vendor" / "axe.min.js"
SCREENSHOTS = ROOT / "docs" / "screenshots"
TOKENS = {"admin": "adm-token", "researcher": "res-token", "student": "stu-token",
          "student2": "stu2-token"}
NAMES = {"admin": ("admin", "Ada"), "researcher": ("researcher", "Rui"),
         "student": ("student", "Sam"), "student2": ("student", "Kim")}
DESKTOP = {"width": 1280, "height": 800}
TABLET = {"width": 768, "height": 1024}


@dataclass
class Web:
    """The service the browser tests share.

    Attributes
    ----------
    url : str
        ``http://127.0.0.1:<port>``, no trailing slash.
    tokens : dict
        The bearer token of "admin", "researcher", "student" and "student2".
    library_id : str
        A library built by a real job over twelve synthetic expert extractions.
    zenoh_endpoint : str
        Where the service's Zenoh listens (loopback only), for a rig.
    data_dir : Path
        The service's data directory (its log is ``service.log`` in it).
    """

    url: str
    tokens: dict
    zenoh_endpoint: str
    data_dir: Path
    library_id: str = ""
    clients: list = field(default_factory=list, repr=False)

    def client(self, role: str) -> httpx.Client:
        """An HTTP client of the service bearing the token of ``role``."""
        c = httpx.Client(base_url=self.url, timeout=60,
                         headers={"Authorization": f"Bearer {self.tokens[role]}"})
        self.clients.append(c)
        return c


@pytest.fixture(scope="session")
def web(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("web-service")
    port, zenoh_port = free_port(), free_port()
    tokens = ",".join(f"{NAMES[role][0]}:{token}:{NAMES[role][1]}"
                      for role, token in TOKENS.items())
    log = open(data_dir / "service.log", "ab")  # noqa: SIM115 - open for the whole run
    process = start_service(data_dir, port, zenoh_port=zenoh_port, tokens=tokens, log=log)
    service = Web(url=f"http://127.0.0.1:{port}", tokens=dict(TOKENS), data_dir=data_dir,
                  zenoh_endpoint=f"tcp/127.0.0.1:{zenoh_port}")
    try:
        service.library_id = expert_library_over_http(service.client("admin"))
        yield service
    finally:
        for c in service.clients:
            c.close()
        kill_all(process)
        log.close()


# Per module, not per session: Playwright's sync API holds an asyncio loop running in
# the thread while it is started, and a test run after the browser tests in the same
# process (a chosen order, or files spread over workers) may call asyncio.run().
@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        raise RuntimeError(f"{CHROMIUM} is missing: install Debian's chromium "
                           "(apt-get install chromium); Playwright downloads none here")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        yield chromium
        chromium.close()


def _page(browser, web, viewport):
    """A page in a context of its own, and the errors its console reported."""
    context = browser.new_context(viewport=viewport)
    page = context.new_page()
    errors = []
    me = f"{web.url}/v1/me"
    # /v1/me refusals of a token the page sent (a wrong token signing in), and the
    # browser's reports of failed /v1/me requests.
    me_refused, me_failed = [], []

    def on_response(response):
        if response.url.startswith(me) and response.status == 401 and \
                "authorization" in response.request.headers:
            me_refused.append(response.url)

    def on_console(message):
        if message.type != "error":
            return
        # The browser reports each 4xx/5xx the API answers as an error of its own; the
        # page shows those (a refused token, a 403), so only the page's own count. Not
        # so for /v1/me, which every load asks first, without a token: it answers 200
        # then, so its failure is an error unless it refused a token the page sent.
        where = (message.location or {}).get("url", "")
        if message.text.startswith("Failed to load resource") and where.startswith(me):
            me_failed.append(f"console: {message.text} ({where})")
            return
        if message.text.startswith("Failed to load resource") and \
                where.startswith(f"{web.url}/v1/"):
            return
        errors.append(f"console: {message.text} ({where})")

    page.on("response", on_response)
    page.on("console", on_console)
    page.on("pageerror", lambda error: errors.append(f"page error: {error}"))
    return context, page, (errors, me_refused, me_failed)


def _closed(context, reported):
    errors, me_refused, me_failed = reported
    context.close()
    errors = errors + me_failed[len(me_refused):]
    assert errors == [], "the page reported errors:\n" + "\n".join(errors)


@pytest.fixture
def page(browser, web):
    context, page, errors = _page(browser, web, DESKTOP)
    yield page
    _closed(context, errors)


@pytest.fixture
def tablet_page(browser, web):
    context, page, errors = _page(browser, web, TABLET)
    yield page
    _closed(context, errors)


def _sign_in(page, web, role: str):
    """Sign in on ``/`` with the token of ``role`` (a key of ``web.tokens``, or a token
    itself, such as a live session's) and wait for the nav; the page."""
    page.goto(f"{web.url}/")
    page.fill("#token", web.tokens.get(role, role))
    page.click("form.sign-in button[type=submit]")
    page.wait_for_selector("#nav a")
    return page


@pytest.fixture
def sign_in():
    return _sign_in


def _check_a11y(page):
    """Assert axe-core finds no serious or critical violation on what ``page`` shows."""
    page.add_script_tag(path=str(AXE))
    result = page.evaluate("() => axe.run(document, {resultTypes: ['violations']})")
    bad = [v for v in result["violations"] if v["impact"] in ("serious", "critical")]
    lines = [f"{v['impact']} {v['id']}: {v['help']} at "
             + ", ".join(" ".join(n["target"]) for n in v["nodes"][:5]) for v in bad]
    assert bad == [], "accessibility violations:\n" + "\n".join(lines)


@pytest.fixture
def check_a11y():
    return _check_a11y


def _screenshot(page, name: str, full_page: bool = True) -> None:
    """docs/screenshots/<name>.png of the whole page (or of the viewport, with
    ``full_page=False``), when MDSSB_SCREENSHOTS is set."""
    if os.environ.get("MDSSB_SCREENSHOTS"):
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SCREENSHOTS / f"{name}.png"), full_page=full_page)


@pytest.fixture
def screenshot():
    return _screenshot
