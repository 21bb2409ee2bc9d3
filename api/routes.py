"""Routes under /v1: sweeps as jobs, their results, figures and files, health.

Every route but /v1/health needs the caller's bearer token when tokens are configured
(``access.current_client``); a client sees, cancels and deletes only its own jobs.
"""

from __future__ import annotations

import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, HTTPException, Path as PathParam, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from kafo_tuner import __version__
from kafo_tuner.gait.observed import ObservedGait
from kafo_tuner.gait.patterns import available_patterns
from kafo_tuner.study.results_store import ResultStore
from kafo_tuner.model.subject import Device, Subject
from kafo_tuner.study.sweep import KNEE_DEFAULTS, MAX_SETTINGS, MESHES, SweepResult, expand_grid

from .access import Client, current_client
from .cleanup import remove_job
from .config import MAX_RECORDING_BYTES, RECORDING_TYPES
from .figure_store import FigureStore
from .jobs import Job, JobStore, QuotaExceeded
from .recording_store import RecordingStore
from .schemas import (ErrorBody, FigureSet, Health, JobCreated, JobLinks, JobList, JobStatus, JobSummary,
                      Progress, RecordingCreated, SweepRequest, ValidationErrorBody, ValidationReport, iso)

RETRY_AFTER_S = 60
MAX_OFFSET = 1_000_000_000

AUTH = {401: {"model": ErrorBody, "description": "No valid bearer token (when the service has tokens)."}}
INVALID = {422: {"model": ValidationErrorBody, "description": (
    "Invalid input: per field, where (loc), the rule (msg) and a short excerpt of the value.")}}
BODY = {413: {"model": ErrorBody, "description": "Request body too large."},
        415: {"model": ErrorBody, "description": "The body is not JSON (Content-Type: application/json)."}}
UNSAFE = {403: {"model": ErrorBody, "description": "Refused: sent from a page of another origin."},
          415: {"model": ErrorBody, "description": "A body or content type other than JSON was sent."}}
NOT_FOUND = {404: {"model": ErrorBody, "description": "No such job (of this client) or setting."}}
NOT_READY = {409: {"model": ErrorBody, "description": "The job has no results yet (or none for this setting)."}}
GONE = {410: {"model": ErrorBody, "description": "The prediction is no longer in the results cache."}}

HOST = {400: {"description": "The Host header is not one of the service's names (KAFO_ALLOWED_HOSTS).",
              "content": {"text/plain": {"schema": {"type": "string"}}}}}

router = APIRouter(prefix="/v1", responses={**HOST, **INVALID})
jobs_router = APIRouter(dependencies=[Depends(current_client)], responses={**AUTH})
JobId = Annotated[str, PathParam(description="Job id returned by POST /v1/sweeps.", max_length=64,
                                 examples=["3f1c0a9e-8d1b-4f5e-9a43-0c2b8e7d6f10"])]
Label = Annotated[str, PathParam(description="'baseline' (locked knee) or the setting's grid index (0, 1, ...).",
                                 max_length=16,
                                 examples=["baseline", "0"])]

SWEEP_EXAMPLES = {
    "k_a sweep": {"summary": "Maximum knee flexion 20-50 deg (the study's sweep)", "value": {
        "subject": {"mass_kg": 72.0, "height_m": 1.72, "sex": "male", "hip_capacity": 0.8},
        "device": {"knee_motor_peak_torque_nm": 34.0}, "grid": {"k_a": [20, 30, 40, 50]},
        "pattern": "four_point_alternating", "settings": {"preset": "clinician"}}},
    "two parameters": {"summary": "k_a x t_c, the preview preset for a quick look", "value": {
        "subject": {"mass_kg": 54.0, "height_m": 1.62, "sex": "female"}, "grid": {"k_a": [30, 40], "t_c": [0.6, 0.7]},
        "settings": {"preset": "preview"}}},
    "invalid": {"summary": "Refused with 422: knee phase not monotonic", "value": {
        "subject": {"mass_kg": 72.0, "height_m": 1.72, "sex": "male"}, "grid": {"k_a": [30], "k_s": [3.0]}}},
}


# ---------------------------------------------------------------------------- helpers

def _store(request: Request) -> JobStore:
    return request.app.state.store


def _results(request: Request) -> ResultStore:
    return ResultStore(request.app.state.settings.cache_dir)


def _figures(request: Request) -> FigureStore:
    return request.app.state.figures


def _recordings(request: Request) -> RecordingStore:
    return RecordingStore(request.app.state.settings.cache_dir)


def _refused(loc: tuple[str, ...], msg: str, given: Any = None) -> RequestValidationError:
    """A 422 naming one field, in the shape of every other refused field."""
    return RequestValidationError([{"loc": ("body", *loc), "msg": msg, "type": "value_error", "input": given}])


def _with_recording(request: Request, body: SweepRequest) -> SweepRequest:
    """The request with its uploaded recording under ``observed`` (the request's own observed fields laid over it);
    422 naming ``recording`` if no such upload, ``observed`` if the two disagree."""
    if body.recording is None:
        return body
    stored = _recordings(request).get(body.recording)
    if stored is None:
        raise _refused(("recording",), "no uploaded recording of this id; upload the .mot again "
                                       "(POST /v1/recordings)", body.recording)
    try:
        observed = stored.overlaid(body.observed)
    except ValueError as err:  # pydantic's ValidationError too
        why = "; ".join(e["msg"] for e in err.errors()) if hasattr(err, "errors") else str(err)
        raise _refused(("observed",), f"does not agree with the recording {stored.recording.source}: {why}") from None
    return body.model_copy(update={"observed": observed})


def _links(job_id: str) -> JobLinks:
    base = f"/v1/sweeps/{job_id}"
    return JobLinks(self=base, cancel=f"{base}/cancel", figures=f"{base}/figures", page=f"/?job={job_id}")


def _summary_fields(job: Job) -> dict[str, Any]:
    progress = Progress(done=job.done, total=job.total, current=job.current)
    return {"id": job.id, "status": job.status, "request": job.request, "progress": progress,
            "error": job.error, "attempts": job.attempts, "cancel_requested": job.cancel_requested,
            "created_at": iso(job.created_at), "started_at": iso(job.started_at), "finished_at": iso(job.finished_at),
            "links": _links(job.id)}


def _job_or_404(request: Request, job_id: str, client: str) -> Job:
    job = _store(request).get(job_id, client=client)
    if job is None:
        raise HTTPException(404, f"no sweep job with id {job_id!r}")
    return job


def _result_or_409(job: Job) -> SweepResult:
    if job.result is None:
        raise HTTPException(409, f"sweep job {job.id} is {job.status}: no results yet")
    return SweepResult.model_validate(job.result)


def _setting(result: SweepResult, label: str) -> Any:
    try:
        return result.find(label)
    except KeyError as exc:
        raise HTTPException(404, str(exc.args[0])) from None


def _prediction(request: Request, result: SweepResult, label: str) -> tuple[Any, Any]:
    setting = _setting(result, label)
    if setting.prediction_id is None or setting.status in ("invalid", "failed", "cancelled"):
        raise HTTPException(409, f"setting {setting.label!r} has no prediction ({setting.status})")
    pred = _results(request).load_prediction(setting.prediction_id)
    if pred is None:
        raise HTTPException(410, f"prediction {setting.prediction_id} of {setting.label!r} is no longer in the "
                                 "results cache; submit the sweep again to recompute it")
    return setting, pred


@lru_cache(maxsize=8)
def _model(subject_json: str, device_json: str) -> Any:
    from kafo_tuner.model.crutch_model import build_model

    return build_model(Subject.model_validate_json(subject_json), Device.model_validate_json(device_json))


# ---------------------------------------------------------------------------- sweeps

@jobs_router.post("/sweeps", status_code=202, response_model=JobCreated, tags=["sweeps"],
                  summary="Submit a sweep of knee settings",
                  responses={202: {"description": "Queued; poll the job's URL."}, **BODY, **UNSAFE,
                             429: {"model": ErrorBody, "description": (
                                 "This client has as many sweeps queued or running as it may; retry after "
                                 "the Retry-After seconds or cancel one."),
                                 "headers": {"Retry-After": {"schema": {"type": "integer"},
                                                             "description": "Seconds to wait."}}}})
def submit_sweep(request: Request, response: Response, client: Client,
                 body: Annotated[SweepRequest, Body(openapi_examples=SWEEP_EXAMPLES)]) -> JobCreated:
    """Queue a sweep: the locked-knee baseline, then one prediction per setting of the grid."""
    settings = request.app.state.settings
    body = _with_recording(request, body)
    try:
        job = _store(request).create(body.model_dump(mode="json"), total=body.total_predictions, client=client,
                                     max_active=settings.max_active_jobs)
    except QuotaExceeded as exc:
        raise HTTPException(429, f"{exc}; wait, or cancel one", headers={"Retry-After": str(RETRY_AFTER_S)}) from None
    manager = request.app.state.manager
    if manager is not None:
        manager.notify()
    url = f"/v1/sweeps/{job.id}"
    response.headers["Location"] = url
    return JobCreated(id=job.id, status=job.status, url=url, progress=Progress(done=0, total=job.total),
                      links=_links(job.id))


@jobs_router.post("/sweeps/validate", response_model=ValidationReport, tags=["sweeps"],
                  summary="Check a sweep request without submitting it", responses={**BODY, **UNSAFE})
def validate_sweep(request: Request,
                   body: Annotated[SweepRequest, Body(openapi_examples=SWEEP_EXAMPLES)]) -> ValidationReport:
    """The same checks as POST /v1/sweeps; nothing is queued."""
    _with_recording(request, body)
    labels = [p.label for p in expand_grid(body.grid)]
    return ValidationReport(settings=len(labels), predictions=len(labels) + 1, labels=labels)


@jobs_router.get("/sweeps", response_model=JobList, tags=["sweeps"],
                 summary="List this client's sweep jobs, newest first")
def list_sweeps(request: Request, client: Client,
                status: Annotated[Literal["queued", "running", "done", "failed", "cancelled"] | None,
                                  Query(description="Only jobs with this status.")] = None,
                limit: Annotated[int, Query(ge=1, le=200)] = 50,
                offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0) -> JobList:
    """A page of the caller's jobs with their requests, without results."""
    jobs, total = _store(request).list(status, limit, offset, client=client, with_request=True)
    return JobList(items=[JobSummary(**_summary_fields(j)) for j in jobs], total=total, limit=limit, offset=offset)


def _status(job: Job) -> JobStatus:
    return JobStatus(**_summary_fields(job),
                     result=None if job.result is None else SweepResult.model_validate(job.result))


@jobs_router.get("/sweeps/{job_id}", response_model=JobStatus, tags=["sweeps"], responses=NOT_FOUND,
                 summary="Status, progress and (when done) results of a sweep")
def get_sweep(request: Request, job_id: JobId, client: Client) -> JobStatus:
    """The job: status, progress {done, total}, the request, and the results once done."""
    return _status(_job_or_404(request, job_id, client))


@jobs_router.post("/sweeps/{job_id}/cancel", status_code=202, response_model=JobStatus, tags=["sweeps"],
                  responses={**NOT_FOUND, **UNSAFE}, summary="Cancel a sweep")
def cancel_sweep(request: Request, job_id: JobId, client: Client) -> JobStatus:
    """A queued job is cancelled at once; a running one stops its solves and ends 'cancelled'."""
    _job_or_404(request, job_id, client)
    job = _store(request).request_cancel(job_id)
    if job is None:
        raise HTTPException(404, f"no sweep job with id {job_id!r}")
    return _status(job)


@jobs_router.delete("/sweeps/{job_id}", status_code=204, tags=["sweeps"], summary="Delete a sweep and its results",
                    responses={**NOT_FOUND, 403: UNSAFE[403],
                               409: {"model": ErrorBody, "description": "The job is running: cancel it first."}})
def delete_sweep(request: Request, job_id: JobId, client: Client) -> Response:
    """Remove the job, its request and results, its figures and the predictions no other job uses."""
    _job_or_404(request, job_id, client)
    job = remove_job(_store(request), ResultStore(request.app.state.settings.cache_dir), _figures(request), job_id)
    if job is None:
        raise HTTPException(404, f"no sweep job with id {job_id!r}")
    if job.status == "running":
        raise HTTPException(409, f"sweep job {job_id} is running: cancel it first, then delete it")
    return Response(status_code=204)


# ---------------------------------------------------------------------------- results

@jobs_router.get("/sweeps/{job_id}/figures", response_model=FigureSet, tags=["results"],
                 responses={**NOT_FOUND, **NOT_READY}, summary="Dashboard figures of a sweep (Plotly JSON)")
def sweep_figures(request: Request, job_id: JobId, client: Client) -> Response:
    """Measures against the swept parameter, change against locked knee, motor peak torque."""
    job = _job_or_404(request, job_id, client)
    result = _result_or_409(job)

    def make() -> dict[str, Any]:
        from kafo_tuner.study.dashboard import figure_json, summary_figures

        return {k: figure_json(v) for k, v in summary_figures(result).items()}

    return Response(_figures(request).response_body(FigureStore.job_key(job), make), media_type="application/json")


@jobs_router.get("/sweeps/{job_id}/predictions/{label}/figures", response_model=FigureSet, tags=["results"],
                 responses={**NOT_FOUND, **NOT_READY, **GONE}, summary="Figures of one prediction (Plotly JSON)")
def prediction_figures(request: Request, job_id: JobId, label: Label, client: Client) -> Response:
    """Joint angles, ground reactions, knee torque against its limit, 3D stick-figure animation (drawn once)."""
    result = _result_or_409(_job_or_404(request, job_id, client))
    setting = _setting(result, label)
    if setting.prediction_id is None or setting.status in ("invalid", "failed", "cancelled"):
        raise HTTPException(409, f"setting {setting.label!r} has no prediction ({setting.status})")

    def make() -> dict[str, Any]:
        from kafo_tuner.study.dashboard import figure_json
        from kafo_tuner.study.dashboard import prediction_figures as build

        _, pred = _prediction(request, result, label)
        model = _model(result.subject.model_dump_json(), result.device.model_dump_json())
        return {k: figure_json(v) for k, v in build(pred, model, setting.label).items()}

    key = FigureStore.prediction_key(setting.prediction_id, setting.label)
    return Response(_figures(request).response_body(key, make), media_type="application/json")


MEDIA = {"json": "application/json", "mot": "text/plain", "sto": "text/plain"}


@jobs_router.get("/sweeps/{job_id}/predictions/{label}/files/{fmt}", tags=["results"],
                 responses={**NOT_FOUND, **NOT_READY, **GONE,
                       200: {"content": {"application/json": {}, "text/plain": {}},
                             "description": "json: the whole prediction; mot: coordinates (OpenSim motion); "
                                            "sto: torques and ground reactions (OpenSim storage)."}},
            summary="A prediction's files: .mot, .sto or JSON")
def prediction_file(request: Request, job_id: JobId, label: Label, client: Client,
                    fmt: Annotated[Literal["json", "mot", "sto"], PathParam(description="File kind.")]) -> Response:
    """Download one prediction of the sweep."""
    result = _result_or_409(_job_or_404(request, job_id, client))
    setting, pred = _prediction(request, result, label)
    stem = "locked" if setting.index is None else f"setting_{setting.index}"
    headers = {"Content-Disposition": f'attachment; filename="{stem}.{fmt}"'}
    if fmt == "json":
        return JSONResponse(pred.to_dict(), headers=headers)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{stem}.{fmt}"
        (pred.write_mot if fmt == "mot" else pred.write_sto)(str(path))
        text = path.read_text(encoding="utf-8")
    return Response(text, media_type=MEDIA[fmt], headers=headers)


# ---------------------------------------------------------------------------- recordings

@jobs_router.post("/recordings", status_code=201, response_model=RecordingCreated, tags=["sweeps"],
                  summary="Upload a recorded locked-knee trial (OpenSim inverse-kinematics .mot)",
                  max_body_size=MAX_RECORDING_BYTES,
                  openapi_extra={"requestBody": {"required": True, "description": (
                      "The .mot file as is: OpenSim's header ending in 'endheader', a row of column labels "
                      "(time, then coordinates by name), rows of numbers; one gait cycle from left crutch off."),
                      "content": {t: {"schema": {"type": "string"}} for t in RECORDING_TYPES}}},
                  responses={201: {"description": "Stored; give its id as ``recording`` in a sweep request."},
                             413: {"model": ErrorBody, "description": f"Larger than {MAX_RECORDING_BYTES} bytes."},
                             415: {"model": ErrorBody, "description": f"Not sent as {' or '.join(RECORDING_TYPES)}."},
                             **UNSAFE})
async def upload_recording(request: Request,
                           name: Annotated[str, Query(min_length=1, max_length=120, pattern=r"^[^/\\\x00-\x1f]+$",
                                                      description="The file's name, for messages.")] = "trial.mot",
                           ) -> RecordingCreated:
    """Read the trial (422 saying what is wrong with the file) and keep it for sweep requests."""
    content = await request.body()
    try:  # parsed off the event loop: a long file takes a while
        gait = await run_in_threadpool(ObservedGait.from_mot_bytes, content, name)
    except ValueError as err:
        raise _refused((), str(err)) from None
    rec = gait.recording
    return RecordingCreated(id=_recordings(request).put(gait), source=rec.source, rows=len(rec.time),
                            duration_s=rec.time[-1] - rec.time[0], coordinates=sorted(rec.coordinates),
                            observed=gait.model_copy(update={"recording": None}))


# ---------------------------------------------------------------------------- service

@router.get("/health", response_model=Health, tags=["service"], summary="Service health (no token needed)")
def health(request: Request) -> Health:
    """Database reachable, prediction engine importable, where jobs run, job counts."""
    store = _store(request)
    settings = request.app.state.settings
    db_ok = store.ping()
    try:
        from kafo_tuner import predict  # noqa: F401  type: ignore[attr-defined]

        engine = True
    except ImportError:
        engine = False
    manager = request.app.state.manager
    ok = db_ok and engine and (manager is None or manager.runner_error is None)
    return Health(status="ok" if ok else "degraded", version=__version__, database="ok" if db_ok else "unreachable",
                  engine_available=engine, runs_jobs=manager is not None, workers=settings.workers,
                  scheduler=settings.dask_scheduler, jobs=store.counts() if db_ok else {},
                  auth="token" if settings.tokens else "open",
                  max_grid_settings=MAX_SETTINGS, patterns=available_patterns(), meshes=list(MESHES),
                  knee_defaults=KNEE_DEFAULTS)



router.include_router(jobs_router)
