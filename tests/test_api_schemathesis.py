"""schemathesis' every check (`st run --checks all`) against the live OpenAPI schema of a real uvicorn server.

Its cases: examples and boundaries of each parameter and of the mission document's schema (the Scenario model),
random ones, bodies that break the schema, and stateful sequences (upload, then start, abort, read what was
created). A bounded budget, seeded: reproducible, and a minute or two of CPU.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.station.config import ServeConfig
from gcs.station.serve import Server
from tests.conftest import free_port_block
from tests.test_api_requests import TOKEN

ST = Path(sys.executable).with_name("st")
CONFIG = Path(__file__).with_name("schemathesis.toml")
pytestmark = [pytest.mark.subprocess, pytest.mark.slow]  # the `st` CLI; a minute or more of requests
EXAMPLES = 25  # per operation and phase: 10 operations, 3 phases and stateful links, 1,866 cases


def test_schemathesis_finds_no_failure(tmp_path):
    server = Server(ServeConfig(api={"host": "127.0.0.1", "port": free_port_block(1)}, database=tmp_path / "db",
                                runs=tmp_path / "runs"), token=TOKEN).start_thread()
    report = tmp_path / "st.json"
    try:
        command = [str(ST), "--config-file", str(CONFIG), "run", f"{server.url}/openapi.json", "--checks", "all",
                   "--seed", "16", "--max-examples", str(EXAMPLES), "--workers", "1", "--request-timeout", "30",
                   "-H", f"Authorization: Bearer {TOKEN}", "--report", "ndjson", "--report-ndjson-path", str(report)]
        run = subprocess.run(command, capture_output=True, text=True, timeout=900)
    finally:
        server.stop_thread()
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
    generated, passed = map(int, re.search(r"(\d+) generated, (\d+) passed", run.stdout).groups())
    assert generated == passed >= 1000, run.stdout[-3000:]  # 1,866 with this seed and budget
    assert report.stat().st_size > 0  # the NDJSON events, for a failure's replay
