"""The console scripts as a user runs them."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.core.settings import GUSTY_WIND

BIN = Path(sys.executable).parent

pytestmark = pytest.mark.subprocess  # every test runs a console script


def _run(*args):
    exe = shutil.which(args[0], path=str(BIN))
    assert exe, f"{args[0]} is not installed next to {sys.executable}"
    return subprocess.run([exe, *args[1:]], capture_output=True, text=True, timeout=300)


def test_gcs_fly_writes_summary_json_and_plot(tmp_path):
    out = _run("gcs", "fly", "--leader", "waypoints", "--waypoints", "20,0,5 20,20,5", "--speed", "6",
               "--wind", str(GUSTY_WIND),
               "--json", str(tmp_path / "f.json"), "--plot", str(tmp_path / "f.png"))
    assert out.returncode == 0, out.stderr
    assert "formation: max pair error" in out.stdout
    doc = json.loads((tmp_path / "f.json").read_text())
    vehicles = doc["summary"]["vehicles"]
    assert [v["sysid"] for v in vehicles] == [1, 2, 3, 4]
    assert max(v["rms_tracking_error_m"] for v in vehicles) < 0.1
    assert len(doc["series"]["time"]) == len(doc["series"]["state"]) > 100
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("leader", ["line", "circle", "figure8"])
def test_gcs_fly_every_leader(leader):
    out = _run("gcs", "fly", "--leader", leader, "--speed", "5", "--length", "30", "--duration", "8")
    assert out.returncode == 0, out.stderr
    assert "formation: max pair error" in out.stdout


def test_closed_loop_demo_flight_flies_and_reports(tmp_path):
    """`gcs fly`: the closed-loop flight without a ground station (`gcs demo` flies through one: tests/test_demo.py)."""
    out = _run("gcs", "fly", "--leader", "figure8", "--speed", "10", "--duration", "30", "--wind",
               str(GUSTY_WIND), "--json", str(tmp_path / "demo.json"), "--plot", str(tmp_path / "demo.png"))
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "demo.json").read_text())["summary"]
    assert summary["formation"]["all_pairs_within_tolerance"] > 0.95
    assert (tmp_path / "demo.png").exists()


@pytest.mark.parametrize("command", [["gcs", "--help"], ["gcs", "demo", "--help"], ["gcs", "vehicle-types", "--help"],
                                     ["sim-bridge", "--help"], ["gcs", "fly", "--help"]])
def test_every_command_explains_itself(command):
    out = _run(*command)
    assert out.returncode == 0 and "usage:" in out.stdout


def test_bad_scenario_is_a_clear_error(tmp_path):
    bad = tmp_path / "s.yaml"
    bad.write_text("formation:\n  vehicles:\n    - {sysid: 1, type: nope, offset: [0, 0, 0]}\n")
    out = _run("gcs", "fly", "--vehicles", str(bad))
    assert out.returncode != 0
    assert "unknown vehicle type 'nope'" in out.stderr


def test_gcs_demo_px4_without_a_px4_build_says_what_to_set(monkeypatch, tmp_path, capsys):
    from gcs import cli

    monkeypatch.delenv("PX4_SITL_DIR", raising=False)
    assert cli.main(["demo", "--px4", "--out", str(tmp_path)]) == 2
    assert "no PX4 SITL build named: set PX4_SITL_DIR to a folder with bin/px4 and etc/" in capsys.readouterr().err
    assert cli.main(["demo", "--px4", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert f"PX4_SITL_DIR {tmp_path} is not a PX4 SITL build: it has no bin/px4" in capsys.readouterr().err
