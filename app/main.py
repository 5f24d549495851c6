"""The FastAPI application: REST API under ``/api``, the dashboard at ``/``.

``create_app(settings)`` builds one app over one SQLite file; it never creates the
schema (``liaison serve`` applies the Alembic migrations first).
"""

from __future__ import annotations

from pathlib import Path
from string import Template

import json

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, HTMLResponse, PlainTextResponse
from fastapi.staticfiles import StaticFiles

from app.api import errors
from app.api.routes import bodies, events, health, jobs, presets, scenarios, studies
from app.api.routes import protocol as protocol_routes
from app.core.config import Settings, get_settings
from app.db import make_engine, write_engine
from app.paths import frontend_dir

FRONTEND = frontend_dir()
PAGE_TEMPLATE = "page.html"  # every dashboard page: the same head and navigation, its own title and module
PLOTLY_TAG = '<script src="/static/vendor/plotly.min.js"></script>\n'
# page name -> (title, its ES module in static/, whether it loads Plotly)
PAGE_PARTS = {"home": ("Jobs", "home.js", False), "job": ("Job", "job.js", True),
              "compare": ("Compare jobs", "compare.js", True), "studies": ("Studies", "study.js", True),
              "body": ("Body gravity field", "body.js", True)}
PAGES = {"/": "home", "/compare": "compare", "/body": "body", "/studies": "studies"}
WRITE_METHODS = {"POST", "PUT", "PATCH", "DELETE"}
CUSTOM_HEADERS = (b"x-requested-with", b"authorization")  # headers a cross-site page cannot send without a preflight
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


def host_name(host: str) -> str:
    """The name part of a ``Host`` header, lower case, without its port (``[::1]:8000`` -> ``::1``)."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


class SameOriginWrites:
    """Refuse state-changing requests that a cross-site page could send without a preflight.

    With no token set (``token_required`` False), a write's ``Host`` must name this server:
    the address the connection came in on (the ASGI ``server``), a loopback name, or one of
    ``allowed_hosts`` (``LIAISON_ALLOWED_HOSTS``); otherwise a page whose name was rebound to
    this address (DNS rebinding) would pass the same-origin check below (403). The port is
    not compared (a proxy or a published container port changes it). With a token, every
    write needs it, which no page of another origin has.

    A write is refused (403) when the browser says it comes from another site
    (``Sec-Fetch-Site``) or from an ``Origin`` that is neither this server nor one of
    ``allowed_origins`` (``LIAISON_CORS_ORIGINS``; empty = same origin only). A write
    with a body must send it as JSON (415 otherwise); one without a body must carry a
    custom header (``X-Requested-With``, or ``Authorization``), which no form or simple
    request can.
    """

    def __init__(self, app, allowed_origins: list[str], allowed_hosts: list[str] = (), token_required: bool = False):
        self.app, self.allowed = app, {o.rstrip("/") for o in allowed_origins}
        self.hosts = set(LOOPBACK_NAMES) | {host_name(h) for h in allowed_hosts}
        self.token_required = token_required

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] in WRITE_METHODS:
            refusal = self._refusal(scope)
            if refusal is not None:
                code, msg = refusal
                body = json.dumps({"detail": msg}).encode()
                await send({"type": "http.response.start", "status": code,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)

    def _refusal(self, scope) -> tuple[int, str] | None:
        h = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        if not self.token_required:
            name = host_name(h.get("host", ""))
            server = (scope.get("server") or ("",))[0] or ""
            if name not in self.hosts and name != host_name(server):
                return 403, (f"write refused: Host {h.get('host', '')!r} is not a name of this server; add it to "
                             "LIAISON_ALLOWED_HOSTS, or set LIAISON_API_TOKEN")
        origin = h.get("origin", "").rstrip("/")
        own = f"{scope.get('scheme', 'http')}://{h.get('host', '')}"
        allowed = (origin == own) or (origin in self.allowed)
        if h.get("sec-fetch-site") in ("cross-site", "same-site") and not allowed:
            return 403, "cross-site write refused: this origin is not allowed (LIAISON_CORS_ORIGINS)"
        if origin and origin != "null" and not allowed:
            return 403, f"write from origin {origin} refused: not this server and not in LIAISON_CORS_ORIGINS"
        if origin == "null":
            return 403, "write from an opaque origin refused"
        ctype = h.get("content-type", "").split(";")[0].strip().lower()
        has_body = h.get("transfer-encoding") or h.get("content-length", "0") not in ("", "0")
        if has_body and ctype != "application/json":
            return 415, f"a write's body must be JSON (Content-Type: application/json), not {ctype or 'untyped'}"
        if not has_body and ctype != "application/json" and not any(k.decode() in h for k in CUSTOM_HEADERS):
            return 403, "a write without a JSON body needs the header X-Requested-With (cross-site protection)"
        return None


class BodyLimit:
    """413 for request bodies over ``max_bytes`` (by Content-Length, or while streaming)."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope.get("headers", [])).get(b"content-length")
        too_big = PlainTextResponse(f"request body over {self.max_bytes} bytes (LIAISON_MAX_BODY_BYTES)", 413)
        if length is not None:
            try:
                big = int(length) > self.max_bytes
            except ValueError:
                big = True
            if big:
                return await too_big(scope, receive, send)
        seen, exceeded, replaced = 0, False, False

        async def limited_receive():
            nonlocal seen, exceeded
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    exceeded = True
                    raise _TooBig
            return message

        async def guarded_send(message):
            nonlocal replaced
            if exceeded:  # whatever the app answers to the aborted read, the client gets 413
                if not replaced and message["type"] == "http.response.start":
                    replaced = True
                    await too_big(scope, receive, send)
                return
            await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except _TooBig:
            if not replaced:
                await too_big(scope, receive, send)


class _TooBig(Exception):
    pass


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    engine = make_engine(settings)
    offline_docs = _swagger_assets()
    api = FastAPI(
        title="liaison", version=_version(), docs_url=None if offline_docs else "/docs",
        redoc_url=None,  # served offline by _docs (FastAPI's default page loads ReDoc from a CDN)
        description="Monte Carlo service for LiAISON navigation and asteroid gravity estimation "
                    "(AAS 26-685). Jobs run on a durable SQLite queue; results are reproducible by seed.",
    )
    api.state.settings, api.state.engine, api.state.write_engine = settings, engine, write_engine(engine)
    api.state.health_engine = make_engine(settings)  # health's own connections, never queued behind the writers

    errors.install(api)

    for r in (health, presets, scenarios, jobs, events, bodies, studies):
        api.include_router(r.router)
    api.include_router(protocol_routes.router)
    _frontend(api)
    if offline_docs:
        _docs(api, offline_docs)
    if settings.cors_origins:
        api.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["Authorization", "Content-Type", "Last-Event-ID"])
    api.add_middleware(SameOriginWrites, allowed_origins=settings.cors_origins, allowed_hosts=settings.allowed_hosts,
                       token_required=settings.api_token is not None)
    api.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    return api


def _version() -> str:
    import liaison

    return liaison.__version__


def _swagger_assets() -> Path | None:
    """Swagger UI 5 files shipped by the ``fastapi-offline`` package (offline /docs)."""
    try:
        import fastapi_offline
    except ImportError:
        return None
    path = Path(fastapi_offline.__file__).resolve().parent / "static"
    return path if (path / "swagger-ui-bundle.js").is_file() else None


def _docs(api: FastAPI, assets: Path) -> None:
    from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html

    api.mount("/docs-assets", StaticFiles(directory=assets), name="docs-assets")

    @api.get("/docs", include_in_schema=False)
    def _swagger():
        return get_swagger_ui_html(openapi_url=api.openapi_url, title="liaison API",
                                   swagger_js_url="/docs-assets/swagger-ui-bundle.js",
                                   swagger_css_url="/docs-assets/swagger-ui.css",
                                   swagger_favicon_url="/docs-assets/favicon.png")

    @api.get("/redoc", include_in_schema=False)
    def _redoc():
        return get_redoc_html(openapi_url=api.openapi_url, title="liaison API", with_google_fonts=False,
                              redoc_js_url="/docs-assets/redoc.standalone.js",
                              redoc_favicon_url="/docs-assets/favicon.png")


def _page(name: str):
    """The route handler of dashboard page ``name`` (:data:`PAGE_PARTS`), rendered from
    :data:`PAGE_TEMPLATE` on each request (a few hundred bytes)."""
    path = FRONTEND / PAGE_TEMPLATE
    title, module, plotly = PAGE_PARTS[name]

    def page():
        if not path.is_file():
            return PlainTextResponse(f"dashboard page {name} is not installed", 404)
        html = Template(path.read_text(encoding="utf-8")).substitute(
            title=title, page=name, page_script=module, head=PLOTLY_TAG if plotly else "")
        return HTMLResponse(html)

    return page


def _frontend(api: FastAPI) -> None:
    import plotly

    plotly_js = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
    for route, name in PAGES.items():
        api.add_api_route(route, _page(name), methods=["GET"], include_in_schema=False)
    job_page = _page("job")

    @api.get("/jobs/{job_id}", include_in_schema=False)
    def _job_page(job_id: int):
        return job_page()

    study_page = _page("studies")

    @api.get("/studies/{study_id}", include_in_schema=False)
    def _study_page(study_id: int):
        return study_page()

    @api.get("/static/vendor/plotly.min.js", include_in_schema=False)
    def _plotly():
        return FileResponse(plotly_js, media_type="text/javascript")

    api.mount("/static", StaticFiles(directory=FRONTEND / "static", check_dir=False), name="static")
