"""`gcs demo` as a new user runs it: fleet, ground station, REST upload, live flight, result row, files.

It is also the suite's real-time flight of the paper mission over UDP: a `sim-bridge run` fleet, the
station with its planner process and uvicorn, the setpoint streams as the vehicles received them
(kernel arrival stamps). What the executor does is tested on virtual time (test_executor_mavlink.py).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import free_port_block

BIN = Path(sys.executable).parent
pytestmark = [pytest.mark.realtime, pytest.mark.subprocess]  # gcs demo flies sim-bridge in real time
NOMINAL_GAP_MS = 20.0  # the 50 Hz setpoint rate of the demo's station


def test_demo_flies_the_paper_mission(tmp_path):
    base, api = free_port_block(4), free_port_block(1)
    out = subprocess.run([str(BIN / "gcs"), "demo", "--out", str(tmp_path), "--base-port", str(base),
                          "--api-port", str(api)], capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    text = out.stdout
    assert "mission completed" in text and "reach target             True" in text
    assert "collision                False" in text
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1
    assert {p.name for p in runs[0].iterdir()} == {"flight.tlog", "result.json", "flight.png", "mission.log"}
    log = (runs[0] / "mission.log").read_text()  # the operational log of the flight (gcs.station.oplog's format)
    stages = ("preflight", "flying", "completed")
    assert [t for t in stages if f"mission={runs[0].name} sysid=- mission {t}" in log] == list(stages)
    assert (runs[0] / "flight.tlog").stat().st_size > 500_000  # 40 s of four vehicles: over a megabyte
    # the planner's bars (tests/test_planning_mission.py), less what the MAVLink path costs in real time (telemetry
    # latency, 50 Hz setpoints): a live flight of the same plan is slower and varies from run to run, so speed gets
    # 0.5 m/s of the 8 m/s bar; tracking and stability meet theirs unchanged
    result = json.loads((runs[0] / "result.json").read_text())
    print({k: result[k] for k in ("mean_speed_mps", "tracking_error_m", "formation_stability", "planning_cycle_ms",
                                  "late_cycles")})
    assert result["state"] == "completed" and result["reached_target"] and not result["collision"]
    assert result["mean_speed_mps"] >= 7.5
    assert result["tracking_error_m"] <= 0.5
    assert result["formation_stability"] >= 0.95
    # the setpoint streams as each vehicle received them: the demo prints sim-bridge's own count and gaps
    received = {int(m[1]): (int(m[2]), float(m[3])) for m in re.finditer(
        r"setpoints at vehicle (\d+)\s+(\d+) received, gap p50 [\d.]+\s+p99 ([\d.]+)", text)}
    assert sorted(received) == [1, 2, 3, 4]
    for sysid, (count, p99) in received.items():
        assert count == result["setpoints_sent"][str(sysid)]  # loopback loses nothing: every one sent arrived
        assert p99 <= 1.5 * NOMINAL_GAP_MS

