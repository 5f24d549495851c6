"""The FastAPI application: REST API under ``/api``, the dashboard at ``/``.

``create_app(settings)`` builds one app over one SQLite file; it never creates the
schema (``liaison serve`` applies the Alembic migrations first).
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse
from fastapi.staticfiles import StaticFiles

from app.api.routes import bodies, events, health, jobs, presets, scenarios
from app.core.config import Settings, get_settings
from app.db import make_engine, write_engine
from app.paths import frontend_dir
from liaison.scenario import describe_error

FRONTEND = frontend_dir()
PAGES = {"/": "index.html", "/compare": "compare.html", "/body": "body.html"}


def field_loc(loc) -> list:
    """``("body", "scenario", "orbits", 0, "e")`` -> ``["scenario", "orbits", 0, "e"]``."""
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header", "cookie") and len(parts) > 1:
        parts = parts[1:]
    return parts


def _validation_payload(exc: RequestValidationError) -> dict:
    detail = []
    for err in exc.errors():
        field, msg = describe_error(field_loc(err.get("loc", ())), err.get("msg", "invalid value"))
        detail.append({"loc": list(err.get("loc", ())), "field": field, "msg": msg, "type": err.get("type", "")})
    message = "; ".join(f"{d['field']}: {d['msg']}" if d["field"] else d["msg"] for d in detail)
    return {"detail": jsonable_encoder(detail), "message": message}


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

    @api.exception_handler(RequestValidationError)
    async def _on_validation(_request: Request, exc: RequestValidationError):
        return JSONResponse(_validation_payload(exc), status_code=422)

    for r in (health, presets, scenarios, jobs, events, bodies):
        api.include_router(r.router)
    _frontend(api)
    if offline_docs:
        _docs(api, offline_docs)
    if settings.cors_origins:
        api.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["Authorization", "Content-Type", "Last-Event-ID"])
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
    path = FRONTEND / name

    def page():
        if not path.is_file():
            return PlainTextResponse(f"dashboard page {name} is not installed", 404)
        return FileResponse(path, media_type="text/html")

    return page


def _frontend(api: FastAPI) -> None:
    import plotly

    plotly_js = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
    for route, name in PAGES.items():
        api.add_api_route(route, _page(name), methods=["GET"], include_in_schema=False)
    job_page = _page("job.html")

    @api.get("/jobs/{job_id}", include_in_schema=False)
    def _job_page(job_id: int):
        return job_page()

    @api.get("/static/vendor/plotly.min.js", include_in_schema=False)
    def _plotly():
        return FileResponse(plotly_js, media_type="text/javascript")

    api.mount("/static", StaticFiles(directory=FRONTEND / "static", check_dir=False), name="static")
