"""Flight logs read for learning (gcs.logs): PX4's ULog and the station's .tlog of one PX4 SIH flight agree,
the segments are the offboard flying on a uniform grid, and a log lacking a quantity says which.

tests/logs/px4_sih_paper.{ulg,tlog.gz}: vehicle 2 of a paper mission flown on four PX4 SIH autopilots at
10 % packet loss (bench/px4_paper.py), cut down by tests/tools/trim_flight_logs.py.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from gcs.core.px4 import SIH_QUADX
from gcs.logs import LogError, read_log
from gcs.logs.flight import Series, Streams
from gcs.logs.tlog import read_tlog
from gcs.logs.ulog import TOPICS

LOGS = Path(__file__).parent / "logs"
ULOG, TLOG = LOGS / "px4_sih_paper.ulg", LOGS / "px4_sih_paper.tlog.gz"
STEP = 0.01  # s: the streaming predictor's step


def _on_one_clock(a, b, name: str) -> np.ndarray:
    """Distances between two segments' ``name`` over the time both cover."""
    t = np.arange(max(a.t[0], b.t[0]), min(a.t[-1], b.t[-1]), STEP)
    va, vb = ([np.interp(t, s.t, getattr(s, name)[:, k]) for k in range(3)] for s in (a, b))
    return np.linalg.norm(np.array(va) - np.array(vb), axis=0)


PX4_STOCK_GAINS = {"MPC_XY_P": 0.95, "MPC_XY_VEL_P_ACC": 1.8, "MPC_Z_P": 1.0, "MPC_Z_VEL_P_ACC": 4.0}


def test_the_ulog_and_the_tlog_of_one_px4_flight_give_the_same_flight():
    [ulog], [tlog] = read_log(ULOG), read_log(TLOG)
    assert (ulog.sysid, tlog.sysid, ulog.airframe) == (2, 2, SIH_QUADX)
    assert ulog.gains == pytest.approx(PX4_STOCK_GAINS) and tlog.gains == {}  # this .tlog predates the station asking
    [a], [b] = ulog.segments(STEP), tlog.segments(STEP)
    for s in (a, b):
        assert np.allclose(np.diff(s.t), STEP) and s.duration > 35  # the paper mission flies 35 s in OFFBOARD
        assert s.position.shape == s.ref_position.shape == (len(s.t), 3) and np.isfinite(s.ref_velocity).all()
        speed = np.linalg.norm(s.velocity, axis=1)
        assert 6.5 < speed.mean() < 7.73 and speed.max() < 11  # the mission's 7.73 m/s, and a hover either side
        assert s.position[-1, 2] - s.position[0, 2] > 40  # ENU, up is +z: the paper's target is 47 m above its start
    # PX4's own estimate logged by PX4 and sent over the link, on the vehicle's clock: the same to millimetres
    # (1.5 mm at the 95th percentile: ULog keeps 50 Hz here, the link 75 Hz; interpolation between them)
    assert np.percentile(_on_one_clock(a, b, "position"), 95) < 0.005
    assert np.percentile(_on_one_clock(a, b, "attitude"), 95) < 0.003  # rad
    # the setpoints: ULog kept 5 Hz of the 50 Hz stream, interpolated between; the .tlog has every one sent
    assert np.mean(_on_one_clock(a, b, "ref_position")) < 0.12 and np.mean(_on_one_clock(a, b, "ref_velocity")) < 0.12
    error = np.linalg.norm(b.position - b.ref_position, axis=1)
    assert 0.2 < np.median(error) < 0.6  # PX4 flies 0.4 m behind the setpoints it is sent (docs/px4.md)


def test_a_ulog_setpoint_is_the_one_the_station_sent_on_the_vehicles_clock():
    """The .tlog's setpoints put on PX4's clock land within 25 ms of where PX4 logged receiving the same values
    (2.8 ms at the median: the clock line fitted through log times that scatter +-20 ms about it)."""
    [ulog], [tlog] = read_log(ULOG), read_log(TLOG)
    sent, got = tlog.ref_position, ulog.ref_position
    lags = []
    for t, value in zip(got.t, got.values, strict=True):
        near = np.flatnonzero(np.abs(sent.t - t) < 0.5)
        match = near[np.linalg.norm(sent.values[near] - value, axis=1) < 1e-6]
        if len(match) == 1:  # (a hover repeats its setpoint: those say nothing of time)
            lags.append(t - sent.t[match[0]])
    assert len(lags) > 150 and np.percentile(np.abs(lags), 95) < 0.025, np.percentile(lags, [5, 50, 95])


def test_every_vehicle_of_a_station_tlog_is_read(tmp_path):
    """A four-vehicle flight of the simulator over MAVLink, as the station recorded it (a regression recording:
    the formation flew 265.7 m in 31.0 s of plan, positions at 10 Hz)."""
    vehicles = read_log(Path(__file__).parent / "recordings" / "paper_mavlink_loss10" / "flight.tlog.gz")
    assert [v.sysid for v in vehicles] == [1, 2, 3, 4]
    for v in vehicles:
        [segment] = v.segments(STEP)
        assert 31.0 < segment.duration < 35  # OFFBOARD: the plan, and the hold at either end
        path = np.linalg.norm(np.diff(segment.position, axis=0), axis=1).sum()
        assert 260 < path < 272  # 265.7 m, give or take the formation's turns and the holds' drift


def _ulog_without(tmp_path: Path, topic: str) -> Path:
    log = ULog(str(ULOG), [t for t in TOPICS if t != topic])
    out = tmp_path / f"without_{topic}.ulg"
    log.write_ulog(str(out))
    return out


@pytest.mark.parametrize("topic, named", [("trajectory_setpoint", "no trajectory_setpoint"),
                                          ("vehicle_attitude", "no vehicle_attitude"),
                                          ("vehicle_status", "no vehicle_status in OFFBOARD")])
def test_a_ulog_lacking_a_topic_names_it(tmp_path, topic, named):
    [streams] = read_log(_ulog_without(tmp_path, topic))
    with pytest.raises(LogError, match=named) as caught:
        streams.segments(STEP)
    assert str(tmp_path) in str(caught.value) and "vehicle 2" in str(caught.value)


def test_a_tlog_without_setpoints_names_what_it_needs(tmp_path):
    log = read_tlog(TLOG)
    data, ends = gzip.decompress(TLOG.read_bytes()), [*log.offsets[1:], log.size]
    kept = b"".join(data[a:b] for (_, m), a, b in zip(log.records, log.offsets, ends, strict=True)
                    if m.get_type() not in ("SET_POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_LOCAL_NED"))
    (tmp_path / "no_setpoints.tlog").write_bytes(kept)
    [streams] = read_log(tmp_path / "no_setpoints.tlog")
    with pytest.raises(LogError, match="no SET_POSITION_TARGET_LOCAL_NED or POSITION_TARGET_LOCAL_NED"):
        streams.segments(STEP)


def test_a_cut_short_tlog_is_read_up_to_the_cut_and_says_so(tmp_path, capsys):
    from gcs.cli import main

    data = gzip.decompress(TLOG.read_bytes())
    (tmp_path / "cut.tlog").write_bytes(data[:len(data) // 2 + 7])  # inside a record
    [streams] = read_log(tmp_path / "cut.tlog")
    assert "the log ends inside a record (truncated)" in streams.damage
    [whole], [half] = read_log(TLOG)[0].segments(STEP), streams.segments(STEP)
    assert half.t[0] == whole.t[0] and 15 < half.duration < whole.duration - 10  # the part before the cut
    assert main(["logs", str(tmp_path / "cut.tlog")]) == 0
    assert "cut.tlog (vehicle 2) read up to its damage: damaged at byte" in capsys.readouterr().err


def test_what_is_no_flight_log_is_refused_clearly(tmp_path):
    (tmp_path / "noise.ulg").write_bytes(b"ULog\x01" + bytes(range(256)) * 4)
    with pytest.raises(LogError, match=r"noise\.ulg: not a readable ULog"):
        read_log(tmp_path / "noise.ulg")
    (tmp_path / "flight.csv").write_text("t,x\n0,0\n")
    with pytest.raises(LogError, match=r"not a flight log this reads \(\.ulg, \.tlog or \.tlog\.gz\)"):
        read_log(tmp_path / "flight.csv")
    with pytest.raises(LogError, match=r"missing\.tlog: no such file"):
        read_log(tmp_path / "missing.tlog")
    (tmp_path / "empty.tlog").write_bytes(b"")
    with pytest.raises(LogError, match="no vehicle's HEARTBEAT in 0 messages"):
        read_log(tmp_path / "empty.tlog")


def _streams(every_setpoint: bool = True, gap: tuple[float, float] | None = None) -> Streams:
    """A vehicle at 1 m/s along x from t = 0 to 10 s, logged at 100 Hz, setpoints at 5 Hz 0.5 m ahead."""
    t = np.arange(1001) / 100
    if gap is not None:
        t = t[(t < gap[0] - 1e-9) | (t > gap[1] + 1e-9)]
    xyz = np.stack([t, 0 * t, 10 + 0 * t], axis=-1)
    ts = np.arange(0, 10.0001, 0.2)
    return Streams("synthetic", position=Series.of(t, xyz), attitude=Series.of(t, np.zeros((len(t), 3))),
                   ref_position=Series.of(ts, np.stack([ts + 0.5, 0 * ts, 10 + 0 * ts], axis=-1)),
                   offboard=[(1.0, 9.0)], every_setpoint=every_setpoint)


def test_segments_are_cut_at_silences_and_short_pieces_dropped():
    [whole] = _streams().segments(STEP)
    assert (whole.t[0], whole.t[-1]) == (1.0, 9.0) and len(whole.t) == 801  # OFFBOARD only
    assert np.allclose(whole.velocity, [1, 0, 0], atol=1e-9)  # none logged: the position's derivative
    pieces = _streams(gap=(4.0, 4.6)).segments(STEP)  # 0.6 s without a position: past MAX_GAP (0.5 s)
    assert [(round(p.t[0], 2), round(p.t[-1], 2)) for p in pieces] == [(1.0, 3.99), (4.61, 9.0)]
    assert [len(p.t) for p in _streams(gap=(2.5, 3.0)).segments(STEP)] == [600]  # 1.0-2.5 s: under 2 s, dropped
    assert len(_streams(gap=(4.0, 4.4)).segments(STEP)) == 1  # 0.4 s: interpolated over


def test_a_setpoint_is_held_where_the_log_has_every_one_and_interpolated_where_it_has_some():
    held = _streams(every_setpoint=True).segments(STEP)[0]
    some = _streams(every_setpoint=False).segments(STEP)[0]
    k = np.searchsorted(held.t, 1.1 - 1e-9)  # halfway between the setpoints of 1.0 and 1.2 s
    assert held.ref_position[k, 0] == pytest.approx(1.5) and some.ref_position[k, 0] == pytest.approx(1.6)
    assert np.isnan(held.ref_velocity).all() and np.isnan(held.ref_acceleration).all()  # none given: NaN


def test_gcs_logs_says_what_each_log_holds_and_what_one_lacks(tmp_path, capsys):
    from gcs.cli import main

    broken = _ulog_without(tmp_path, "trajectory_setpoint")
    code = main(["logs", str(ULOG), str(TLOG), str(broken), "--json", str(tmp_path / "logs.json")])
    out, err = capsys.readouterr()
    assert code == 2 and f"error: {broken} (vehicle 2): no trajectory_setpoint" in err
    assert "px4_sih_paper.ulg  vehicle 2  airframe 10040" in out and "ref_position 5 Hz" in out
    rows = json.loads((tmp_path / "logs.json").read_text())
    assert [r["sysid"] for r in rows] == [2, 2] and all(35 < sum(r["segments"]) < 40 for r in rows)
    assert 0.2 < rows[1]["distance_from_setpoint_m"]["p50"] < 0.6 and rows[1]["rates_hz"]["ref_position"] > 45
