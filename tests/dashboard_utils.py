"""Helpers for the dashboard browser tests: the real service as a subprocess, and a
Chromium page that records console errors, page errors and non-local requests."""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlparse

ROOT = Path(__file__).resolve().parent.parent
SCREENSHOTS = ROOT / "artifacts" / "screenshots"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
LOCAL_HOSTS = {"127.0.0.1", "localhost", "::1", "[::1]"}


def require_browser():
    """Playwright's sync API, or skip the calling test module when it cannot run here.

    Call at module level. In CI a missing Chromium is an error, not a skip: .ci/run
    installs Debian's chromium, and the browser tests must run there.
    """
    import pytest

    playwright_sync = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            raise RuntimeError(f"{CHROMIUM} is missing in CI; .ci/run should have installed it")
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)", allow_module_level=True)
    return playwright_sync


@contextmanager
def chromium():
    """Debian's Chromium, headless, through Playwright (``executable_path``: browser
    downloads fail here), closed on exit: the one place the browser tests launch it."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


VIEWPORT = {"width": 1366, "height": 768}  # a laptop screen


@contextmanager
def guarded_page(browser, *, timeout_ms: float = 30_000, **context):
    """A page in a new context of ``browser`` (``context``: ``new_context``'s arguments), with
    a :class:`Guard` on it as ``page.guard``. On a normal exit the context is closed and the
    guard's checks run (after a failing block only the context is closed)."""
    ctx = browser.new_context(**context)
    try:
        page = ctx.new_page()
        page.set_default_timeout(timeout_ms)
        page.guard = Guard(page)
        yield page
    finally:
        ctx.close()
    page.guard.check()


def service_fixture(data_name: str):
    """A module-scoped ``service`` fixture: the real service (:class:`Service`, one worker) on
    its own data dir under ``data_name``, stopped after the module."""
    import pytest

    @pytest.fixture(scope="module")
    def service(tmp_path_factory):
        svc = Service(tmp_path_factory.mktemp(data_name) / "data").start()
        yield svc
        svc.stop()

    return service


_SHARED: dict = {}  # the Chromium the browser tests share while they run one after another


def shared_browser():
    """The headless Chromium (:func:`chromium`) that the browser tests of a run share, launched
    on first use (again if it was lost). Each test opens its own context in it, so no page,
    cookie or storage passes from one test to the next; what is shared is only the browser
    process, whose launch costs seconds. conftest.py runs the browser tests one after another
    and closes it (:func:`close_shared_browser`) before the next test that is not one: while
    Playwright's sync API is open, ``asyncio.run`` cannot run in the process."""
    b = _SHARED.get("browser")
    if b is None or not b.is_connected():
        close_shared_browser()
        cm = chromium()
        _SHARED["browser"] = cm.__enter__()
        _SHARED["cm"] = cm
    return _SHARED["browser"]


def close_shared_browser() -> None:
    cm = _SHARED.pop("cm", None)
    _SHARED.pop("browser", None)
    if cm is not None:
        cm.__exit__(None, None, None)


def browser_fixture():
    """A module-scoped ``browser`` fixture: the run's one headless Chromium (:func:`shared_browser`)."""
    import pytest

    @pytest.fixture(scope="module")
    def browser():
        yield shared_browser()

    return browser


def page_fixture(**page_options):
    """A ``page`` fixture: a fresh :func:`guarded_page` of the module's ``browser`` per test
    (``page_options``: its ``timeout_ms`` and context arguments; the viewport is
    :data:`VIEWPORT` unless given)."""
    import pytest

    page_options.setdefault("viewport", VIEWPORT)

    @pytest.fixture
    def page(browser):
        with guarded_page(browser, **page_options) as pg:
            yield pg

    return page


def browser_fixtures(data_name: str, **page_options):
    """The three fixtures of a browser test module, bound at its top level:
    ``service, browser, page = browser_fixtures("name", timeout_ms=60_000)``
    (:func:`service_fixture`, :func:`browser_fixture`, :func:`page_fixture`)."""
    return service_fixture(data_name), browser_fixture(), page_fixture(**page_options)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    """``python -m app.cli serve`` on a free port with its own data dir (one worker)."""

    def __init__(self, data_dir: Path, port: int | None = None, log_path: Path | None = None):
        self.data_dir, self.port = Path(data_dir), port or free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.log_path = log_path or (self.data_dir.parent / f"serve-{self.port}.log")
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 180.0) -> "Service":
        env = {**os.environ, "LIAISON_LEASE_S": "6", "PYTHONUNBUFFERED": "1"}
        env.pop("LIAISON_API_TOKEN", None)
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port),
             "--data-dir", str(self.data_dir), "--workers", "1"],
            cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"service exited with {self.proc.returncode}; see {self.log_path}")
            try:
                if self.get("/api/health").get("status") == "ok":
                    return self
            except (OSError, ValueError):
                pass
            time.sleep(0.3)
        raise RuntimeError(f"service did not become healthy in {timeout} s; see {self.log_path}")

    def stop(self, timeout: float = 20.0) -> None:
        """SIGTERM to the serve process (it stops its workers), SIGKILL to its group if stuck."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)
        self._log.close()

    def request(self, method: str, path: str, body: dict | None = None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"} if data else
                                     {"X-Requested-With": "tests"})  # body-less writes need a custom header
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.loads(r.read() or b"null")

    def get(self, path: str):
        return self.request("GET", path)

    def wait_job(self, job_id, timeout: float = 120.0) -> dict:
        """The job once it has finished. The wait follows the work: it fails only when the job
        makes no progress (no trial done, no change of status) for ``timeout`` s, so a loaded
        machine that runs the trials slowly does not fail it."""
        deadline, seen = time.monotonic() + timeout, None
        while time.monotonic() < deadline:
            job = self.get(f"/api/jobs/{job_id}")
            if job["status"] in ("succeeded", "failed", "cancelled"):
                return job
            progress = (job["status"], (job.get("progress") or {}).get("trials_done"))
            if progress != seen:
                deadline, seen = time.monotonic() + timeout, progress
            time.sleep(0.3)
        raise TimeoutError(f"job {job_id} made no progress in {timeout} s (last: {seen})")

    def job_progress(self, job_id) -> tuple:
        """What moves while a job works: its status, trials done and step events stored."""
        job = self.get(f"/api/jobs/{job_id}")
        return job["status"], (job.get("progress") or {}).get("trials_done"), self.step_events(job_id)

    def step_events(self, job_id) -> int:
        import sqlite3

        con = sqlite3.connect(f"file:{self.data_dir / 'liaison.sqlite'}?mode=ro", uri=True, timeout=30)
        try:
            return con.execute("SELECT COUNT(*) FROM event WHERE job_id = ? AND type = 'step'", (job_id,)).fetchone()[0]
        finally:
            con.close()


DONE_STATES = ("succeeded", "failed", "cancelled")

# What moves on a job page while it works through the stream: the step events it has handled,
# the trials it has marked done, the table it draws at the end.
PAGE_PROGRESS = """() => [document.getElementById('live-counters')?.textContent || '',
    document.querySelectorAll('#chips .chip.converged, #chips .chip.outlier').length,
    !!document.getElementById('convergence-table')]"""
PAGE_FINISHED = ("!!document.getElementById('convergence-table') ||"
                 " /succeeded|failed|cancelled/.test(document.getElementById('job-badge')?.textContent || '')")


def wait_page_following_job(page, expression: str, service: Service, job_id, *, what: str, arg=None,
                            stall: float = 120.0, live: bool = True):
    """``page.wait_for_function(expression)`` for as long as the work goes on: it fails when
    neither the job (status, trials done, step events stored) nor the page (step events handled,
    trials marked, the final table) has moved for ``stall`` s, not at a fixed time. On a loaded
    machine the page may handle the stream well behind the job (measured: 14 s behind, the
    renderer busy with 200 step events a second), so the job's end is not the page's.

    ``live``: the condition is about the live phase, so the page reaching the finished job first
    (its badge says so, or its final table is drawn) is a failure, said as such.
    """
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    seen, deadline = None, time.monotonic() + stall
    while True:
        try:
            return page.wait_for_function(expression, arg=arg, timeout=2_000, polling=50)
        except PlaywrightTimeout:
            pass
        if live and page.evaluate(PAGE_FINISHED):
            raise AssertionError(f"the page showed job {job_id} finished before it showed {what}")
        progress = (service.job_progress(job_id), page.evaluate(PAGE_PROGRESS))
        now = time.monotonic()
        if progress != seen:
            seen, deadline = progress, now + stall
        elif now > deadline:
            raise AssertionError(f"neither job {job_id} nor its page moved in {stall} s (last: {seen}) "
                                 f"while waiting for {what}")


class Guard:
    """Collects what must never happen on a dashboard page."""

    def __init__(self, page):
        self.page = page
        self.console_errors: list[str] = []
        self.page_errors: list[str] = []
        self.foreign_requests: list[str] = []
        self.allowed: list[str] = []  # substrings of console errors expected at this moment
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.page_errors.append(str(exc)))
        page.on("request", self._request)

    def _console(self, msg):
        if msg.type == "error":
            text = msg.text
            if not any(a in text for a in self.allowed):
                self.console_errors.append(text)

    def _request(self, req):
        url = urlparse(req.url)
        if url.scheme in ("data", "blob", "about"):
            return
        if url.hostname not in LOCAL_HOSTS:
            self.foreign_requests.append(req.url)

    def check(self):
        assert not self.page_errors, f"uncaught page errors: {self.page_errors}"
        assert not self.console_errors, f"console errors: {self.console_errors}"
        assert not self.foreign_requests, f"requests that leave localhost: {self.foreign_requests}"


def shot(page, name: str, full_page: bool = True) -> Path:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=full_page)
    assert path.stat().st_size > 5_000, path
    return path


def plot_report(page) -> list[dict]:
    """Every Plotly graph on the page: id, trace count, points, title, legend on, size."""
    return page.evaluate(r"""() => Array.from(document.querySelectorAll('.js-plotly-plot')).map(gd => ({
        id: gd.id,
        traces: (gd.data || []).length,
        points: (gd.data || []).reduce((n, t) => n + ((t.x && t.x.length) || (t.z && t.z.length) || 0), 0),
        title: gd.layout && gd.layout.title && gd.layout.title.text,
        legend: !!(gd.layout && gd.layout.showlegend),
        // stacked subplots label only the bottom x axis: any labelled axis counts
        xtitle: Object.keys(gd.layout || {}).filter(k => /^xaxis\d*$/.test(k))
                  .map(k => gd.layout[k].title && gd.layout[k].title.text).filter(Boolean).join(' | '),
        ytitle: Object.keys(gd.layout || {}).filter(k => /^yaxis\d*$/.test(k))
                  .map(k => gd.layout[k].title && gd.layout[k].title.text).filter(Boolean).join(' | '),
        scene: !!(gd.layout && gd.layout.scene && gd._fullLayout && gd._fullLayout.scene),
        width: gd.clientWidth, height: gd.clientHeight,
        svg: !!gd.querySelector('.main-svg'),
    }))""")
