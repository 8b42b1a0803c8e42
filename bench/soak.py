"""Does the station hold up over a long day? Mission after mission for ``--minutes`` of flight, its memory, setpoint
gaps and files sampled every minute.

    .venv/bin/python bench/soak.py [--minutes 30] [--code DIR] [--plot] [--json bench/results/soak.json]

A `sim-bridge run` fleet (the paper's four vehicles) and a `gcs serve`, child processes over UDP and HTTP
(bench/api_load.py's), fly laps: the paper mission out to its target and landed there, then the same map back to
the start and landed, again and again, each lap one mission uploaded and started through the API, while a console
(a telemetry WebSocket at its view and rate) and GET /missions every 2 s watch. Every minute: the resident memory
(VmRSS) of `gcs serve`, of its children (the planner's and the request worker's processes) and of sim-bridge; the
gaps between the setpoints the station sent each vehicle in that minute (their .tlog stamps, from each mission's
flying to its end); the size of runs/, the database (with its WAL) and the station's stderr log. The summary: minutes
flown, missions, the memory's growth from the end of the first lap, its plot drawn (what the first flight loads,
the predictor, the planner and matplotlib, is not growth) to the end, the trend of the per-minute gap p99 (ms per
minute) and the bytes a minute each file grows by. The bar: resident memory growth under 10 % over 30 minutes;
gaps that do not grow.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import websockets
import yaml

from gcs.core.settings import PAPER_FLEET, PAPER_SCENARIO
from gcs.logs.tlog import POSITION_TARGET_LOCAL_NED, read_tlog

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from api_load import TERMINAL, station  # noqa: E402  (bench/ is no package: its scripts run by path)

SAMPLE_PERIOD = 60.0  # s between rows
BAR_GROWTH = 0.10
GCS_SYSID = 255


def rss_kib(pid: int) -> int:
    """A process's resident memory (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def children(pid: int) -> list[int]:
    out = []
    with contextlib.suppress(OSError):
        for task in Path(f"/proc/{pid}/task").iterdir():
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else 0


def lap(back: bool) -> dict:
    """The paper mission, or (``back``) the same map from its target to its start: each lap lands where the next one
    starts, every vehicle on its own start point (a lap that fails ends with the fleet sent home, PX4's RTL: the
    next lap is the one that starts there)."""
    doc = yaml.safe_load(PAPER_SCENARIO.read_text())
    start, target = doc["formation"]["leader_start"], doc["target"]
    if back:
        doc["formation"]["leader_start"], doc["target"] = [target[0], target[1], start[2]], [start[0], start[1],
                                                                                                target[2]]
    doc["name"] = f"lap-{'back' if back else 'out'}"
    return doc


def send_gaps(tlog: Path, start: float, end: float) -> list[tuple[float, float]]:
    """(wall time, ms since the previous to the same vehicle) of every setpoint the station sent from ``start`` to
    ``end`` (wall seconds: the mission's flight, from its transitions)."""
    last: dict[int, float] = {}
    out = []
    for t, m in read_tlog(tlog).records:
        if m.get_msgId() == POSITION_TARGET_LOCAL_NED and m.get_srcSystem() == GCS_SYSID and start <= t <= end:
            if m.target_system in last:
                out.append((t, 1e3 * (t - last[m.target_system])))
            last[m.target_system] = t
    return out


class Watchers:
    """What an operator's console does meanwhile: a telemetry WebSocket (view=console, 15 Hz) and GET /missions
    every 2 s, on a thread of this process."""

    def __init__(self, url: str):
        self.url, self.stop = url, threading.Event()
        self.frames = self.lists = self.errors = 0
        self.thread = threading.Thread(target=asyncio.run, args=(self._all(),), daemon=True)

    async def _all(self) -> None:
        await asyncio.gather(self._socket(), self._lists())

    async def _socket(self) -> None:
        url = self.url.replace("http://", "ws://") + "/telemetry?view=console&rate=15"
        while not self.stop.is_set():
            try:
                async with websockets.connect(url, max_size=None) as ws:
                    while not self.stop.is_set():
                        with contextlib.suppress(TimeoutError):
                            await asyncio.wait_for(ws.recv(), 1.0)
                            self.frames += 1
            except (OSError, websockets.WebSocketException):
                self.errors += 1
                await asyncio.sleep(1.0)

    async def _lists(self) -> None:
        async with httpx.AsyncClient(base_url=self.url, timeout=60) as c:
            while not self.stop.is_set():
                r = await c.get("/missions")
                self.lists += 1
                self.errors += r.status_code >= 500
                await asyncio.sleep(2.0)


def soak(code: Path, minutes: float, base_port: int, api_port: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "paper.yaml").write_text(PAPER_SCENARIO.read_text())
        fleet = tmp / "fleet.yaml"
        fleet.write_text(yaml.safe_dump(yaml.safe_load(PAPER_FLEET.read_text()) | {"scenario": "paper.yaml"}))
        config = {"links": [f"udpin:127.0.0.1:{base_port + i}" for i in range(4)],
                  "api": {"host": "127.0.0.1", "port": api_port}, "database": str(tmp / "gcs.sqlite"),
                  "runs": str(tmp / "runs")}
        (tmp / "gcs.yaml").write_text(yaml.safe_dump(config))
        with station(code, tmp, fleet, base_port, 4) as (url, gcs, sim), httpx.Client(base_url=url, timeout=60) as c:
            watchers = Watchers(url)
            watchers.thread.start()
            try:
                return _laps(c, tmp, gcs.pid, sim.pid, minutes) | {"ws_frames": watchers.frames,
                                                                    "lists": watchers.lists,
                                                                    "watch_errors": watchers.errors}
            finally:
                watchers.stop.set()
                watchers.thread.join(timeout=10)


def _laps(c: httpx.Client, tmp: Path, gcs: int, sim: int, minutes: float) -> dict:
    started = time.monotonic()
    missions, rows, gaps, flown, baseline = [], [], [], 0.0, None
    next_row = started + SAMPLE_PERIOD

    def sample() -> None:
        nonlocal next_row
        rows.append({"minute": len(rows) + 1, "until": time.time(), "missions": len(missions), "flown_min": flown / 60,
                     "gcs_rss_mib": rss_kib(gcs) / 1024,
                     "children_rss_mib": sum(rss_kib(p) for p in children(gcs)) / 1024,
                     "sim_rss_mib": rss_kib(sim) / 1024, "runs_mib": size(tmp / "runs") / 2**20,
                     "db_mib": (size(tmp / "gcs.sqlite") + size(tmp / "gcs.sqlite-wal")) / 2**20,
                     "log_mib": size(tmp / "gcs.err") / 2**20, "load_average": os.getloadavg()[0]})
        print(" ".join(f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}" for k, v in rows[-1].items()),
              flush=True)
        next_row += SAMPLE_PERIOD

    back = False
    while flown < minutes * 60:
        deadline = time.monotonic() + 300
        while True:  # the last lap's vehicles landing, disarming (or returning home)
            mid = c.post("/missions", params={"land": "true"}, json=lap(back)).json()["id"]
            r = c.post(f"/missions/{mid}/start")
            if r.status_code != 409 or time.monotonic() > deadline:
                break
            if "from its formation start" in r.text and "armed" not in r.text:
                back = not back  # home, after a failed lap, is where the other lap starts
            time.sleep(2.0)
        if r.status_code != 202:
            raise SystemExit(f"start refused: {r.status_code} {r.text}")
        while (mission := c.get(f"/missions/{mid}").json())["state"] not in TERMINAL:
            if time.monotonic() >= next_row:
                sample()
            time.sleep(1.0)
        while mission["recording"] is None and mission["state"] != "completed":
            time.sleep(0.5)
            mission = c.get(f"/missions/{mid}").json()
        at = {t["state"]: dt.datetime.fromisoformat(t["at"]).timestamp() for t in mission["transitions"]}
        missions.append({"id": mid, "state": mission["state"], "reason": mission["reason"]})
        back = not back
        if mission["state"] != "completed":  # held where it stopped: home to fly on
            c.post("/fleet/return")
        if "flying" in at:
            flown += at[mission["state"]] - at["flying"]
            with contextlib.suppress(OSError):
                gaps += send_gaps(tmp / "runs" / mid / "flight.tlog", at["flying"], at[mission["state"]])
        if baseline is None:  # the end of the first lap, its plot drawn: what they loaded is in memory
            deadline = time.monotonic() + 120
            while not (tmp / "runs" / mid / "flight.png").exists() and time.monotonic() < deadline:
                time.sleep(0.5)
            baseline = {"gcs": rss_kib(gcs), "children": sum(rss_kib(p) for p in children(gcs)), "sim": rss_kib(sim)}
        if time.monotonic() >= next_row:
            sample()
    sample()
    for row in rows:  # a mission's setpoints are read from its .tlog once it ends: each minute's, now
        these = np.array([g for t, g in gaps if row["until"] - SAMPLE_PERIOD <= t < row["until"]])
        row["setpoints"] = len(these)
        for k, f in (("p50", np.median), ("p99", lambda a: np.percentile(a, 99)), ("max", np.max)):
            row[f"gap_{k}_ms"] = float(f(these)) if len(these) else None
    end = {"gcs": rss_kib(gcs), "children": sum(rss_kib(p) for p in children(gcs)), "sim": rss_kib(sim)}
    wall_min = (time.monotonic() - started) / 60
    p99 = [(r["minute"], r["gap_p99_ms"]) for r in rows if r["gap_p99_ms"] is not None]
    trend = float(np.polyfit(*np.array(p99).T, 1)[0]) if len(p99) > 1 else None
    return {"minutes_flown": flown / 60, "wall_minutes": wall_min, "missions": missions,
            "completed": sum(m["state"] == "completed" for m in missions), "rows": rows,
            "rss_start_kib": baseline, "rss_end_kib": end,
            "rss_growth": {k: (end[k] - baseline[k]) / baseline[k] if baseline[k] else None for k in end},
            "gap_p99_trend_ms_per_min": trend,
            "gap_p99_ms": float(np.percentile([g for _, g in gaps], 99)) if gaps else None,
            **{f"{k}_mib_per_min": rows[-1][f"{k}_mib"] / wall_min for k in ("runs", "db", "log")}}


COLUMNS = (("minute", "min", "{}"), ("missions", "missions", "{}"), ("flown_min", "flown", "{:.1f}"),
           ("gcs_rss_mib", "serve MiB", "{:.1f}"), ("children_rss_mib", "child MiB", "{:.1f}"),
           ("sim_rss_mib", "sim MiB", "{:.1f}"), ("setpoints", "setpoints", "{}"), ("gap_p50_ms", "gap p50", "{:.1f}"),
           ("gap_p99_ms", "gap p99", "{:.1f}"), ("gap_max_ms", "gap max", "{:.1f}"), ("runs_mib", "runs MiB", "{:.2f}"),
           ("db_mib", "db MiB", "{:.2f}"), ("log_mib", "log MiB", "{:.3f}"), ("load_average", "load", "{:.2f}"))


def show(out: dict) -> None:
    print("\n" + "".join(f"{h:>11}" for _, h, _ in COLUMNS))
    for r in out["rows"]:
        print("".join(f"{'-' if r[k] is None else f.format(r[k]):>11}" for k, _, f in COLUMNS))
    g = out["rss_growth"]
    print(f"\nflown {out['minutes_flown']:.1f} min in {out['wall_minutes']:.1f} min, {len(out['missions'])} missions, "
          f"{out['completed']} completed")
    for k in ("gcs", "children", "sim"):
        print(f"resident memory, {k}: {out['rss_start_kib'][k] / 1024:.1f} MiB after the first lap, "
              f"{out['rss_end_kib'][k] / 1024:.1f} MiB at the end: {100 * (g[k] or 0):+.1f} %")
    trend = out["gap_p99_trend_ms_per_min"]
    print(f"setpoint gap p99 (sent): {out['gap_p99_ms'] or 0:.1f} ms overall, trend "
          f"{'-' if trend is None else f'{trend:+.3f}'} ms a minute")
    print(f"growth a minute: runs/ {out['runs_mib_per_min']:.2f} MiB, database {out['db_mib_per_min']:.3f} MiB, "
          f"stderr log {out['log_mib_per_min']:.4f} MiB")
    ok = g["gcs"] is not None and g["gcs"] < BAR_GROWTH
    print(f"{'meets' if ok else 'misses'} the bar: gcs serve's resident memory growth under {BAR_GROWTH:.0%}")


def plot(out: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    minutes = [r["minute"] for r in out["rows"]]
    fig, (a, b) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for k, label in (("gcs_rss_mib", "gcs serve"), ("children_rss_mib", "its children"), ("sim_rss_mib", "sim-bridge")):
        a.plot(minutes, [r[k] for r in out["rows"]], label=label)
    a.set_ylabel("resident MiB")
    a.legend()
    for k in ("gap_p50_ms", "gap_p99_ms", "gap_max_ms"):
        b.plot(minutes, [r[k] for r in out["rows"]], label=k.split("_")[1])
    b.set_ylabel("setpoint gap ms")
    b.set_xlabel("minute")
    b.legend()
    fig.savefig(path, dpi=100)
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=30.0, help="minutes of flight (default 30)")
    parser.add_argument("--code", type=Path, default=ROOT, help="the source tree for gcs serve (default: this one)")
    parser.add_argument("--base-port", type=int, default=26740, help="the fleet's first UDP port")
    parser.add_argument("--api-port", type=int, default=8640)
    parser.add_argument("--plot", action="store_true", help="also draw memory and gaps over time (matplotlib)")
    parser.add_argument("--json", type=Path, default=Path("bench/results/soak.json"))
    args = parser.parse_args()
    print(f"soak: {args.minutes:g} min of flight, gcs serve from {args.code}, load average "
          f"{os.getloadavg()[0]:.2f}", flush=True)
    out = soak(args.code, args.minutes, args.base_port, args.api_port)
    show(out)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")
    if args.plot:
        plot(out, args.json.with_suffix(".png"))


if __name__ == "__main__":
    main()
