"""FastAPI application: missions, vehicles, forwards, health, and the /telemetry WebSocket.

Mission documents are the planner's scenario schema, as JSON or YAML; invalid ones answer
422 with each field path. Requests that contradict what runs (starting twice, vehicles
busy or missing) answer 409 with the reason. Nothing here blocks the event loop that streams
the setpoints: parsing, validating and the store run on threads (gcs.station.manager), lists are
pages of summaries, and telemetry clients are limited. Browser safety: gcs.station.api.browser.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, Request, WebSocket, WebSocketDisconnect
from fastapi import Path as InPath
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount

from gcs.core import clock
from gcs.core.scenario import Scenario, ScenarioError
from gcs.mission.joining import NewcomerError
from gcs.mission.snapshot import TERMINAL
from gcs.station.api.auth import require_token, websocket_allowed
from gcs.station.api.browser import BrowserGuard
from gcs.station.api.documents import JSON_TYPES, YAML_TYPES, DocumentError
from gcs.station.api.errors import LogErrors
from gcs.station.live import LiveFeed, LiveMission, fleet, vehicle_summary, vehicle_views
from gcs.station.manager import MissionConflictError, MissionManager, MissionNotFoundError, VehicleNotFoundError
from gcs.station.request_worker import document_scene
from gcs.station.timeline import MAX_UPLOAD, TimelineError, mission_timeline, upload_timeline

TELEMETRY_PERIOD = 0.2  # s between WebSocket frames unless the client asks for another ?rate=
MAX_TELEMETRY_RATE = 30.0  # Hz
CONSOLE_RATE = 15.0  # Hz: the web console's own rate, above its bar of 10 updates a second
MAX_DOCUMENT = 1 << 20  # bytes
PAGE = 50  # missions a page of GET /missions unless ?limit= asks for fewer or more
MAX_PAGE = 200
STATIC = Path(__file__).resolve().parents[2] / "console" / "static"
RECORDED_FILES = {"flight.tlog": "application/octet-stream", "result.json": "application/json",
                  "mission.log": "text/plain"}
TERMINAL_NAMES = {s.value for s in TERMINAL}
log = logging.getLogger(__name__)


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


class MissionSummary(BaseModel):
    id: str
    name: str
    state: str
    created_at: str
    reason: str | None
    recording: str | None
    options: dict[str, Any]


class MissionView(MissionSummary):
    document: dict[str, Any]
    recording_error: str | None = None
    result: dict[str, Any] | None
    transitions: list[Transition]
    progress: dict[str, Any] | None = None
    # an interrupted mission's vehicles as last heard: sysid, heard, lost (why), armed, in_air, mode, landed, pos
    # (world ENU m), height_m (over its home)
    vehicles: list[dict[str, Any]] | None = None


class MissionPage(BaseModel):
    total: int
    limit: int
    offset: int
    missions: list[MissionSummary]


class Health(BaseModel):
    status: str
    vehicles: int
    live_missions: int


def _unprocessable(errors: list[tuple[str, str]]) -> HTTPException:
    return HTTPException(422, [{"loc": loc, "msg": msg} for loc, msg in errors])


async def _manager(request: Request) -> MissionManager:
    """Async, as every dependency here: FastAPI runs a plain function on a worker thread, and under concurrent
    requests those threads' starts and GIL hand-offs stall the event loop that streams the setpoints."""
    return request.app.state.manager


Manager = Annotated[MissionManager, Depends(_manager)]
class Problems(BaseModel):
    detail: list[FieldError]


router = APIRouter(prefix="/api/v1", dependencies=[Depends(require_token)], responses={
    401: {"description": "missing or wrong bearer token (GCS_API_TOKEN)"},
    422: {"model": Problems, "description": "invalid parameters or document: each field's path and message"}})
MISSION_ERRORS = {404: {"description": "no such mission"}, 409: {"description": "conflicts with what runs"}}


async def _body(request: Request, limit: int = MAX_DOCUMENT, what: str = "document") -> bytes:
    """The request body, read no further than ``limit`` bytes."""
    length = request.headers.get("content-length", "0")
    if length.isdigit() and int(length) > limit:  # uvicorn refuses a malformed length itself
        raise HTTPException(413, f"{what} larger than {limit} bytes")
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise HTTPException(413, f"{what} larger than {limit} bytes")
    return bytes(body)


async def _json(data) -> Response:
    """``data`` as a JSON response, encoded on a thread (a mission's document may hold 2000 obstacles)."""
    return Response(await asyncio.to_thread(json.dumps, data), media_type="application/json")


async def _mission(manager: MissionManager, mission_id: str) -> dict:
    try:
        return await manager.get(mission_id)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None


DOCUMENT_BODY = {"required": True, "content": {
    **{t: {"schema": {"$ref": "#/components/schemas/Scenario"}} for t in JSON_TYPES},
    **{t: {"schema": {"$ref": "#/components/schemas/Scenario"}} for t in YAML_TYPES[:1]}}}


MISSION_LINKS = {name: {"operationId": op, "parameters": {"mission_id": "$response.body#/id"}} for name, op in (
    ("GetMission", "get_mission"), ("StartMission", "start_mission"), ("AbortMission", "abort_mission"),
    ("GetScene", "get_scene"))}


@router.post("/missions", status_code=201, response_model=Created,
             responses={201: {"links": MISSION_LINKS}, 413: {"description": "larger than 1 MiB"},
                        415: {"description": "not JSON or YAML"}},
             openapi_extra={"requestBody": DOCUMENT_BODY})
async def upload(request: Request, manager: Manager,
                 land: Annotated[bool, Query(description="land and disarm at the end (default: hold)")] = False):
    """Upload a mission: the scenario document of `gcs plan` (JSON, or YAML with a YAML content type)."""
    body = await _body(request)
    try:
        mission_id = await manager.upload(body, land, request.headers.get("content-type"))
    except DocumentError as exc:
        raise HTTPException(exc.status, [{"loc": loc, "msg": msg} for loc, msg in exc.errors]) from None
    except ScenarioError as exc:
        raise _unprocessable(exc.errors) from None
    return Created(id=mission_id, state="queued")


@router.get("/missions", response_model=MissionPage)
async def list_missions(manager: Manager, limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = PAGE,
                        offset: Annotated[int, Query(ge=0, le=2**62)] = 0):
    """A page of mission summaries, newest first; each mission's document and result: GET /missions/{id}."""
    total, missions = await manager.summaries(limit, offset)
    return MissionPage(total=total, limit=limit, offset=offset, missions=missions)


@router.get("/missions/{mission_id}", response_model=MissionView, responses=MISSION_ERRORS)
async def get_mission(mission_id: str, manager: Manager):
    """State, progress while live, the Table 6 result when done, and the failure reason."""
    return await _json(await _mission(manager, mission_id))


async def _accepted(manager, mission_id: str):
    """The mission as it stands, answered 202: what was asked is under way."""
    response = await _json(await _mission(manager, mission_id))
    response.status_code = 202
    return response


@router.post("/missions/{mission_id}/start", response_model=MissionView, status_code=202, responses=MISSION_ERRORS)
async def start_mission(mission_id: str, manager: Manager):
    try:
        await manager.start(mission_id)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None
    except MissionConflictError as exc:
        raise HTTPException(409, str(exc)) from None
    return await _accepted(manager, mission_id)


@router.post("/missions/{mission_id}/abort", response_model=MissionView, responses=MISSION_ERRORS)
async def abort_mission(mission_id: str, manager: Manager):
    """Every vehicle of the mission to hold (or land, if the mission lands); answers once its end is stored."""
    try:
        await manager.abort(mission_id)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None
    except MissionConflictError as exc:
        raise HTTPException(409, str(exc)) from None
    return await _json(await _mission(manager, mission_id))


@router.post("/missions/{mission_id}/pause", response_model=MissionView, status_code=202, responses=MISSION_ERRORS)
async def pause_mission(mission_id: str, manager: Manager):
    """Every vehicle holds its place in the formation: from the next planning cycle (within 0.1 s) the leader brakes
    along its path at the planner's acceleration limit and stays, the formation planned around it; the state becomes
    `paused`."""
    await _act(manager.pause, mission_id)
    return await _accepted(manager, mission_id)


@router.post("/missions/{mission_id}/resume", response_model=MissionView, status_code=202, responses=MISSION_ERRORS)
async def resume_mission(mission_id: str, manager: Manager):
    """The paused mission flies on from where the formation holds; the state becomes `flying`. An `interrupted`
    mission (the station stopped while it flew) is flown again from where its vehicles are: all in the air (OFFBOARD
    taken back, no take-off, the plan from the formation's centre) or all landed at their starts; its state goes
    `preflight` ("resumed after the station restarted"), `flying`, and on to its end. 409 with why it cannot: a
    vehicle not heard, on the ground while others fly, disarmed away from its start, or failing a check."""
    await _act(manager.resume, mission_id)
    return await _accepted(manager, mission_id)


async def _act(action, mission_id: str, *args, missing: str = "") -> None:
    """``action(mission_id, *args)`` of the manager, its refusals answered: 404 for no such mission (or ``missing``,
    a vehicle), 409 why it cannot act now."""
    try:
        await action(mission_id, *args)
    except MissionNotFoundError:
        raise HTTPException(404, f"no mission {mission_id}") from None
    except VehicleNotFoundError:
        raise HTTPException(404, missing) from None
    except MissionConflictError as exc:
        raise HTTPException(409, str(exc)) from None


@router.post("/missions/{mission_id}/vehicles/{sysid}/release", response_model=MissionView, status_code=202,
             summary="Take a vehicle out of a flying mission",
             responses={404: {"description": "no such mission, or no such vehicle in it"},
                        409: {"description": "the mission is not flying, the vehicle has left already, or fewer "
                                             "than the mission's min_vehicles would be left"}})
async def release_vehicle(mission_id: str, sysid: Annotated[int, InPath(ge=1, le=255)], manager: Manager):
    """The vehicle leaves the formation at the next planning cycle (within 0.1 s): it is told to hold where it is and
    its setpoints stop; the others close up, a shape's slots made again for them. The departure shows in the
    mission's progress (`departed`)."""
    await _act(manager.release, mission_id, sysid, missing=f"vehicle {sysid} is not in mission {mission_id}")
    return await _accepted(manager, mission_id)


class Newcomer(BaseModel):
    """A vehicle to take into a flying mission's formation."""

    model_config = {"extra": "forbid"}
    sysid: Annotated[int, Field(ge=1, le=255, description="its MAVLink system id; the station must have heard it")]
    type: Annotated[str, Field(min_length=1, max_length=64, description="one of the vehicle types the mission flies")]
    offset: Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1000, le=1000)]] | None,
                      Field(min_length=3, max_length=3, description="m, east-north-up from the leader: its slot in "
                                                                    "a formation given by offsets (a shape's slots "
                                                                    "are made again: none)")] = None


@router.post("/missions/{mission_id}/vehicles", response_model=MissionView, status_code=202,
             summary="Take a vehicle into a flying mission",
             responses={400: {"description": "a body that cannot be read as JSON"},
                        404: {"description": "no such mission, or the station never heard the vehicle"},
                        409: {"description": "the mission is not flying, the vehicle is in it already, it fails a "
                                             "preflight check, or it stands in the formation's way"},
                        422: {"model": Problems, "description": "a bad body, a type the mission does not fly, or an "
                                                                "offset too near another vehicle's"}})
async def join_vehicle(mission_id: str, newcomer: Newcomer, manager: Manager):
    """The vehicle takes off to the formation's height where it stands, waits for the formation to come by and runs
    up into a free slot (a shape is made again with one more); it must stand ahead of the formation and to one side
    of its way. Each step shows in the mission's progress (`joins`)."""
    try:
        await _act(manager.join, mission_id, newcomer.sysid, newcomer.type, newcomer.offset,
                   missing=f"vehicle {newcomer.sysid} has never been heard by the station")
    except NewcomerError as exc:
        raise _unprocessable([(f"body.{exc.field}", str(exc))]) from None
    return await _accepted(manager, mission_id)


class FleetAnswer(BaseModel):
    acknowledged: list[int]
    failed: list[dict[str, Any]]
    skipped: list[dict[str, Any]]
    seconds: float
    return_altitudes_m: dict[str, float]


FLEET_DOC = ("Sent to every vehicle at once, each retried until it acknowledges: `acknowledged` and `failed` (with "
             "why) list the sysids, `skipped` those it was not for (on the ground, lost), `seconds` from the call to "
             "the last answer. A live mission flying any of them ends first (aborted), its setpoints stopped.")


@router.post("/fleet/land", response_model=FleetAnswer, summary="Land every vehicle where it is",
             description=FLEET_DOC)
async def land_fleet(manager: Manager):
    return await manager.command_fleet("land")


@router.post("/fleet/return", response_model=FleetAnswer, summary="Return every vehicle to its launch point",
             description=FLEET_DOC + " Each vehicle flies PX4's RTL at its own return altitude "
                                     "(`return_altitudes_m`, set as RTL_RETURN_ALT), staggered so that none climbs or "
                                     "descends through the height another crosses it at.")
async def return_fleet(manager: Manager):
    return await manager.command_fleet("return")


@router.post("/vehicles/{sysid}/land", response_model=FleetAnswer, summary="Land one vehicle where it is",
             responses={404: {"description": "the station never heard it"},
                        409: {"description": "it flies in a live mission: release it first"}})
async def land_vehicle(sysid: Annotated[int, InPath(ge=1, le=255)], manager: Manager):
    return await _command_one(manager, "land", sysid)


@router.post("/vehicles/{sysid}/return", response_model=FleetAnswer, summary="Return one vehicle to its launch point",
             responses={404: {"description": "the station never heard it"},
                        409: {"description": "it flies in a live mission: release it first"}})
async def return_vehicle(sysid: Annotated[int, InPath(ge=1, le=255)], manager: Manager):
    return await _command_one(manager, "return", sysid)


async def _command_one(manager, action: str, sysid: int) -> dict:
    try:
        return await manager.command_fleet(action, sysid)
    except VehicleNotFoundError:
        raise HTTPException(404, f"vehicle {sysid} has never been heard by the station") from None
    except MissionConflictError as exc:
        raise HTTPException(409, str(exc)) from None


@router.get("/missions/{mission_id}/scene", responses={404: {"description": "no such mission"}})
async def get_scene(mission_id: str, manager: Manager) -> dict[str, Any]:
    """The mission's map, obstacles, target and formation in the world frame (what the console draws)."""
    row = await _mission(manager, mission_id)
    view = manager.views.get(mission_id)
    return await _json(await manager.work(document_scene, row["document"], 0.0 if view is None else view.snapshot.lift))


async def _recorded(manager: MissionManager, mission_id: str, name: str) -> tuple[dict, Path]:
    """The mission and its recorded file ``name``, or 404 saying why there is none (yet)."""
    row = await _mission(manager, mission_id)
    folder = manager.runs / mission_id
    path = folder / name
    view = manager.views.get(mission_id)
    if view is not None and (view.snapshot.state not in TERMINAL or row["state"] not in TERMINAL_NAMES):
        raise HTTPException(404, f"mission {mission_id} is still {row['state']}: {name} is written at its end")
    if row["state"] == "queued":
        raise HTTPException(404, f"mission {mission_id} is queued: nothing is recorded before it starts")
    if folder.is_symlink() or path.is_symlink():
        raise HTTPException(404, f"mission {mission_id}'s {name} is a symbolic link: only files it wrote are served")
    if not path.is_file():
        raise HTTPException(404, f"mission {mission_id} has no {name}: it ended {row['state']} "
                            f"({row['reason'] or 'no reason recorded'}) without writing it"
                            + (f"; {row['recording_error']}" if row.get("recording_error") else ""))
    return row, path


@router.get("/missions/{mission_id}/files/{name}", response_class=FileResponse,
            responses={200: {"content": {t: {} for t in RECORDED_FILES.values()},
                             "description": "the recorded file"},
                       404: {"description": "no such mission, or nothing recorded yet"}})
async def get_file(mission_id: str, name: Literal["flight.tlog", "result.json", "mission.log"], manager: Manager):
    """A mission's recording: the MAVLink telemetry log (flight.tlog), its result (result.json) or its operational
    log (mission.log)."""
    _, path = await _recorded(manager, mission_id, name)
    return FileResponse(path, media_type=RECORDED_FILES[name], filename=f"{mission_id}-{name}")


REPLAY_DOC = ("Every `step_s` (0.1 s, coarser for a log whose samples would pass 200000 vehicle samples): `t` (s "
              "from the first sample with every vehicle's position), `positions` and `planned` (the setpoint streamed "
              "to it; null where none was live) per vehicle, ENU m, `speed_mps`, `formation_error_m` (worst pair "
              "against the planned positions); per vehicle its `states` (mode, armed, MAV_STATE, lost) from each "
              "change on; `events` (takeoff, landing, reshape, failsafe, loss, regained, arming, mode, mission) with "
              "their time `t`; the log's Table 6 `metrics`.")


@router.get("/missions/{mission_id}/replay", summary="A recorded mission as a timeline to scrub",
            description=REPLAY_DOC + " The events of a mission recorded here come from its mission.log as well.",
            responses={404: {"description": "no such mission, or nothing recorded yet"},
                       422: {"description": "its flight.tlog holds no vehicle positions"}})
async def get_replay(mission_id: str, manager: Manager):
    row, path = await _recorded(manager, mission_id, "flight.tlog")
    return await _timeline(manager.work(mission_timeline, str(path.parent), row["document"],
                                        manager.settings.lost_timeout))


@router.post("/replays", summary="A .tlog from elsewhere as a timeline to scrub", operation_id="replay_upload",
             description=REPLAY_DOC + " The positions are in the local frame of the first vehicle whose home the "
                                      "log gives; the events come from the log alone. Nothing is stored.",
             openapi_extra={"requestBody": {"required": True, "content": {"application/octet-stream": {}}}},
             responses={413: {"description": f"larger than {MAX_UPLOAD >> 20} MiB"},
                        415: {"description": "not application/octet-stream"},
                        422: {"description": "an empty body, not a .tlog, or one that holds no vehicle positions"}})
async def post_replay(request: Request, manager: Manager):
    if (request.headers.get("content-type") or "").split(";")[0].strip() != "application/octet-stream":
        raise HTTPException(415, "send the .tlog (or .tlog.gz) as application/octet-stream")
    body = await _body(request, MAX_UPLOAD, "log")
    if not body:
        raise HTTPException(422, "the body is empty: send the .tlog's bytes")
    return await _timeline(manager.work(upload_timeline, body, manager.settings.lost_timeout))


async def _timeline(work) -> Response:
    """A timeline built in the request worker; one the recording cannot give is a 422 saying why."""
    try:
        return await _json(await work)
    except TimelineError as exc:
        raise HTTPException(422, str(exc)) from None


@router.get("/vehicles")
async def list_vehicles(manager: Manager) -> list[dict[str, Any]]:
    now, timeout = clock.now(), manager.settings.lost_timeout
    return [vehicle_summary(state, signing, now, timeout) for state, signing in fleet(manager.station)]


@router.get("/vehicles/{sysid}", responses={404: {"description": "no such vehicle"}})
async def get_vehicle(sysid: int, manager: Manager) -> dict[str, Any]:
    known = {state.sysid: (state, signing) for state, signing in fleet(manager.station)}
    if sysid not in known:
        raise HTTPException(404, f"no vehicle with sysid {sysid} has been heard")
    return vehicle_summary(*known[sysid], clock.now(), manager.settings.lost_timeout)


@router.get("/health", response_model=Health)
async def health(manager: Manager):
    return Health(status="ok", vehicles=len(manager.station.vehicles), live_missions=len(manager.busy_vehicles()))


@router.get("/forwards")
async def list_forwards(manager: Manager) -> list[dict[str, Any]]:
    """Each other ground station the vehicles' MAVLink is forwarded to: what went there, what came back and was
    routed to a vehicle, and what was dropped, by message type."""
    now = clock.now()
    return [forward.summary(now) for forward in manager.station.forwards]


def _console_missions(manager: MissionManager) -> dict[str, LiveMission]:
    """The live missions the console shows: every one not yet ended, and the newest."""
    items = list(manager.views.items())
    return {mid: view for k, (mid, view) in enumerate(items)
            if view.snapshot.state not in TERMINAL or k == len(items) - 1}


async def telemetry(ws: WebSocket):
    """Vehicle states and live missions' progress, every 0.2 s (``?rate=`` Hz for another rate, up to 30).

    ``?view=console`` adds what the web console draws: every vehicle in the world frame (``views``) and,
    per live mission, its scene once, the planned segment, and only the new part of its trails and per-cycle
    series (see gcs.station.live).
    """
    if not websocket_allowed(ws):
        await ws.close(code=1008)
        return
    clients, limit = ws.app.state.telemetry_clients, ws.app.state.max_telemetry_clients
    await ws.accept()
    if len(clients) >= limit:  # accepted first, so that the client reads why (a refusal before is a bare 403)
        await ws.close(code=1013, reason=f"too many telemetry clients: {limit} are connected (api.max_websockets)")
        return
    clients.add(ws)
    try:
        await _stream(ws)
    finally:
        clients.discard(ws)


async def _stream(ws: WebSocket) -> None:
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
            frame = {"time": clock.wall(), "vehicles": await list_vehicles(manager),
                     "missions": [{"id": mid, "state": s.state.value, "progress": s.progress.as_dict()}
                                  for mid, s in ((m, v.snapshot) for m, v in manager.views.items())]}
            if feed is not None:
                live = _console_missions(manager)
                latest = next((view.snapshot.scenario for view in reversed(live.values())), None)
                frame["views"] = vehicle_views(manager.station, live, manager.settings.lost_timeout, latest)
                frame["live"] = feed.frame(live)
            await ws.send_json(frame)
            due = max(due + period, clock.now() - period)  # on schedule; never a burst after a stall
            await clock.sleep_until(due)
    except (WebSocketDisconnect, RuntimeError):
        return


class _Console(Mount):
    """The console's files at /, after the API and never under /api/: an API path that a route takes with another
    method answers 405, not the files' 404."""

    def matches(self, scope):
        if scope["type"] == "http" and scope["path"].startswith("/api/"):
            return Match.NONE, {}
        return super().matches(scope)


def _allowed_methods(app: FastAPI, scope) -> list[str]:
    """Every method some route takes at this path (Starlette's 405 names the first route's, or the console's)."""
    scope = {**scope, "method": ""}
    routes = [*router.routes, *app.router.routes]  # the API's own: FastAPI wraps an included router's
    methods = {m for r in routes if getattr(r, "methods", None) and r.matches(scope)[0] != Match.NONE
               for m in r.methods}
    return sorted(methods or {"GET", "HEAD"})  # no API route: the console's static files


async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
    headers = dict(exc.headers or {})
    if exc.status_code == 405:
        headers["Allow"] = ", ".join(_allowed_methods(request.app, request.scope))
    return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=headers)


async def _invalid_request(_: Request, exc: RequestValidationError) -> Response:
    """422 for query and path parameters, in the upload's shape: each field's path and message."""
    return JSONResponse({"detail": [{"loc": ".".join(map(str, e["loc"])), "msg": e["msg"]} for e in exc.errors()]},
                        status_code=422)


def _openapi(app: FastAPI):
    """FastAPI's schema, with the mission document's own (what POST /missions takes) among its components."""
    if app.openapi_schema is None:
        spec = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        document = Scenario.model_json_schema(ref_template="#/components/schemas/{model}")
        schemas = spec.setdefault("components", {}).setdefault("schemas", {})
        schemas.update(document.pop("$defs", {}))
        schemas["Scenario"] = document
        app.openapi_schema = spec
    return app.openapi_schema


def create_app(manager: MissionManager, token: str | None, allowed_hosts: list[str] | None = None,
               max_websockets: int = 16) -> FastAPI:
    """``allowed_hosts``: the Host names requests may carry (None: any, see gcs.station.api.browser)."""
    app = FastAPI(title="Formation GCS", version="1", description=__doc__, openapi_url="/api/v1/openapi.json",
                  docs_url="/api/v1/docs", redoc_url=None, generate_unique_id_function=lambda route: route.name,
                  exception_handlers={StarletteHTTPException: _http_error, RequestValidationError: _invalid_request})
    app.state.manager, app.state.token = manager, token
    app.state.telemetry_clients, app.state.max_telemetry_clients = set(), max_websockets
    app.include_router(router)
    app.add_api_websocket_route("/api/v1/telemetry", telemetry)
    if STATIC.is_dir():  # the operator web console: static files, public; every call it makes needs the token
        app.router.routes.append(_Console("/", app=StaticFiles(directory=STATIC, html=True), name="console"))
    app.add_middleware(BrowserGuard, allowed_hosts=allowed_hosts)
    app.add_middleware(LogErrors)  # the outermost of ours: it sees every exception of the others
    app.openapi = lambda: _openapi(app)
    return app
