"""A mission flown while the station's MAVLink ports are flooded with bad datagrams: does it complete, is each kind
counted, does the station's memory stay flat?

    .venv/bin/python bench/fuzz_link.py [--rate 5000] [--minutes M] [--short] [--json bench/results/fuzz_link.json]

A `sim-bridge run` fleet (the paper's four vehicles) and a `gcs serve`, child processes over UDP and HTTP, as
an operator runs them; the station forwards its vehicles' MAVLink (a ``forward``) to the fuzzer, which replays
it. From the moment the vehicles are ready until the mission ends (and at least ``--minutes``, the vehicles
holding at the target after it), testbed.hostile's fuzzer sends ``--rate`` datagrams a second in all, every kind
in turn, to the four ports in turn, from a new source port every 100. The table gives each kind's datagrams
sent and what the station counted under the kind's counter (GET /vehicles: each link's ``bad`` and each
vehicle's ``spoofed_messages``), the datagrams the kernel dropped at the ports for want of buffer (/proc/net/udp:
those never reached the station), the mission's result, the largest gaps between the setpoints each vehicle got
(sim-bridge's ``--stats``: what a PX4 offboard failsafe sees), and the resident memory of `gcs serve`
(/proc/PID/status, every 0.5 s): when the fuzzing starts, its peak, at the end. ``--short`` flies paper.yaml to
a target 46 m out with the point-mass planner (a mission of about half a minute; the test's).
The bar: at 5,000 a second the mission completes and the resident memory grows by less than 50 MB.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import yaml

from gcs.core.processes import sim_bridge_command, stop
from gcs.core.settings import PAPER_FLEET, PAPER_SCENARIO
from testbed.hostile import KINDS, Fuzzer, kernel_drops

VEHICLES = 4
BAR_MB = 50.0
TERMINAL = {"completed", "failed", "aborted", "interrupted"}
SHORT_TARGET = [45.0, 10.0, 15.0]  # clear of paper.yaml's cylinders on the way from (0, 0)
RSS_PERIOD = 0.5  # s between samples of the station's resident memory


def free_ports(n: int, first: int = 27000) -> int:
    """The first of ``n`` consecutive ports from ``first`` on that no one holds, for UDP and TCP: a bench that shares
    the machine must not talk to another's station."""
    for base in range(first, 60000, n):
        socks = []
        try:
            for port in range(base, base + n):
                for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                    socks.append(socket.socket(socket.AF_INET, kind))
                    socks[-1].bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    raise SystemExit(f"no {n} free ports in a row")


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid``, MB (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def scenario(short: bool) -> bytes:
    if not short:
        return PAPER_SCENARIO.read_bytes()
    doc = yaml.safe_load(PAPER_SCENARIO.read_text())
    doc["target"], doc["planner"] = SHORT_TARGET, {"method": "mass-point"}
    return yaml.safe_dump(doc).encode()


def counted(vehicles: list[dict]) -> dict[str, int]:
    """What the station counted, by counter: every link's bad input (one vehicle a link here), spoofed messages."""
    out = {counter: 0 for counter in dict.fromkeys(KINDS.values())}
    for v in vehicles:
        for kind, n in v["link"]["bad"].items():
            out[kind] = out.get(kind, 0) + n
        out["spoofed"] += v["spoofed_messages"]
    return out


def run(rate: float, minutes: float, short: bool, seed: int, port: int, api_port: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ports = {k + 1: port + k for k in range(VEHICLES)}
        forward = port + VEHICLES
        config = {"links": [f"udpin:127.0.0.1:{p}" for p in ports.values()],
                  "forward": [f"udpout:127.0.0.1:{forward}"],
                  "api": {"host": "127.0.0.1", "port": api_port}, "database": str(tmp / "gcs.sqlite"),
                  "runs": str(tmp / "runs")}
        (tmp / "gcs.yaml").write_text(yaml.safe_dump(config))
        code = Path(__file__).resolve().parents[1]
        env = os.environ | {"PYTHONPATH": str(code), "GCS_API_TOKEN": ""}
        # cwd: `python -m` puts the working directory first on sys.path, before PYTHONPATH's tree
        gcs = subprocess.Popen([sys.executable, "-m", "gcs", "serve", "--config", str(tmp / "gcs.yaml")], env=env,
                               cwd=tmp, stdout=subprocess.DEVNULL, stderr=open(tmp / "gcs.err", "wb"))  # noqa: SIM115
        sim = subprocess.Popen([*sim_bridge_command(), "run", str(PAPER_FLEET), "--base-port", str(port),
                                "--stats", str(tmp / "stats.json")], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        url = f"http://127.0.0.1:{api_port}/api/v1"
        fuzzer = Fuzzer(ports, rate, seed, listen=forward)
        samples: list[float] = []
        done = threading.Event()

        def sample() -> None:
            while not done.wait(RSS_PERIOD):
                samples.append(rss_mb(gcs.pid))

        sampler = threading.Thread(target=sample, daemon=True)
        mission, vehicles, started = {}, [], None
        try:
            with httpx.Client(base_url=url, timeout=60) as c:
                ready = lambda: sum(bool(v["connected"] and v["prearm_ok"] and v["home"] and v["airframe"])  # noqa: E731
                                    for v in c.get("/vehicles").json()) == VEHICLES
                deadline = time.monotonic() + 90
                while not _answers(c) or not ready():
                    if time.monotonic() > deadline or gcs.poll() is not None:
                        raise SystemExit(f"the station or the fleet did not start: {(tmp / 'gcs.err').read_text()}")
                    time.sleep(0.5)
                rss_start = rss_mb(gcs.pid)
                started = time.monotonic()
                fuzzer.start()
                sampler.start()
                mid = c.post("/missions", content=scenario(short), headers={"content-type": "application/yaml"},
                             params={"land": False}).json()["id"]
                r = c.post(f"/missions/{mid}/start")
                if r.status_code != 202:
                    raise SystemExit(f"start refused: {r.text}")
                deadline = time.monotonic() + 600
                while time.monotonic() < deadline:
                    mission = c.get(f"/missions/{mid}").json()
                    if mission["state"] in TERMINAL and time.monotonic() - started >= 60 * minutes:
                        break
                    time.sleep(1.0)
                fuzzer.stop()
                time.sleep(1.0)  # the station reads what is queued at its ports
                vehicles = c.get("/vehicles").json()
                mission = c.get(f"/missions/{mid}").json()
        finally:
            done.set()
            fuzzer.stop()
            dropped = kernel_drops(list(ports.values()))
            stop(sim)
            stop(gcs)
        streams = [s for s in json.loads((tmp / "stats.json").read_text())["setpoint_streams"].values()
                   if s["setpoints"] > 1]
    got = counted(vehicles)
    sent_by_counter = {counter: sum(fuzzer.sent[k] for k, c in KINDS.items() if c == counter)
                       for counter in dict.fromkeys(KINDS.values())}
    result = mission.get("result") or {}
    return {"rate": rate, "seconds": round(time.monotonic() - started, 1), "state": mission.get("state"),
            "reason": mission.get("reason"), "reached_target": result.get("reached_target"),
            "collision": result.get("collision"), "sent": dict(fuzzer.sent), "sent_by_counter": sent_by_counter,
            "counted": got, "kernel_dropped": dropped, "source_ports": fuzzer.source_ports,
            "malformed": got.get("malformed", 0),
            "rss_mb": {"start": round(rss_start, 1), "peak": round(max(samples, default=rss_start), 1),
                       "end": round(samples[-1] if samples else rss_start, 1),
                       "every_10_s": [round(x, 1) for x in samples[::round(10 / RSS_PERIOD)]]},
            "setpoint_gap_max_ms": max((s["gap_max_ms"] for s in streams), default=None),
            "setpoint_gap_p99_ms": max((s["gap_p99_ms"] for s in streams), default=None),
            "load_average": os.getloadavg()[0]}


def _answers(c: httpx.Client) -> bool:
    try:
        return c.get("/health").status_code == 200
    except httpx.TransportError:
        return False


def meets_bar(r: dict) -> bool:
    return r["state"] == "completed" and r["rss_mb"]["peak"] - r["rss_mb"]["start"] < BAR_MB


def print_table(r: dict) -> None:
    print(f"\n{'station counter':<16}{'kinds sent':<22}{'sent':>10}{'counted':>10}")
    for counter, sent in r["sent_by_counter"].items():
        kinds = " + ".join(k for k, c in KINDS.items() if c == counter)
        print(f"{counter:<16}{kinds:<22}{sent:>10,}{r['counted'][counter]:>10,}")
    print(f"{'malformed':<16}{'-':<22}{0:>10}{r['malformed']:>10,}")
    print(f"kernel drops at the ports (never reached the station): {r['kernel_dropped']:,}; "
          f"source ports used: {r['source_ports']:,}")
    rss = r["rss_mb"]
    print(f"mission: {r['state']} (reached target: {r['reached_target']}, collision: {r['collision']})"
          + (f"; {r['reason']}" if r["reason"] else ""))
    print(f"gcs serve RSS: start {rss['start']:.1f} MB, peak {rss['peak']:.1f} MB, end {rss['end']:.1f} MB "
          f"(growth {rss['peak'] - rss['start']:.1f} MB); {r['seconds']:.0f} s at {r['rate']:g}/s, "
          f"load average {r['load_average']:.2f}")
    print(f"setpoint gaps at the vehicles (sim-bridge --stats, worst vehicle): p99 {r['setpoint_gap_p99_ms']} ms, "
          f"max {r['setpoint_gap_max_ms']} ms")
    print(f"gcs serve RSS every 10 s (MB): {' '.join(f'{x:.0f}' for x in rss['every_10_s'])}")
    print(f"{'meets' if meets_bar(r) else 'misses'} the bar (completed, RSS growth < {BAR_MB:g} MB)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=5000.0,
                        help="datagrams a second, all kinds (up to 10000; 0: a control flight, nothing sent)")
    parser.add_argument("--minutes", type=float, default=0.0, help="fuzz at least this long (the vehicles hold after)")
    parser.add_argument("--short", action="store_true", help="a half-minute mission (paper.yaml, a nearer target)")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--port", type=int, help="the first of the station's 4 ports, +4 the forward's (default: free)")
    parser.add_argument("--api-port", type=int, help="the station's API port (default: free)")
    parser.add_argument("--json", type=Path, default=Path("bench/results/fuzz_link.json"))
    args = parser.parse_args()
    if not 0 <= args.rate <= 10_000:
        parser.error("--rate: 0 to 10000 datagrams a second")
    port = args.port or free_ports(VEHICLES + 1)
    r = run(args.rate, args.minutes, args.short, args.seed, port, args.api_port or free_ports(1, port + VEHICLES + 1))
    print_table(r)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(r, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
