"""`gcs replay`: recorded .tlog files read back through the ground station's telemetry decoding.

The corpus keeps, for every MAVLink-path recording, a small .tlog (gcs.mission.recordings.write_small_tlog) and
the metrics `gcs replay` measured on it when it was recorded: replaying it now must give the same
numbers bit for bit (the decoding and the metrics are deterministic functions of the log's bytes).
Damaged copies (cut short, bytes overwritten) must be read up to the damage, say where it is and
measure the part before it, exactly as a log that ends there. The live run's own result.json against
a replay of its whole .tlog is checked after every MAVLink re-flight (test_regression_recordings.py).
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from gcs.cli import main
from gcs.core.scenario import load_scenario
from gcs.link.replay import replay
from gcs.logs.tlog import read_tlog
from gcs.mission.recordings import load_recording

CORPUS = Path(__file__).parent / "recordings"
LOGS = sorted(p for p in CORPUS.iterdir() if (p / "flight.tlog.gz").exists())


def _raw(folder: Path) -> bytes:
    return gzip.decompress((folder / "flight.tlog.gz").read_bytes())


@pytest.fixture(scope="module", params=LOGS, ids=[p.name for p in LOGS])
def corpus_log(request):
    folder = request.param
    return folder, load_scenario(folder / "scenario.yaml"), read_tlog(folder / "flight.tlog.gz")


def _period(folder: Path) -> float:
    """The live flight's setpoint period: the kept log's setpoints are decimated, so their gaps do not tell it."""
    return load_recording(folder).info["tlog"]["setpoint_period_s"]


def test_corpus_has_replayable_logs():
    assert LOGS, "MAVLink-path recordings keep a small .tlog"


def test_replay_reproduces_the_stored_metrics_exactly(corpus_log):
    folder, scenario, log = corpus_log
    assert log.damage is None and not log.unknown
    result = replay(log, scenario, setpoint_period=_period(folder))
    stored = load_recording(folder).info["replay"]
    assert json.loads(json.dumps(result.metrics)) == stored  # bit for bit (JSON keeps a float's every digit)
    assert result.window == "offboard" and result.sysids == [v.sysid for v in scenario.formation.vehicles]


def test_replay_agrees_with_the_live_result(corpus_log):
    # the whole .tlog replayed at record time against what the executor measured live (gcs.mission.recordings.REPLAY_*)
    folder, _, _ = corpus_log
    info = load_recording(folder).info
    for key, live in info["metrics"].items():
        assert abs(info["replay_full_tlog"][key] - live) <= _replay_tolerance(key, live), key


def _replay_tolerance(key: str, value: float) -> float:
    from gcs.mission.recordings import REPLAY_TOLERANCES

    absolute, relative = REPLAY_TOLERANCES[key]
    return absolute + relative * abs(value)


def _cut(data: bytes, log, share: float) -> tuple[int, int]:
    """(index of the first record not whole, byte offset it starts at) for a cut ``share`` into the log."""
    k = int(share * len(log.offsets))
    return k, log.offsets[k]


@pytest.mark.slow
def test_truncated_log_reads_up_to_the_cut(corpus_log, tmp_path):
    folder, scenario, log = corpus_log
    data = _raw(folder)
    k, start = _cut(data, log, 0.6)
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[:start + 13])  # the cut falls inside record k
    result = replay(cut, scenario, setpoint_period=_period(folder))
    damage = result.damage
    assert damage is not None and damage.offset == start and "truncated" in damage.what
    assert damage.unread_bytes == 13
    assert damage.time == pytest.approx(log.records[k - 1][0] - log.records[0][0], abs=1e-6)
    assert any(f"byte {start}" in w for w in result.warnings)
    # the metrics are those of the log up to its last whole record, exactly
    whole = tmp_path / "whole.tlog"
    whole.write_bytes(data[:start])
    assert result.metrics == replay(whole, scenario, setpoint_period=_period(folder)).metrics
    full = replay(log, scenario, setpoint_period=_period(folder))
    assert result.metrics["flight_time_s"] < full.metrics["flight_time_s"]
    assert result.metrics["total_distance_m"] < full.metrics["total_distance_m"]
    # a .gz cut short is read as far as it decompresses, and says so
    gz = tmp_path / "cut.tlog.gz"
    packed = (folder / "flight.tlog.gz").read_bytes()
    gz.write_bytes(packed[:len(packed) // 2])
    half = replay(gz, scenario, setpoint_period=_period(folder))
    assert half.damage is not None and half.metrics["flight_time_s"] < full.metrics["flight_time_s"]


@pytest.mark.slow
@pytest.mark.parametrize("where", ["payload", "start byte", "timestamp"])
def test_corrupt_bytes_are_found_and_the_part_before_is_measured(corpus_log, tmp_path, where):
    folder, scenario, log = corpus_log
    data = bytearray(_raw(folder))
    _, start = _cut(data, log, 0.7)
    if where == "payload":
        data[start + 8 + 12] ^= 0x5A  # a payload byte: the checksum no longer matches
        expected = "does not decode"
    elif where == "start byte":
        data[start + 8] = 0x00
        expected = "starts no MAVLink frame"
    else:
        data[start] ^= 0x01  # the timestamp's top byte: 2^56 us later
        expected = "jumps"
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(bytes(data))
    result = replay(bad, scenario, setpoint_period=_period(folder))
    assert result.damage is not None and result.damage.offset == start and expected in result.damage.what
    whole = tmp_path / "whole.tlog"
    whole.write_bytes(bytes(data[:start]))
    assert result.metrics == replay(whole, scenario, setpoint_period=_period(folder)).metrics


def test_a_px4_log_without_scenario_or_setpoints(corpus_log, tmp_path):
    """Any PX4 .tlog: no scenario (the world is the first vehicle's origin), no ground-station messages."""
    folder, scenario, log = corpus_log
    data = _raw(folder)
    vehicle_only = b"".join(data[o:e] for (t, m), o, e in zip(log.records, log.offsets, [*log.offsets[1:], len(data)],
                                                               strict=True) if m.get_srcSystem() != 255)
    path = tmp_path / "px4.tlog"
    path.write_bytes(vehicle_only)
    plain = replay(path)
    # offboard until a heartbeat shows the vehicles out of OFFBOARD; no setpoints, so no tracking error
    assert plain.window == "offboard" and plain.targets is None and "tracking_error_m" not in plain.metrics
    assert plain.sysids == [v.sysid for v in scenario.formation.vehicles]
    # aligned in the world frame: at the start the vehicles stand at their formation offsets from one another
    offsets = scenario.formation.offsets
    first = plain.positions[0]
    assert np.allclose(first[:, :2] - first[0, :2], (offsets - offsets[0])[:, :2], atol=0.3)


@pytest.mark.slow
def test_cli_writes_json_and_plot_and_exits_1_on_damage(corpus_log, tmp_path, capsys):
    folder, _, log = corpus_log
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    assert main(["replay", str(folder / "flight.tlog.gz"), "--scenario", str(folder / "scenario.yaml"),
                 "--json", str(out), "--plot", str(png), "--setpoint-period", str(_period(folder))]) == 0
    summary = json.loads(out.read_text())
    assert summary["damage"] is None and summary["metrics"] == load_recording(folder).info["replay"]
    assert png.stat().st_size > 10_000
    data = _raw(folder)
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[:log.offsets[len(log.offsets) // 2] + 5])
    assert main(["replay", str(cut), "--scenario", str(folder / "scenario.yaml")]) == 1
    assert "damaged at byte" in capsys.readouterr().err


def test_a_recordings_folder_replays_through_its_tlog_and_otherwise_through_its_trajectory(capsys):
    from gcs.mission.recordings import METRIC_TOLERANCES, replay_recording

    for folder in LOGS:  # a MAVLink recording: its kept .tlog, the same metrics as stored
        result, _ = replay_recording(folder)
        assert json.loads(json.dumps(result.metrics)) == load_recording(folder).info["replay"]
    offline = CORPUS / "paper"
    result, scenario = replay_recording(offline)
    assert result.window == "recorded trajectory" and scenario.name == "paper"
    recorded = load_recording(offline).info["metrics"]
    for key, value in recorded.items():  # the 20 Hz trajectory measures the flight within a re-flight's tolerances
        absolute, relative = METRIC_TOLERANCES[key]
        assert result.metrics[key] == pytest.approx(value, abs=absolute, rel=relative), key
    assert main(["replay", str(offline)]) == 0
    assert "recorded trajectory flight of" in capsys.readouterr().out
