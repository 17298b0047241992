"""The live page in a real browser: Debian's chromium driven by Playwright against a real
``hibridge serve`` process (``--names``, a bundle with surrogate trees, a token). Skips with the
reason when there is no browser; ``.ci/run`` installs chromium with apt so CI runs it."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import pytest
from _helpers_service import Served, bundle_with_surrogates

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - the test extra installs it
    sync_playwright = None  # type: ignore[assignment]

pytestmark = [
    pytest.mark.skipif(sync_playwright is None, reason="the playwright package is not "
                       "installed (pip install -e '.[test]')"),
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium on this machine (apt-get install "
                       "chromium; .ci/run does it)"),
    pytest.mark.slow,
]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Any:
    root = tmp_path_factory.getbasetemp() / "runtime_bundles"
    bundle = bundle_with_surrogates(str(root))
    db = tmp_path_factory.mktemp("browser") / "sessions.sqlite"
    with Served(bundle, "--names", "Ana,Ben", "--db", str(db), "--scenario", "mall",
                token="page-token") as s:
        yield s


def _artifacts(tmp_path: Path) -> Path:
    d = Path(os.environ.get("HIBRIDGE_ARTIFACTS") or tmp_path)
    d.mkdir(parents=True, exist_ok=True)
    return d


def test_conversation_in_chromium(served: Served, tmp_path: Path) -> None:
    problems: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        ctx = browser.new_context(viewport={"width": 1200, "height": 900})
        page = ctx.new_page()
        page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}")
                if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
        page.goto(f"{served.base}/?token=page-token")
        page.wait_for_function("document.getElementById('sid').textContent.length > 2")
        # the speaker menu lists the --names people, the first is preselected
        assert page.eval_on_selector_all("#people-list option", "os => os.map(o => o.value)") \
            == ["Ana", "Ben"]
        assert page.input_value("#speaker") == "Ana"
        assert page.input_value("#names") == "Ana,Ben"
        # first load: a placeholder, and the right explanation notice (the bundle has trees)
        assert "No decision yet" in page.inner_text("#decision")
        assert "appear with the first decision" in page.inner_text("#explanation")
        lines = [("Ana", "Hello robot, where is the pharmacy?"),
                 ("Ben", "And is there a cafe near it?"),
                 ("Ana", "Thank you, that helps a lot.")]
        for k, (who, text) in enumerate(lines, start=1):
            page.fill("#speaker", who)
            page.fill("#text", text)
            page.click("#say button")
            page.wait_for_function(f"document.querySelectorAll('#history li').length >= {k}")
        transcript = page.inner_text("#transcript")
        for who, text in lines:
            assert f"{who} → " in transcript and text in transcript
        decision = page.inner_text("#decision")
        assert "p(speak)" in decision and "Top 3 behaviours" in decision
        assert "addressee " in decision
        assert len(page.query_selector_all("#decision .bar")) == 4  # p(speak) + top 3
        explanation = page.inner_text("#explanation pre")
        assert len(explanation) > 20
        history = page.eval_on_selector_all("#history li", "ls => ls.map(l => l.textContent)")
        assert len(history) == 3 and history[0].startswith("after turn ")
        out = _artifacts(tmp_path)
        page.screenshot(path=str(out / "page-1200.png"), full_page=True)
        # at 420 px: one column, bars still visible, labels not clipped
        page.set_viewport_size({"width": 420, "height": 900})
        widths = page.eval_on_selector_all(
            "#decision .bar .track", "ts => ts.map(t => t.getBoundingClientRect().width)")
        assert len(widths) == 4 and min(widths) > 30, widths
        clipped = page.eval_on_selector_all(
            "#decision .bar .label, #decision .bar .value",
            "ls => ls.filter(l => l.scrollWidth > l.clientWidth + 1).map(l => l.textContent)")
        assert clipped == []
        assert page.evaluate("document.documentElement.scrollWidth") <= 421
        page.screenshot(path=str(out / "page-420.png"), full_page=True)
        # the names field emptied: a session that declares nobody (not the server's --names)
        first = page.inner_text("#sid")
        page.fill("#names", "")
        page.click("#people button")
        page.wait_for_function(f"document.getElementById('sid').textContent !== {first!r}")
        page.wait_for_function("document.querySelectorAll('#people-list option').length === 0")
        browser.close()
    assert problems == []
    with served.client() as c:  # what the page showed is what the service stored
        sessions = c.get("/health").json()["sessions"]
        assert sessions >= 1


def test_the_page_resumes_its_session_and_survives_a_restart(tmp_path: Path) -> None:
    """The session id is in the URL's fragment, so a reload shows the same conversation; when
    the server dies the page says so and reconnects by itself when it is back."""
    bundle = bundle_with_surrogates(str(tmp_path.parent / "runtime_bundles"))
    db = tmp_path / "sessions.sqlite"
    args = ("--names", "Ana,Ben", "--db", str(db), "--scenario", "mall")
    first = Served(bundle, *args)
    port = first.port
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        page = browser.new_page()
        try:
            page.goto(f"{first.base}/")
            page.wait_for_function("document.getElementById('sid').textContent.length > 2")
            sid = page.inner_text("#sid").strip("()")
            assert page.url.endswith(f"#session={sid}")
            page.fill("#speaker", "Ana")
            page.fill("#text", "Hello robot, where is the pharmacy?")
            page.click("#say button")
            page.wait_for_function("document.querySelectorAll('#history li').length >= 1")
            page.reload()
            page.wait_for_function("document.querySelectorAll('#history li').length >= 1")
            assert page.inner_text("#sid").strip("()") == sid
            assert "where is the pharmacy?" in page.inner_text("#transcript")
            first.kill()
            page.wait_for_function("document.getElementById('conn').textContent"
                                   ".includes('reconnecting')", timeout=15_000)
            with Served(bundle, *args, port=port):
                page.wait_for_function("document.getElementById('conn').textContent === ''",
                                       timeout=30_000)
                page.fill("#text", "And is there a cafe near it?")
                page.click("#say button")
                page.wait_for_function("document.querySelectorAll('#history li').length >= 2")
                assert "is there a cafe" in page.inner_text("#transcript")
                assert page.inner_text("#sid").strip("()") == sid
        finally:
            first.kill()
            browser.close()


def test_the_docs_pages_request_only_this_server(tmp_path: Path) -> None:
    """Every request /docs and /redoc make goes to this server (ReDoc drew Redocly's logo from
    its CDN), also when opened by a name that is not loopback (where Swagger UI's standalone
    layout, not the one FastAPI's page uses, would ask validator.swagger.io for a badge). The
    name is mapped to 127.0.0.1 inside chromium; any other request is aborted, never sent."""
    bundle = bundle_with_surrogates(str(tmp_path.parent / "runtime_bundles"))
    seen: list[str] = []
    elsewhere: list[str] = []
    with Served(bundle, env={"HIBRIDGE_TOKEN": "docs-token"}, token="docs-token") as server, \
            sync_playwright() as pw:
        name = f"robot-docs.test:{server.port}"  # with a token, the server answers any name

        def only_here(route: Any) -> None:
            if route.request.url.split("/")[2] == name:
                route.continue_()
            else:
                elsewhere.append(route.request.url)
                route.abort()

        browser = pw.chromium.launch(
            executable_path=CHROMIUM, headless=True,
            args=[*ARGS, "--host-resolver-rules=MAP robot-docs.test 127.0.0.1"])
        try:
            page = browser.new_page()
            page.route("**/*", only_here)
            page.on("request", lambda r: seen.append(r.url))
            page.goto(f"http://{name}/docs?token=docs-token")
            page.wait_for_selector(".swagger-ui .opblock")  # the schema was read
            page.wait_for_load_state("networkidle")
            page.goto(f"http://{name}/redoc?token=docs-token")
            page.wait_for_selector("text=API docs by Redocly")
            page.wait_for_load_state("networkidle")
        finally:
            browser.close()
    assert elsewhere == []
    assert all(u.startswith(f"http://{name}/") for u in seen), seen
    paths = {u.split(name, 1)[1] for u in seen}
    assert {"/openapi.json?token=docs-token",
            "/docs-assets/redoc.standalone.js?token=docs-token"} <= paths, paths
