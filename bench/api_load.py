"""Does API load stall the setpoint streams? The paper mission flown while the API is busy, gaps at the vehicles.

    .venv/bin/python bench/api_load.py [--code DIR ...] [--json bench/results/api_load.json]

A `sim-bridge run` fleet (the paper's four vehicles) and a `gcs serve`, both child processes over UDP
and HTTP, as an operator runs them; 250 missions stored before the start. While the mission flies,
every 8 s a burst of 50 concurrent uploads of paper.yaml and one upload of a 2000-obstacle document,
and ``GET /missions`` every 2 s (what the console polls). The gaps between consecutive
SET_POSITION_TARGET_LOCAL_NED are sim-bridge's own (kernel arrival stamps, ``--stats``): what a
PX4 offboard failsafe sees. The bar: the largest gap at any vehicle <= 60 ms (three periods of the
50 Hz stream, far inside PX4's 1 s COM_OF_LOSS_T) and the mission completes.

``--code DIR`` runs `gcs serve` from another source tree (e.g. an export of main, for a before/after
table in one run); each column is one flight. ``--control`` first flies once without any API traffic:
what the machine alone gives. The machine's load average is printed with each: on a busy machine
every column is slower.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import yaml

from gcs.core.processes import sim_bridge_command, stop
from gcs.core.settings import PAPER_FLEET, PAPER_SCENARIO
from gcs.station.store import Store

VEHICLES = 4
STORED = 250
UPLOADS = 50  # concurrent uploads a burst
BURST_PERIOD = 8.0  # s between bursts
POLL_PERIOD = 2.0  # s between GET /missions, the console's period
OBSTACLES = 2000
BAR_MS = 60.0
TERMINAL = {"completed", "failed", "aborted", "interrupted"}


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
    """The API traffic, on threads of this process (not the server's)."""

    def __init__(self, url: str):
        self.url, self.stop = url, threading.Event()
        self.uploads: list[int] = []
        self.polls: list[tuple[int, float, int]] = []  # status, seconds, bytes
        self.big: list[tuple[int, float]] = []
        self.paper = PAPER_SCENARIO.read_bytes()
        self.large = json.dumps(many_obstacles()).encode()

    def bursts(self) -> None:
        # one client, 50 connections: a client each would build an SSL context (ms of CPU) per upload
        with ThreadPoolExecutor(UPLOADS) as pool, httpx.Client(base_url=self.url, timeout=60,
                                                               limits=httpx.Limits(max_connections=UPLOADS)) as c:
            def upload(_: int) -> int:
                return c.post("/missions", content=self.paper, headers={"content-type": "application/yaml"}).status_code
            while not self.stop.wait(BURST_PERIOD / 2):
                self.uploads += list(pool.map(upload, range(UPLOADS)))
                t = time.monotonic()
                r = c.post("/missions", content=self.large, headers={"content-type": "application/json"})
                self.big.append((r.status_code, time.monotonic() - t))
                self.stop.wait(BURST_PERIOD / 2)

    def polling(self) -> None:
        with httpx.Client(base_url=self.url, timeout=60) as c:
            while not self.stop.wait(POLL_PERIOD):
                t = time.monotonic()
                r = c.get("/missions")
                self.polls.append((r.status_code, time.monotonic() - t, len(r.content)))


def flight(code: Path, port: int, api_port: int, traffic: bool = True) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        store = Store(tmp / "gcs.sqlite")
        doc = yaml.safe_load(PAPER_SCENARIO.read_text())
        for _ in range(STORED):
            store.add("paper", doc, {"land": False})
        store.engine.dispose()
        config = {"links": [f"udpin:127.0.0.1:{port + i}" for i in range(VEHICLES)],
                  "api": {"host": "127.0.0.1", "port": api_port}, "database": str(tmp / "gcs.sqlite"),
                  "runs": str(tmp / "runs")}
        (tmp / "gcs.yaml").write_text(yaml.safe_dump(config))
        env = os.environ | {"PYTHONPATH": str(code.resolve()), "GCS_API_TOKEN": ""}
        # cwd: `python -m` puts the working directory first on sys.path, before PYTHONPATH's tree
        gcs = subprocess.Popen([sys.executable, "-m", "gcs", "serve", "--config", str(tmp / "gcs.yaml")], env=env,
                               cwd=tmp, stdout=subprocess.DEVNULL, stderr=open(tmp / "gcs.err", "wb"))  # noqa: SIM115
        sim = subprocess.Popen([*sim_bridge_command(), "run", str(PAPER_FLEET), "--base-port", str(port),
                                "--stats", str(tmp / "stats.json")], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        url = f"http://127.0.0.1:{api_port}/api/v1"
        load = Load(url)
        threads = [threading.Thread(target=load.bursts), threading.Thread(target=load.polling)]
        started, mission = time.monotonic(), {}
        try:
            with httpx.Client(base_url=url, timeout=60) as c:
                ready = lambda: sum(bool(v["connected"] and v["prearm_ok"] and v["home"] and v["airframe"])  # noqa: E731
                                    for v in c.get("/vehicles").json()) == VEHICLES
                deadline = time.monotonic() + 90
                while not _answers(c) or not ready():
                    if time.monotonic() > deadline or gcs.poll() is not None:
                        raise SystemExit(f"the station or the fleet did not start: {(tmp / 'gcs.err').read_text()}")
                    time.sleep(0.5)
                mid = c.post("/missions", content=PAPER_SCENARIO.read_bytes(),
                             headers={"content-type": "application/yaml"}).json()["id"]
                r = c.post(f"/missions/{mid}/start")
                if r.status_code != 202:
                    raise SystemExit(f"start refused: {r.text}")
                for t in threads if traffic else []:
                    t.start()
                deadline = time.monotonic() + 300
                while time.monotonic() < deadline:
                    mission = c.get(f"/missions/{mid}").json()
                    if mission["state"] in TERMINAL:
                        break
                    time.sleep(1.0)
        finally:
            load.stop.set()
            for t in threads:
                if t.is_alive():
                    t.join()
            stop(sim)
            stop(gcs)
        streams = json.loads((tmp / "stats.json").read_text())["setpoint_streams"]
    gaps = [s for s in streams.values() if s["setpoints"] > 1]
    return {"code": str(code) + ("" if traffic else " (no API traffic)"), "state": mission.get("state"),
            "reason": mission.get("reason"),
            "wall_s": round(time.monotonic() - started, 1), "load_average": os.getloadavg()[0],
            "setpoint_gap_max_ms": max(s["gap_max_ms"] for s in gaps),
            "setpoint_gap_p99_ms": max(s["gap_p99_ms"] for s in gaps),
            "setpoints_min": min(s["setpoints"] for s in gaps),
            "uploads": len(load.uploads), "uploads_created": load.uploads.count(201),
            "large_uploads": [s for s, _ in load.big], "large_upload_s": max((t for _, t in load.big), default=0),
            "polls": len(load.polls), "poll_s_max": max((t for _, t, _ in load.polls), default=0),
            "poll_bytes": max((b for _, _, b in load.polls), default=0)}


def _answers(c: httpx.Client) -> bool:
    try:
        return c.get("/health").status_code == 200
    except httpx.TransportError:
        return False


ROWS = (("state", "mission", "{}"), ("setpoint_gap_max_ms", "setpoint gap max, worst (ms)", "{:.1f}"),
        ("setpoint_gap_p99_ms", "setpoint gap p99, worst (ms)", "{:.1f}"),
        ("setpoints_min", "setpoints, fewest at a vehicle", "{}"), ("uploads", "uploads (50 a burst)", "{}"),
        ("uploads_created", "uploads created (201)", "{}"), ("large_upload_s", "2000-obstacle upload (s)", "{:.2f}"),
        ("polls", "GET /missions polls", "{}"), ("poll_s_max", "GET /missions slowest (s)", "{:.2f}"),
        ("poll_bytes", "GET /missions bytes", "{:,}"), ("load_average", "load average (1 min)", "{:.2f}"),
        ("wall_s", "wall time (s)", "{:.0f}"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--code", type=Path, action="append", help="a source tree for gcs serve (default: this one)")
    parser.add_argument("--control", action="store_true", help="first a flight without API traffic")
    parser.add_argument("--json", type=Path, default=Path("bench/results/api_load.json"))
    args = parser.parse_args()
    codes = args.code or [Path(__file__).resolve().parents[1]]
    flights = [(codes[0], False)] * args.control + [(code, True) for code in codes]
    rows = []
    for k, (code, traffic) in enumerate(flights):
        print(f"flight {k + 1}/{len(flights)}: gcs serve from {code}{'' if traffic else ', no API traffic'}, "
              f"load average {os.getloadavg()[0]:.2f}", flush=True)
        rows.append(flight(code, 26540 + 10 * k, 8620 + k, traffic))
    print(f"\n{'':<32}" + "".join(f"{f'flight {k + 1}':>16}" for k in range(len(rows))))
    for key, label, fmt in ROWS:
        print(f"{label:<32}" + "".join(f"{fmt.format(r[key]):>16}" for r in rows))
    for k, r in enumerate(rows):
        ok = r["state"] == "completed" and r["setpoint_gap_max_ms"] <= BAR_MS
        print(f"flight {k + 1}: {r['code']}: {'meets' if ok else 'misses'} the bar (gap <= {BAR_MS:g} ms, completed)"
              + (f"; {r['reason']}" if r["reason"] else ""))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
