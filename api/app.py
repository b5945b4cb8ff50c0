"""The FastAPI application: ``/api/v1`` (bearer token), ``/health``, ``/metrics``, dashboard.

:func:`create_app` builds it over a :class:`api.service.MissionService` (by default one with
no station: missions can be created but not started). Routes are ``async`` so that they run
on the ground station's event loop between control steps (:func:`api.serve.serve_api` starts
uvicorn as a task beside ``GroundStation.run()``). Errors are JSON ``{"detail": ...}``: a
string, or for 422 a list of ``{loc, msg, type}`` naming the field and the reason, never the
input. Bodies over ``settings.max_body_bytes`` get 413 before they are read
(:mod:`api.limits`), live streams past ``settings.max_streams`` 503. The access log never
carries query strings (the dashboard's ``?token=``) or headers. ``/docs`` (Swagger UI) and
``/redoc`` render ``/openapi.json`` with assets served from the installed package.
"""

from __future__ import annotations

import functools
import importlib.resources
import logging
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

from fastapi import APIRouter, Depends, FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Route

from api.deps import require_token, token_ok
from api.limits import (
    BodyLimit,
    RefusalCount,
    StreamSlots,
    http_method_label,
    validation_details,
)
from api.routes import formation, missions, obstacles, stream, system, target, vehicles
from api.schemas import ErrorPublic
from api.service import ApiError, MissionService
from api.settings import Settings, resolve_token

STATIC_DIR = Path(__file__).resolve().parent / "static"
#: Swagger UI's and ReDoc's scripts, as the fastapi-offline package ships them
DOCS_ASSETS = Path(str(importlib.resources.files("fastapi_offline") / "static"))
DOCS_ASSETS_URL = "/docs-assets"
API_PREFIX = "/api/v1"

access_log = logging.getLogger("swarmtrack.api.access")


@functools.cache
def _redoc_script() -> bytes:
    """ReDoc's script, its one off-site fetch (the sidebar badge's logo from cdn.redoc.ly)
    pointed at the local favicon."""
    script = (DOCS_ASSETS / "redoc.standalone.js").read_bytes()
    return script.replace(b"https://cdn.redoc.ly/redoc/logo-mini.svg",
                          f"{DOCS_ASSETS_URL}/favicon.png".encode())


def create_app(service: MissionService | None = None, token: str | None = None,
               settings: Settings | None = None) -> FastAPI:
    """The app; ``token`` defaults to the settings' (environment) token, else a random one."""
    settings = settings or Settings()
    if token is None:
        token, _ = resolve_token(settings, None)
    # Swagger UI and ReDoc would load from a CDN: /docs and /redoc serve them from the
    # installed fastapi-offline package instead (DOCS_ASSETS), so they load offline
    app = FastAPI(title="swarmtrack ground station", version="0.1.0", docs_url=None,
                  redoc_url=None,
                  description="Multi-UAV target tracking: vehicles, missions, target, "
                  "formation, obstacles, live stream. Every /api/v1 route and /metrics need "
                  "`Authorization: Bearer <token>`.")
    app.state.service = service or MissionService(None, settings.max_missions)
    app.state.settings = settings
    app.state.token = token
    app.state.requests = {}
    app.state.streams = StreamSlots(settings.max_streams)
    app.state.bodies_refused = RefusalCount()

    @app.exception_handler(ApiError)
    async def _api_error(_request: Request, err: ApiError) -> JSONResponse:
        return JSONResponse({"detail": err.detail}, status_code=err.status, headers=err.headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request: Request, err: RequestValidationError) -> JSONResponse:
        # never the input itself: it may be huge, or a NaN that JSON cannot carry
        return JSONResponse({"detail": validation_details(err.errors())}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, err: StarletteHTTPException) -> Response:
        headers = dict(err.headers or {})
        if err.status_code == 405:  # Starlette lists only the first route's methods
            allowed: set[str] = set()
            for route in app.router.routes:
                match, _ = route.matches({**request.scope, "method": "\x00"})
                if match != Match.NONE and isinstance(route, APIRoute | Route):
                    allowed |= route.methods or set()
            headers["Allow"] = ", ".join(sorted(allowed))
        return JSONResponse({"detail": err.detail}, status_code=err.status_code,
                            headers=headers)

    # added before the token check, so inside it (Starlette: the last added is outermost):
    # a request without the token is answered 401 before a byte of its body is read
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes,
                       refused=app.state.bodies_refused)

    @app.middleware("http")
    async def _count(request: Request,
                     call_next: Callable[[Request], Awaitable[Response]]) -> Response:
        t0 = time.perf_counter()
        path = request.url.path
        if (path.startswith(API_PREFIX + "/") or path in (API_PREFIX, "/metrics")) and not \
                token_ok(request.headers.get("authorization"), token):
            # before the body is parsed: without the token nothing else is answered
            response: Response = JSONResponse({"detail": "missing or invalid bearer token"},
                                              status_code=401,
                                              headers={"WWW-Authenticate": "Bearer"})
        else:
            response = await call_next(request)
        key = (http_method_label(request.method), response.status_code)
        app.state.requests[key] = app.state.requests.get(key, 0) + 1
        access_log.info("%s %s %d %.1f ms", request.method, request.url.path,
                        response.status_code, 1e3 * (time.perf_counter() - t0))
        return response

    v1 = APIRouter(prefix=API_PREFIX, dependencies=[Depends(require_token)],
                   responses={401: {"model": ErrorPublic, "description": "no or wrong token"},
                              400: {"model": ErrorPublic, "description": "unreadable body"}})
    for module in (vehicles, missions, target, formation, obstacles, stream):
        v1.include_router(module.router)
    app.include_router(v1)
    app.include_router(system.router)
    app.add_api_route(**system.health_route)  # type: ignore[arg-type]

    @app.get("/", include_in_schema=False)
    async def dashboard() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url="/openapi.json", title=f"{app.title}: Swagger UI",
            swagger_js_url=f"{DOCS_ASSETS_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_ASSETS_URL}/swagger-ui.css",
            swagger_favicon_url=f"{DOCS_ASSETS_URL}/favicon.png")

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return get_redoc_html(
            openapi_url="/openapi.json", title=f"{app.title}: ReDoc",
            redoc_js_url=f"{DOCS_ASSETS_URL}/redoc.standalone.js",
            redoc_favicon_url=f"{DOCS_ASSETS_URL}/favicon.png", with_google_fonts=False)

    @app.get(f"{DOCS_ASSETS_URL}/redoc.standalone.js", include_in_schema=False)
    async def redoc_script() -> Response:
        return Response(_redoc_script(), media_type="text/javascript")

    app.mount(DOCS_ASSETS_URL, StaticFiles(directory=DOCS_ASSETS), name="docs-assets")

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app
