"""Battery use learned from a .tlog (gcs.logs.battery) and the types' default (gcs.core.vehicle_types.BatteryUse).

The log is a real .tlog written by the station's recorder: MAVLink 2 frames of a vehicle that climbs, hovers, flies
on at 6 m/s, hovers and descends, its SYS_STATUS charge falling by a known use and reported in whole % as PX4 does.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.energy import Energy, Return
from gcs.core.vehicle_types import load_vehicle_types
from gcs.logs.battery import battery_use
from gcs.logs.tlog import TlogRecorder
from sim_bridge.fleet import BATTERY_HOVER_MINUTES

PER_METRE, PER_SECOND = 0.0125, 0.09  # %/m and %/s: the use the log is written with
SYSID = 3


def _flight() -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(time, local NED position, NED velocity) every 1/30 s: 10 s on the ground, 5 s climbing at 2 m/s, 10 s
    hovering, 300 s east at 6 m/s (1800 m), 20 s hovering, 5 s descending."""
    legs = [(10.0, (0, 0, 0)), (5.0, (0, 0, -2.0)), (10.0, (0, 0, 0)), (300.0, (0, 6.0, 0)), (20.0, (0, 0, 0)),
            (5.0, (0, 0, 2.0))]
    out, pos, t = [], np.zeros(3), 0.0
    for duration, vel in legs:
        vel = np.array(vel, dtype=np.float64)
        for _ in range(round(duration * 30)):
            out.append((t, pos.copy(), vel))
            pos = pos + vel / 30.0
            t += 1 / 30.0
    return out


def _write_log(folder, garbled: int = 0) -> tuple:
    """The flight's .tlog (with ``garbled`` SYS_STATUS reports of 0 % mid-flight), and the charge it ends with."""
    mav = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
    mav.robust_parsing = True
    recorder = TlogRecorder(folder)
    charge, used = 95.0, 0.0
    for k, ((t, pos, vel), (_, after, _)) in enumerate(itertools.pairwise(_flight())):
        aloft = pos[2] < -0.3 and after[2] < -0.3
        if aloft:
            on = np.hypot(vel[0], vel[1]) > 0.5
            used += PER_METRE * np.hypot(*(after - pos)[:2]) if on else PER_SECOND / 30.0
        wall = 1.7e9 + t
        recorder.write(mav.local_position_ned_encode(round(t * 1e3), *pos, *vel).pack(mav), wall)
        if k % 6 == 0:  # 5 Hz
            shown = 0 if garbled and 3000 <= k < 3000 + 6 * garbled else round(charge - used)
            recorder.write(mav.sys_status_encode(0, 0, 0, 0, 15000, 2000, shown, 0, 0, 0, 0, 0, 0).pack(mav), wall)
    recorder.close(None)
    return recorder.path, charge - used


def test_a_logged_flight_gives_back_the_use_it_was_flown_with(tmp_path):
    path, left = _write_log(tmp_path)
    (fit,) = battery_use(path).values()
    assert fit.sysid == SYSID
    assert fit.metres == pytest.approx(1800.0, abs=1.0) and fit.seconds == pytest.approx(39.7, abs=0.2)
    assert fit.fall == pytest.approx(95 - round(left), abs=1)
    # aloft: above 0.3 m, so 4.85 s of each 5 s climb and descent and the 30 s of hover. Whole-% reports round by
    # up to 0.5 %, which over a 26 % fall and 1800 m leaves the use per metre within 1 %, and the 40 s without
    # flying on (3.6 % of the fall) within 10 %
    assert fit.per_metre == pytest.approx(PER_METRE, rel=0.01)
    assert fit.per_second == pytest.approx(PER_SECOND, rel=0.10)
    assert fit.residual < 0.5


def test_garbled_reports_do_not_drag_the_fit(tmp_path):
    path, _ = _write_log(tmp_path, garbled=5)  # 1 s of 0 % reports in the middle of the flight
    (fit,) = battery_use(path).values()
    assert fit.per_metre == pytest.approx(PER_METRE, rel=0.01)
    assert fit.per_second == pytest.approx(PER_SECOND, rel=0.10)


def test_a_flight_too_short_to_tell_teaches_nothing(tmp_path):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
    recorder = TlogRecorder(tmp_path)
    for k in range(300):  # 10 s aloft at 100 %: nothing fell
        recorder.write(mav.local_position_ned_encode(k * 33, 0.2 * k, 0, -3.0, 6.0, 0, 0).pack(mav), 1.7e9 + k / 30)
        recorder.write(mav.sys_status_encode(0, 0, 0, 0, 0, 0, 100, 0, 0, 0, 0, 0, 0).pack(mav), 1.7e9 + k / 30)
    recorder.close(None)
    assert battery_use(recorder.path) == {}


def test_the_types_default_is_the_simulators_drain():
    """sim_bridge drains a full battery in BATTERY_HOVER_MINUTES of hover; forward flight at the formation's 8 m/s
    costs the same per second (the types' drag is small)."""
    hover = 100.0 / (BATTERY_HOVER_MINUTES * 60.0)
    for vtype in load_vehicle_types().values():
        assert vtype.energy.per_second == pytest.approx(hover, rel=0.01)
        assert vtype.energy.per_metre == pytest.approx(hover / 8.0, rel=0.01)
        assert vtype.energy.source == f"the {vtype.name} default"


def test_the_way_home_climbs_to_the_return_altitude_flies_and_descends():
    way = Return(altitude=30.0, climb=3.0, descent=1.5)
    metres, seconds = way.way(np.array([40.0, 30.0, 12.0]), np.array([0.0, 0.0, 2.0]))
    assert metres == pytest.approx(50.0) and seconds == pytest.approx(20.0 / 3.0 + 30.0 / 1.5)
    assert Energy(0.01, 0.1, "x").need(metres, seconds) == pytest.approx(0.5 + 0.1 * (20 / 3 + 20))
    with pytest.raises(ValueError, match="not negative"):
        Energy(-0.01, 0.1, "x")
