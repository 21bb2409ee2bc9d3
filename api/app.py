"""The FastAPI application: versioned routes under /v1, the web pages at /, jobs in the background."""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager
from typing import AsyncIterator

from fastapi import FastAPI
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from pathlib import Path

import plotly

from kafo_tuner import __version__
from web import STATIC_DIR

from .config import Settings

PLOTLY_JS = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
from .jobs import JobStore
from .routes import router
from .workers import JobManager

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
"""

TAGS = [{"name": "sweeps", "description": "Submit, follow, cancel and read knee-setting sweeps."},
        {"name": "results", "description": "Files and Plotly figures of a finished sweep."},
        {"name": "service", "description": "Health of the service."}]


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; jobs run in this process' worker pool unless KAFO_WORKERS=0."""
    settings = settings or Settings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = JobStore(settings.database_url)
        manager = JobManager(store, settings) if settings.runs_jobs else None
        app.state.store, app.state.manager, app.state.settings = store, manager, settings
        if manager is not None:
            manager.start()
        try:
            yield
        finally:
            if manager is not None:
                manager.stop()
            store.engine.dispose()

    app = FastAPI(title="kafo-tuner", version=__version__, description=DESCRIPTION, openapi_tags=TAGS,
                  lifespan=lifespan)
    app.include_router(router)
    @app.get("/static/plotly.min.js", include_in_schema=False)
    def plotly_js() -> FileResponse:
        """plotly.js from the installed plotly package (served locally: the page works offline)."""
        return FileResponse(PLOTLY_JS, media_type="application/javascript")

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    @app.get("/v1", include_in_schema=False)
    def v1_root() -> RedirectResponse:
        return RedirectResponse("/docs")

    return app
