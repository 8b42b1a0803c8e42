"""The bar for hostile links: bench/fuzz_link.py's half-minute mission at 5,000 bad datagrams a second, run as an
operator runs it (the bench, `gcs serve` and `sim-bridge run` as processes over real UDP)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import free_port_block

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.realtime
def test_a_mission_completes_under_5000_bad_datagrams_a_second_and_memory_stays_flat(tmp_path):
    out = tmp_path / "fuzz.json"
    subprocess.run([sys.executable, str(ROOT / "bench" / "fuzz_link.py"), "--short", "--rate", "5000", "--seed", "5",
                    "--port", str(free_port_block(5)), "--api-port", str(free_port_block(1)), "--json", str(out)],
                   check=True, cwd=ROOT, env=os.environ | {"PYTHONPATH": str(ROOT)}, timeout=600)
    r = json.loads(out.read_text())
    assert r["state"] == "completed" and r["reached_target"] and not r["collision"], r["reason"]
    assert r["rss_mb"]["peak"] - r["rss_mb"]["start"] < 50.0
    assert r["sent"]["replayed"] > 0.9 * r["sent"]["random"]  # the forward fed the replays from the start
    # what reached the station is counted as its kind: the sent less what the kernel dropped at the full ports (on
    # a loaded machine, up to a fifth; they are shared with the vehicles' traffic, so a kind's shortfall is at most
    # all of them). A replay that reaches the station after the vehicle's window moved on (a busy fuzzer, a full
    # port) is a stranger's message in the vehicle's name: spoofed; the two are counted together
    sent, got = dict(r["sent_by_counter"]), dict(r["counted"])
    sent["spoofed"] += sent.pop("replayed")
    got["spoofed"] += got.pop("replayed")
    for counter, n in sent.items():
        assert n - r["kernel_dropped"] <= got[counter] <= n, counter
    assert r["counted"]["replayed"] > 0.5 * r["sent"]["replayed"]
    assert r["counted"]["malformed"] == 0
