"""FastAPI application: missions, vehicles, health, and the /telemetry WebSocket.

Mission documents are the planner's scenario schema, as JSON or YAML; invalid ones answer
422 with each field path. Requests that contradict what runs (starting twice, vehicles
busy or missing) answer 409 with the reason. Nothing here blocks the event loop.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel

from gcs.api.auth import require_token, websocket_allowed
from gcs.api.errors import LogErrors
from gcs.core import clock
from gcs.core.scenario import ScenarioError, parse_scenario
from gcs.mission.executor import TERMINAL
from gcs.mission.live import LiveFeed, scene, vehicle_views
from gcs.mission.manager import MissionConflictError, MissionManager, MissionNotFoundError

TELEMETRY_PERIOD = 0.2  # s between WebSocket frames unless the client asks for another ?rate=
MAX_TELEMETRY_RATE = 30.0  # Hz
CONSOLE_RATE = 15.0  # Hz: the web console's own rate, above its bar of 10 updates a second
MAX_DOCUMENT = 1 << 20  # bytes
STATIC = Path(__file__).resolve().parents[1] / "console" / "static"
RECORDED_FILES = {"flight.tlog": "application/octet-stream", "result.json": "application/json"}


class FieldError(BaseModel):
    loc: str
    msg: str


class Created(BaseModel):
    id: str
    state: str


class Transition(BaseModel):
    state: str
    at: str
    reason: str | None


class MissionView(BaseModel):
    id: str
    name: str
    state: str
    created_at: str
    document: dict[str, Any]
    reason: str | None
    result: dict[str, Any] | None
    recording: str | None
    options: dict[str, Any]
    transitions: list[Transition]
    progress: dict[str, Any] | None = None


class Health(BaseModel):
    status: str
    vehicles: int
    live_missions: int


def _unprocessable(errors: list[tuple[str, str]]) -> HTTPException:
    return HTTPException(422, [{"loc": loc, "msg": msg} for loc, msg in errors])


def _manager(request: Request) -> MissionManager:
    return request.app.state.manager


Manager = Annotated[MissionManager, Depends(_manager)]
router = APIRouter(prefix="/api/v1", dependencies=[Depends(require_token)])
MISSION_ERRORS = {404: {"description": "no such mission"}, 409: {"description": "conflicts with what runs"}}


async def _document(request: Request) -> dict:
    body = await request.body()
    if len(body) > MAX_DOCUMENT:
        raise HTTPException(413, f"document larger than {MAX_DOCUMENT} bytes")
    kind = request.headers.get("content-type", "application/json").split(";")[0].strip()
    try:
        doc = json.loads(body) if kind == "application/json" else yaml.safe_load(body)
    except (ValueError, yaml.YAMLError) as exc:
        raise _unprocessable([("", f"not valid {'JSON' if kind == 'application/json' else 'YAML'}: {exc}")]) from exc
    if not isinstance(doc, dict):
        raise _unprocessable([("", f"expected a mapping of fields, got {type(doc).__name__}")])
    return doc


@router.post("/missions", status_code=201, response_model=Created,
             responses={422: {"description": "invalid scenario: field paths and messages"}},
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/json": {"schema": {"type": "object"}},
                 "application/yaml": {"schema": {"type": "string"}}}}})
async def upload(request: Request, manager: Manager,
                 land: Annotated[bool, Query(description="land and disarm at the end (default: hold)")] = False):
    """Upload a mission: the scenario document of `gcs plan` (JSON, or YAML with a YAML content type)."""
    doc = await _document(request)
    try:
        mission_id = manager.upload(doc, land)
    except ScenarioError as exc:
        raise _unprocessable(exc.errors) from exc
    return Created(id=mission_id, state="queued")


@router.get("/missions", response_model=list[MissionView])
async def list_missions(manager: Manager):
    return [manager.get(m["id"]) for m in manager.store.all()]


@router.get("/missions/{mission_id}", response_model=MissionView, responses=MISSION_ERRORS)
async def get_mission(mission_id: str, manager: Manager):
    """State, progress while live, the Table 6 result when done, and the failure reason."""
    try:
        return manager.get(mission_id)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None


@router.post("/missions/{mission_id}/start", response_model=MissionView, status_code=202, responses=MISSION_ERRORS)
async def start_mission(mission_id: str, manager: Manager):
    try:
        manager.start(mission_id)
        return manager.get(mission_id)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None
    except MissionConflictError as exc:
        raise HTTPException(409, str(exc)) from None


@router.post("/missions/{mission_id}/abort", response_model=MissionView, responses=MISSION_ERRORS)
async def abort_mission(mission_id: str, manager: Manager):
    """Every vehicle of the mission to hold (or land, if the mission lands)."""
    try:
        await manager.abort(mission_id)
        return manager.get(mission_id)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None
    except MissionConflictError as exc:
        raise HTTPException(409, str(exc)) from None


@router.get("/missions/{mission_id}/scene", responses={404: {"description": "no such mission"}})
async def get_scene(mission_id: str, manager: Manager) -> dict[str, Any]:
    """The mission's map, obstacles, target and formation in the world frame (what the console draws)."""
    try:
        row = manager.get(mission_id)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None
    ex = manager.live.get(mission_id)
    return scene(parse_scenario(row["document"]), getattr(ex, "lift", 0.0))


@router.get("/missions/{mission_id}/files/{name}", response_class=FileResponse,
            responses={200: {"content": {t: {} for t in RECORDED_FILES.values()},
                             "description": "the recorded file"},
                       404: {"description": "no such mission, or nothing recorded yet"}})
async def get_file(mission_id: str, name: Literal["flight.tlog", "result.json"], manager: Manager):
    """A mission's recording: the MAVLink telemetry log (flight.tlog) or its result (result.json)."""
    try:
        row = manager.get(mission_id)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None
    folder = manager.runs / mission_id
    path = folder / name
    if row["state"] == "queued" or not path.is_file():
        raise HTTPException(404, f"mission {mission_id} has no {name} yet")
    live = manager.live.get(mission_id)
    if live is not None and live.state not in TERMINAL:
        raise HTTPException(404, f"mission {mission_id} is still {live.state.value}: {name} is written at its end")
    return FileResponse(path, media_type=RECORDED_FILES[name], filename=f"{mission_id}-{name}")


@router.get("/vehicles")
async def list_vehicles(manager: Manager) -> list[dict[str, Any]]:
    return manager.station.snapshot(clock.now())


@router.get("/vehicles/{sysid}", responses={404: {"description": "no such vehicle"}})
async def get_vehicle(sysid: int, manager: Manager) -> dict[str, Any]:
    v = manager.station.vehicles.get(sysid)
    if v is None:
        raise HTTPException(404, f"no vehicle with sysid {sysid} has been heard")
    return v.state.summary(clock.now())


@router.get("/health", response_model=Health)
async def health(manager: Manager):
    return Health(status="ok", vehicles=len(manager.station.vehicles), live_missions=len(manager.busy_vehicles()))


def _console_missions(manager: MissionManager) -> dict:
    """The live missions the console shows: every one not yet ended, and the newest."""
    items = list(manager.live.items())
    return {mid: ex for k, (mid, ex) in enumerate(items) if ex.state not in TERMINAL or k == len(items) - 1}


async def telemetry(ws: WebSocket):
    """Vehicle states and live missions' progress, every 0.2 s (``?rate=`` Hz for another rate, up to 30).

    ``?view=console`` adds what the web console draws: every vehicle in the world frame (``views``) and,
    per live mission, its scene once, the planned segment, and only the new part of its trails and per-cycle
    series (see gcs.mission.live).
    """
    if not websocket_allowed(ws):
        await ws.close(code=1008)
        return
    await ws.accept()
    manager: MissionManager = ws.app.state.manager
    try:
        rate = float(ws.query_params.get("rate", 1.0 / TELEMETRY_PERIOD))
    except ValueError:
        rate = 1.0 / TELEMETRY_PERIOD
    period = 1.0 / min(max(rate, 0.1), MAX_TELEMETRY_RATE) if math.isfinite(rate) else TELEMETRY_PERIOD
    feed = LiveFeed() if ws.query_params.get("view") == "console" else None
    due = clock.now()
    try:
        while True:
            frame = {"time": clock.wall(), "vehicles": manager.station.snapshot(clock.now()),
                     "missions": [{"id": mid, "state": ex.state.value, "progress": ex.progress.as_dict()}
                                  for mid, ex in manager.live.items()]}
            if feed is not None:
                live = _console_missions(manager)
                origin = next((ex.scenario.origin for ex in reversed(live.values())), None)
                frame["views"] = vehicle_views(manager.station, live, origin)
                frame["live"] = feed.frame(live)
            await ws.send_json(frame)
            due = max(due + period, clock.now() - period)  # on schedule; never a burst after a stall
            await clock.sleep_until(due)
    except (WebSocketDisconnect, RuntimeError):
        return


def create_app(manager: MissionManager, token: str | None) -> FastAPI:
    app = FastAPI(title="Formation GCS", version="1", description=__doc__, openapi_url="/api/v1/openapi.json",
                  docs_url="/api/v1/docs", redoc_url=None)
    app.state.manager, app.state.token = manager, token
    app.add_middleware(LogErrors)
    app.include_router(router)
    app.add_api_websocket_route("/api/v1/telemetry", telemetry)
    if STATIC.is_dir():  # the operator web console: static files, public; every call it makes needs the token
        app.mount("/", StaticFiles(directory=STATIC, html=True), name="console")  # after the API: it matches last
    return app
