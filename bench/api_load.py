"""Does API load stall the setpoint streams? A 16-vehicle mission flown while 20 clients keep the API busy.

    .venv/bin/python bench/api_load.py [--vehicles 16] [--rate 200] [--seconds S] [--code DIR ...] [--control]
                                       [--json bench/results/api_load.json]

A `sim-bridge run` fleet (``--vehicles``, bench/scale.py's grid over configs/scenarios/fleet64.yaml's map) and a
`gcs serve`, both child processes over UDP and HTTP, as an operator runs them; 250 missions stored before the start,
one of them finished with its recording (a .tlog, result.json, mission.log) to download. While the mission flies,
20 clients: 16 HTTP clients, each on its own connection and an open-loop schedule, ``--rate`` requests a second in
all, a mix of uploads of paper.yaml, GET /missions (the console's list), GET scene and downloads of the finished
mission's files; and 4 telemetry WebSocket subscribers at the console's view and rate. Every 8 s one upload of a
2000-obstacle document besides. Counted: every HTTP status (the bar: no 5xx), latency p50/p95/p99 per kind, the rate
achieved, WebSocket frames; the gaps between consecutive SET_POSITION_TARGET_LOCAL_NED are sim-bridge's own (kernel
arrival stamps, ``--stats``): what a PX4 offboard failsafe sees. The bar: setpoint gap p99 at every vehicle
<= 40 ms (two periods of the 50 Hz stream), no 5xx, and the mission completes.

``--code DIR`` runs `gcs serve` from another source tree (e.g. an export of main, for a before/after
table in one run); each column is one flight. ``--control`` first flies once without any API traffic:
what the machine alone gives. The machine's load average is printed with each: on a busy machine
every column is slower. ``--seconds`` ends the traffic (and the flight) that many seconds after the start (a test's
short run); by default both last the mission.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gzip
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
import websockets
import yaml

from gcs.core.processes import sim_bridge_command, stop
from gcs.core.settings import PAPER_SCENARIO
from gcs.station.store import Store

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from scale import scenario_doc  # noqa: E402  (bench/ is no package: its scripts run by path)

VEHICLES = 16
STORED = 250
HTTP_CLIENTS, WS_CLIENTS = 16, 4
RATE = 200.0  # HTTP requests a second, all clients together
MIX = (("upload", 1), ("list", 3), ("scene", 3), ("file", 3))  # kind, weight: a client's requests cycle through it
BIG_PERIOD = 8.0  # s between uploads of the 2000-obstacle document
OBSTACLES = 2000
BAR_GAP_MS = 40.0
TERMINAL = {"completed", "failed", "aborted", "interrupted"}
RECORDING = ROOT / "tests" / "recordings" / "paper_mavlink_abort" / "flight.tlog.gz"


def many_obstacles(seed: int = 16) -> dict:
    """paper.yaml with 2000 small cylinders where they block nothing: the upload is valid and fully checked."""
    doc = yaml.safe_load(PAPER_SCENARIO.read_text())
    rng = np.random.default_rng(seed)
    centers = np.column_stack([rng.uniform(-15, 195, OBSTACLES), rng.uniform(-15, 195, OBSTACLES)])
    away = np.abs(centers[:, 0] - centers[:, 1]) > 40  # clear of the start-target diagonal
    centers = centers[away]
    while len(centers) < OBSTACLES:
        centers = np.vstack([centers, centers[: OBSTACLES - len(centers)] + 0.5])
    doc["obstacles"] = [{"kind": "cylinder", "center": c.round(2).tolist(), "radius": 0.5, "top": 20.0}
                        for c in centers[:OBSTACLES]]
    return doc


class Load:
    """The API traffic, on a thread of this process (not the server's): one event loop, a client each."""

    def __init__(self, url: str, rate: float, finished: str, scene: str):
        self.url, self.rate, self.finished, self.scene = url, rate, finished, scene
        self.stop = threading.Event()
        self.results: list[tuple[str, int, float]] = []  # kind, status (0: no answer), seconds
        self.frames = Counter()  # per WebSocket client
        self.ws_errors: list[str] = []
        self.paper = PAPER_SCENARIO.read_bytes()
        self.large = json.dumps(many_obstacles()).encode()
        self.started = self.ended = 0.0

    def run(self) -> None:
        asyncio.run(self._all())

    async def _all(self) -> None:
        self.started = time.monotonic()
        await asyncio.gather(*(self._client(k) for k in range(HTTP_CLIENTS)),
                             *(self._subscriber(k) for k in range(WS_CLIENTS)), self._big())
        self.ended = time.monotonic()

    async def _stopped(self, seconds: float) -> bool:
        await asyncio.sleep(seconds)
        return self.stop.is_set()

    async def _request(self, c: httpx.AsyncClient, kind: str) -> None:
        t = time.monotonic()
        try:
            if kind == "upload":
                r = await c.post("/missions", content=self.paper, headers={"content-type": "application/yaml"})
            elif kind == "big":
                r = await c.post("/missions", content=self.large, headers={"content-type": "application/json"})
            elif kind == "list":
                r = await c.get("/missions")
            elif kind == "scene":
                r = await c.get(f"/missions/{self.scene}/scene")
            else:
                names = ("flight.tlog", "result.json", "mission.log")
                r = await c.get(f"/missions/{self.finished}/files/{names[len(self.results) % 3]}")
            status = r.status_code
        except httpx.HTTPError:
            status = 0
        self.results.append((kind, status, time.monotonic() - t))

    async def _client(self, k: int) -> None:
        kinds = [kind for kind, weight in MIX for _ in range(weight)]
        period = HTTP_CLIENTS / self.rate
        pending: set[asyncio.Task] = set()
        async with httpx.AsyncClient(base_url=self.url, timeout=60) as c:
            due, n = time.monotonic() + k * period / HTTP_CLIENTS, k  # spread over one period
            while not await self._stopped(max(0.0, due - time.monotonic())):
                # open loop: each request at its time, answered or not (a late answer does not lower the rate)
                task = asyncio.get_running_loop().create_task(self._request(c, kinds[n % len(kinds)]))
                pending.add(task)
                task.add_done_callback(pending.discard)
                n += 1
                due += period
            await asyncio.gather(*pending)

    async def _big(self) -> None:
        async with httpx.AsyncClient(base_url=self.url, timeout=60) as c:
            while not await self._stopped(BIG_PERIOD):
                await self._request(c, "big")

    async def _subscriber(self, k: int) -> None:
        url = self.url.replace("http://", "ws://") + "/telemetry?view=console&rate=15"
        try:
            async with websockets.connect(url, max_size=None) as ws:
                while not self.stop.is_set():
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(ws.recv(), 1.0)
                        self.frames[k] += 1
        except (OSError, websockets.WebSocketException) as exc:
            self.ws_errors.append(repr(exc))

    def summary(self) -> dict:
        seconds = max(self.ended - self.started, 1e-9)
        statuses = Counter(s for _, s, _ in self.results)
        out = {"requests": len(self.results), "rate_per_s": len(self.results) / seconds,
               "statuses": {str(k): v for k, v in sorted(statuses.items())},
               "status_5xx": sum(v for k, v in statuses.items() if k >= 500), "no_answer": statuses[0],
               "ws_frames": sum(self.frames.values()), "ws_frames_per_s": sum(self.frames.values()) / seconds,
               "ws_clients_served": len(self.frames), "ws_errors": self.ws_errors[:5], "load_s": seconds}
        for kind in ("all", *(k for k, _ in MIX), "big"):
            times = [t for k, _, t in self.results if kind in ("all", k)]
            for q in (50, 95, 99):
                out[f"{kind}_p{q}_ms"] = float(np.percentile(times, q) * 1e3) if times else None
        return out


def prepared(tmp: Path, vehicles: int, base_port: int, api_port: int) -> tuple[Path, str, str]:
    """A station's folder: its gcs.yaml, the fleet's scenario and fleet file, and a store of STORED missions, one of
    them finished with its files in runs/; (the fleet file, the finished mission, a queued mission)."""
    doc = scenario_doc(vehicles)
    (tmp / "scenario.yaml").write_text(yaml.safe_dump(doc))
    fleet = tmp / "fleet.yaml"
    fleet.write_text(yaml.safe_dump({"name": doc["name"], "scenario": "scenario.yaml", "base_port": base_port,
                                     "prearm_delay": 5.0}))
    store = Store(tmp / "gcs.sqlite")
    paper = yaml.safe_load(PAPER_SCENARIO.read_text())
    queued = [store.add("paper", paper, {"land": False}) for _ in range(STORED - 1)]
    finished = store.add("paper", paper, {"land": False})
    folder = tmp / "runs" / finished
    folder.mkdir(parents=True)
    (folder / "flight.tlog").write_bytes(gzip.decompress(RECORDING.read_bytes()))
    (folder / "result.json").write_text(json.dumps({"state": "aborted"}))
    (folder / "mission.log").write_text("a finished mission's log\n" * 200)
    store.transition(finished, "flying")
    store.finish(finished, "aborted", "aborted by the operator", None, str(folder / "flight.tlog"))
    store.engine.dispose()
    config = {"links": [f"udpin:127.0.0.1:{base_port + i}" for i in range(vehicles)],
              "api": {"host": "127.0.0.1", "port": api_port, "max_websockets": 16},
              "database": str(tmp / "gcs.sqlite"), "runs": str(tmp / "runs")}
    (tmp / "gcs.yaml").write_text(yaml.safe_dump(config))
    return fleet, finished, queued[0]


@contextlib.contextmanager
def station(code: Path, tmp: Path, fleet: Path, base_port: int, vehicles: int):
    """`gcs serve` (from ``code``, its stderr to tmp/gcs.err) and `sim-bridge run` (statistics to tmp/stats.json) as
    child processes, until every vehicle is ready: (the API's URL, the serve process, the fleet's process)."""
    env = os.environ | {"PYTHONPATH": str(code.resolve()), "GCS_API_TOKEN": ""}
    api_port = yaml.safe_load((tmp / "gcs.yaml").read_text())["api"]["port"]
    # cwd: `python -m` puts the working directory first on sys.path, before PYTHONPATH's tree
    with open(tmp / "gcs.err", "wb") as err:
        gcs = subprocess.Popen([sys.executable, "-m", "gcs", "serve", "--config", str(tmp / "gcs.yaml")], env=env,
                               cwd=tmp, stdout=subprocess.DEVNULL, stderr=err)
    sim = subprocess.Popen([*sim_bridge_command(), "run", str(fleet), "--base-port", str(base_port),
                            "--stats", str(tmp / "stats.json")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           env=env)
    url = f"http://127.0.0.1:{api_port}/api/v1"
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            deadline = time.monotonic() + 120
            while not _answers(c) or ready(c) < vehicles:
                if time.monotonic() > deadline or gcs.poll() is not None or sim.poll() is not None:
                    raise SystemExit(f"the station or the fleet did not start: {(tmp / 'gcs.err').read_text()}")
                time.sleep(0.5)
        yield url, gcs, sim
    except BaseException:
        print(f"gcs serve's stderr ends:\n{(tmp / 'gcs.err').read_text(errors='replace')[-4000:]}", file=sys.stderr)
        raise
    finally:
        stop(sim)
        stop(gcs)


def ready(c: httpx.Client) -> int:
    """Vehicles connected, ready to arm, with a home and an airframe."""
    return sum(bool(v["connected"] and v["prearm_ok"] and v["home"] and v["airframe"])
               for v in c.get("/vehicles").json())


def streams(tmp: Path) -> dict:
    """Every vehicle's setpoint stream as sim-bridge counted it (written when it stops)."""
    return {k: s for k, s in json.loads((tmp / "stats.json").read_text())["setpoint_streams"].items()
            if s["setpoints"] > 1}


def flight(code: Path, port: int, api_port: int, traffic: bool = True, vehicles: int = VEHICLES,
           rate: float = RATE, seconds: float | None = None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fleet, finished, queued = prepared(tmp, vehicles, port, api_port)
        mission, load, started = {}, None, time.monotonic()
        with station(code, tmp, fleet, port, vehicles) as (url, _, _), httpx.Client(base_url=url, timeout=60) as c:
            mid = c.post("/missions", content=(tmp / "scenario.yaml").read_bytes(),
                         headers={"content-type": "application/yaml"}).json()["id"]
            r = c.post(f"/missions/{mid}/start")
            if r.status_code != 202:
                raise SystemExit(f"start refused: {r.text}")
            load = Load(url, rate, finished, queued)
            thread = threading.Thread(target=load.run)
            if traffic:
                thread.start()
            deadline = time.monotonic() + (seconds or 600)
            try:
                while time.monotonic() < deadline:
                    mission = c.get(f"/missions/{mid}").json()
                    if mission["state"] in TERMINAL:
                        break
                    time.sleep(1.0)
            finally:
                load.stop.set()
                if thread.is_alive():
                    thread.join()
        gaps = streams(tmp)
        errors = (tmp / "gcs.err").read_text(errors="replace")
    return {"code": str(code) + ("" if traffic else " (no API traffic)"), "vehicles": vehicles,
            "state": mission.get("state"), "reason": mission.get("reason"),
            "wall_s": round(time.monotonic() - started, 1), "load_average": os.getloadavg()[0],
            "setpoint_gap_p50_ms": max(s["gap_p50_ms"] for s in gaps.values()),
            "setpoint_gap_p99_ms": max(s["gap_p99_ms"] for s in gaps.values()),
            "setpoint_gap_max_ms": max(s["gap_max_ms"] for s in gaps.values()),
            "setpoint_gap_p99_per_vehicle_ms": {k: s["gap_p99_ms"] for k, s in gaps.items()},
            "setpoints_min": min(s["setpoints"] for s in gaps.values()), "streams": len(gaps),
            "server_errors_logged": errors.count(" ERROR "),
            **(load.summary() if traffic else {})}


def _answers(c: httpx.Client) -> bool:
    try:
        return c.get("/health").status_code == 200
    except httpx.TransportError:
        return False


ROWS = (("state", "mission", "{}"), ("streams", "setpoint streams", "{}"),
        ("setpoint_gap_p50_ms", "setpoint gap p50, worst (ms)", "{:.1f}"),
        ("setpoint_gap_p99_ms", "setpoint gap p99, worst (ms)", "{:.1f}"),
        ("setpoint_gap_max_ms", "setpoint gap max, worst (ms)", "{:.1f}"),
        ("setpoints_min", "setpoints, fewest at a vehicle", "{}"), ("requests", "HTTP requests", "{}"),
        ("rate_per_s", "HTTP requests a second", "{:.1f}"), ("status_5xx", "5xx answers", "{}"),
        ("no_answer", "no answer (transport error)", "{}"), ("all_p50_ms", "latency p50 (ms)", "{:.0f}"),
        ("all_p95_ms", "latency p95 (ms)", "{:.0f}"), ("all_p99_ms", "latency p99 (ms)", "{:.0f}"),
        *((f"{k}_p99_ms", f"  {k} p99 (ms)", "{:.0f}") for k, _ in MIX), ("big_p99_ms", "  2000-obstacle p99 (ms)",
                                                                             "{:.0f}"),
        ("ws_frames_per_s", "WebSocket frames a second", "{:.1f}"), ("ws_clients_served", "WebSocket clients", "{}"),
        ("load_average", "load average (1 min)", "{:.2f}"), ("wall_s", "wall time (s)", "{:.0f}"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--code", type=Path, action="append", help="a source tree for gcs serve (default: this one)")
    parser.add_argument("--control", action="store_true", help="first a flight without API traffic")
    parser.add_argument("--vehicles", type=int, default=VEHICLES)
    parser.add_argument("--rate", type=float, default=RATE, help="HTTP requests a second, all clients together")
    parser.add_argument("--seconds", type=float, default=None, help="end the traffic and the flight after this")
    parser.add_argument("--base-port", type=int, default=26540, help="the fleet's first UDP port; the API's: 8620")
    parser.add_argument("--api-port", type=int, default=8620)
    parser.add_argument("--json", type=Path, default=Path("bench/results/api_load.json"))
    args = parser.parse_args()
    codes = args.code or [ROOT]
    flights = [(codes[0], False)] * args.control + [(code, True) for code in codes]
    rows = []
    for k, (code, traffic) in enumerate(flights):
        print(f"flight {k + 1}/{len(flights)}: gcs serve from {code}{'' if traffic else ', no API traffic'}, "
              f"{args.vehicles} vehicles, load average {os.getloadavg()[0]:.2f}", flush=True)
        rows.append(flight(code, args.base_port + 100 * k, args.api_port + k, traffic, args.vehicles, args.rate,
                           args.seconds))
    print(f"\n{'':<32}" + "".join(f"{f'flight {k + 1}':>16}" for k in range(len(rows))))
    for key, label, fmt in ROWS:
        print(f"{label:<32}" + "".join(f"{'-' if r.get(key) is None else fmt.format(r[key]):>16}" for r in rows))
    for k, r in enumerate(rows):
        ok = (r["setpoint_gap_p99_ms"] <= BAR_GAP_MS and not r.get("status_5xx") and not r.get("no_answer")
              and (r["state"] == "completed" or args.seconds is not None))
        print(f"flight {k + 1}: {r['code']}: {'meets' if ok else 'misses'} the bar (gap p99 <= {BAR_GAP_MS:g} ms, "
              "no 5xx, completed)" + (f"; {r['reason']}" if r["reason"] else ""))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
