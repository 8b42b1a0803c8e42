"""schemathesis' every check (`st run --checks all`) against the live OpenAPI schema of a real uvicorn server.

Its cases: examples and boundaries of each parameter and of the mission document's schema (the Scenario model),
random ones, bodies that break the schema, and stateful sequences (upload, then start, abort, read what was
created). A bounded budget, seeded: reproducible, and a minute or two of CPU.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.serve import ServeConfig, Server
from tests.conftest import free_port_block
from tests.test_api_requests import TOKEN

ST = Path(sys.executable).with_name("st")
pytestmark = [pytest.mark.subprocess, pytest.mark.slow]  # the `st` CLI; a minute or more of requests
EXAMPLES = 25  # per operation and phase: 8 operations, 4 phases, ~1,000 cases, ~60 s on 2 cores


def test_schemathesis_finds_no_failure(tmp_path):
    server = Server(ServeConfig(api={"host": "127.0.0.1", "port": free_port_block(1)}, database=tmp_path / "db",
                                runs=tmp_path / "runs"), token=TOKEN).start_thread()
    report = tmp_path / "st.json"
    try:
        run = subprocess.run([str(ST), "run", f"{server.url}/openapi.json", "--checks", "all", "--seed", "16",
                              "--max-examples", str(EXAMPLES), "--workers", "1", "--request-timeout", "30",
                              "-H", f"Authorization: Bearer {TOKEN}", "--report", "ndjson",
                              "--report-ndjson-path", str(report)],
                             capture_output=True, text=True, timeout=900)
    finally:
        server.stop_thread()
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
    events = [json.loads(line) for line in report.read_text().splitlines()]
    print(run.stdout[-1500:])
    assert events, "schemathesis wrote no report"
