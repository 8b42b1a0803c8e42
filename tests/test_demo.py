"""`gcs demo` as a new user runs it: fleet, ground station, REST upload, live flight, result row, files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import free_port_block

BIN = Path(sys.executable).parent
pytestmark = [pytest.mark.realtime, pytest.mark.subprocess]  # gcs demo flies sim-bridge in real time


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
    assert {p.name for p in runs[0].iterdir()} == {"flight.tlog", "result.json", "flight.png"}
    assert (runs[0] / "flight.tlog").stat().st_size > 500_000  # 40 s of four vehicles: 1.3 MB in the README run
