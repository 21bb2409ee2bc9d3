"""The FastAPI application: versioned routes under /v1, the web pages at /, jobs in the background."""

from __future__ import annotations

import importlib.util
import logging
from contextlib import asynccontextmanager
from pathlib import Path
from typing import AsyncIterator

import plotly
from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware.trustedhost import TrustedHostMiddleware

from kafo_tuner import __version__
from kafo_tuner.study.results_store import ResultStore
from web import STATIC_DIR

from . import errors
from .cleanup import RetentionThread
from .config import MAX_RECORDING_BYTES, RECORDING_PATH, RECORDING_TYPES, Settings
from .figure_store import FigureStore
from .recording_store import RecordingStore
from .guard import RequestGuard
from .jobs import JobStore
from .routes import router
from .workers import JobManager

PLOTLY_JS = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
_SWAGGER_SPEC = importlib.util.find_spec("swagger_ui")
SWAGGER_DIR = Path(_SWAGGER_SPEC.origin).parent / "static" if _SWAGGER_SPEC and _SWAGGER_SPEC.origin else None

log = logging.getLogger("kafo_tuner.api")

DESCRIPTION = """\
Predict crutch-assisted walking with an active knee-ankle-foot orthosis for a patient and choose the
knee-trajectory setting. Submit a sweep (`POST /v1/sweeps`): the service predicts the locked-knee gait,
then one gait per knee setting of the grid, and reports the clinical measures (foot clearance, stride
length, cadence, hip flexion range of motion), their change against the locked knee, warnings and a
recommended setting with the rule that chose it.

Sweeps are jobs: `202 Accepted` with the job's id, then poll `GET /v1/sweeps/{id}` for status and
progress (predictions done of total). Bad input is answered with `422` naming the field and the rule.
Identical predictions are solved once and read from the results cache afterwards.

Access: when the service has tokens, every route but `/v1/health` needs `Authorization: Bearer TOKEN`
(`401` otherwise), and a client sees, cancels and deletes only its own jobs. Bodies are JSON
(`415` otherwise) of limited size (`413`); a client may have a few sweeps queued or running at once
(`429` with `Retry-After` beyond that). Requests that change state from a page of another origin are
refused (`403`).
"""

TAGS = [{"name": "sweeps", "description": "Submit, follow, cancel, delete and read knee-setting sweeps."},
        {"name": "results", "description": "Files and Plotly figures of a finished sweep."},
        {"name": "service", "description": "Health of the service."}]


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; jobs run in this process' worker pool unless KAFO_WORKERS=0."""
    settings = settings or Settings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = JobStore(settings.database_url)
        manager = JobManager(store, settings) if settings.runs_jobs else None
        figures = FigureStore(settings.cache_dir)
        app.state.store, app.state.manager, app.state.settings = store, manager, settings
        app.state.figures = figures
        retention = (RetentionThread(store, ResultStore(settings.cache_dir), figures, settings.retention_days,
                                     recordings=RecordingStore(settings.cache_dir))
                     if settings.retention_days else None)
        if manager is not None:
            manager.start()
        if retention is not None:
            retention.start()
        try:
            yield
        finally:
            if retention is not None:
                retention.stop()
            if manager is not None:
                manager.stop()
            store.engine.dispose()

    app = FastAPI(title="kafo-tuner", version=__version__, description=DESCRIPTION, openapi_tags=TAGS,
                  lifespan=lifespan, docs_url=None, redoc_url=None, max_body_size=settings.max_body_bytes)
    app.state.settings = settings
    errors.install(app)
    app.add_middleware(RequestGuard, max_body_bytes=settings.max_body_bytes,
                       uploads={RECORDING_PATH: (RECORDING_TYPES, MAX_RECORDING_BYTES)})
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(settings.allowed_hosts), www_redirect=False)
    app.include_router(router)

    @app.get("/static/plotly.min.js", include_in_schema=False)
    def plotly_js() -> FileResponse:
        """plotly.js from the installed plotly package (served locally: the page works offline)."""
        return FileResponse(PLOTLY_JS, media_type="application/javascript")

    if SWAGGER_DIR is not None and SWAGGER_DIR.is_dir():
        app.mount("/static/swagger-ui", StaticFiles(directory=SWAGGER_DIR), name="swagger-ui")
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        """Swagger UI from the installed swagger-ui-py package (no CDN: works offline)."""
        return get_swagger_ui_html(openapi_url="/openapi.json", title="kafo-tuner API",
                                   swagger_js_url="/static/swagger-ui/swagger-ui-bundle.js",
                                   swagger_css_url="/static/swagger-ui/swagger-ui.css",
                                   swagger_favicon_url="/favicon.ico",
                                   swagger_ui_parameters={"persistAuthorization": False})

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> FileResponse:
        return FileResponse(STATIC_DIR / "favicon.svg", media_type="image/svg+xml")

    @app.get("/v1", include_in_schema=False)
    def v1_root() -> RedirectResponse:
        return RedirectResponse("/docs")

    return app
