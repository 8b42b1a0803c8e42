"""`gcs serve` under API load and over mission after mission, as the benches run it (bench/api_load.py,
bench/soak.py, child processes over UDP and HTTP), shortened; the bars themselves (40 ms setpoint gap p99 at 16
vehicles and 200 requests a second; under 10 % memory growth over 30 minutes) are the benches' to judge.

What holds here on a loaded machine of two cores, with the load generator on the same cores: at RATE requests a
second of the bench's mix (uploads and scenes are parsed in the one request worker process, which such a machine
runs at a few dozen a second: offered more, they queue for a minute, which is the bench's to show), no 5xx and no
request left unanswered; and every vehicle's setpoint stream keeps its rate, its median gap within 25 ms of the
50 Hz stream's 20 (a stream starved of its loop shows its median move, where a few late setpoints move only the
tail) and no gap near PX4's offboard failsafe (COM_OF_LOSS_T, 1 s).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import free_port_block
from tests.test_console_browser import CHILD_ENV

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.realtime, pytest.mark.subprocess, pytest.mark.slow]
RATE = 20  # HTTP requests a second, all 16 clients together
SECONDS = 60  # of traffic: the mission's preflight (the planner's start) and some 30 s of its flight
MEDIAN_GAP_MS = 25.0
FAILSAFE_MS = 1000.0


def bench(name: str, out: Path, *args: str, timeout: float) -> dict:
    base = free_port_block(8)
    done = subprocess.run([sys.executable, str(ROOT / "bench" / name), "--base-port", str(base), "--api-port",
                           str(base + 6), "--json", str(out), *args], env=CHILD_ENV, cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads(out.read_text())


def test_the_api_under_mixed_load_answers_without_5xx_and_the_streams_keep_their_rate(tmp_path):
    (row,) = bench("api_load.py", tmp_path / "load.json", "--vehicles", "4", "--rate", str(RATE), "--seconds",
                   str(SECONDS), timeout=400)
    assert row["status_5xx"] == 0 and row["no_answer"] == 0, row["statuses"]
    # every kind asked and answered (the rate achieved is the bench's: a slow answer here is the worker's share of a
    # loaded machine, and the traffic ends early with a mission that fails on it)
    assert all(row[f"{kind}_p50_ms"] is not None for kind in ("upload", "list", "scene", "file")), row
    assert {"200", "201"} <= set(row["statuses"]) and row["ws_clients_served"] == 4 and row["ws_frames"] > 0
    assert row["streams"] == 4
    assert row["setpoint_gap_p50_ms"] <= MEDIAN_GAP_MS, row
    assert row["setpoint_gap_max_ms"] < FAILSAFE_MS, row


def test_laps_after_the_first_hold_memory_and_files_bounded(tmp_path):
    """Two laps (out and back, about 2 minutes of flight each). After the first, what the station loaded (the
    predictor, the planner's first mission) is in memory: the second lap may add what its own live view and the
    allocator keep, well under 10 % (the first lap's executor let go: not another mission's record); runs/ grows
    by the .tlog (4 vehicles' 50 Hz setpoints and telemetry: about 1.5 MiB a minute, at most 3), the database
    by a mission's document and transitions (kilobytes), stderr by a mission's dozen lines."""
    out = bench("soak.py", tmp_path / "soak.json", "--minutes", "2", timeout=900)
    assert [m["state"] for m in out["missions"]] == ["completed"] * len(out["missions"]) and len(out["missions"]) >= 2
    assert out["rss_growth"]["gcs"] < 0.10, out["rss_growth"]
    assert out["runs_mib_per_min"] < 3.0 and out["db_mib_per_min"] < 0.25 and out["log_mib_per_min"] < 0.05, out
    assert out["watch_errors"] == 0 and out["ws_frames"] > 0
