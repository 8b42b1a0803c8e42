"""The MAVLink boundary's conversions, and the commander as a pure object driven by a simulated clock."""

from __future__ import annotations

import math

import numpy as np

from sim_bridge import frames, px4


def test_enu_ned_and_yaw_conventions():
    assert np.array_equal(frames.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])  # docs/frames.md: (y, x, -z)
    assert frames.yaw_enu_to_ned(0.0) == math.pi / 2  # facing east
    assert frames.yaw_enu_to_ned(math.pi / 2) == 0.0  # facing north
    assert np.isclose(frames.yaw_enu_to_ned(math.pi), -math.pi / 2)  # facing west
    assert frames.wrap_pi(-math.pi) == math.pi  # (-pi, pi]
    q = frames.quaternion(0.0, 0.0, math.pi / 2)
    assert np.allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])


def test_body_rates_of_euler_rates():
    # level: the body rates are the Euler rates, with FLU -> FRD flipping q and r
    assert np.allclose(frames.body_rates(0.0, 0.0, 0.1, 0.2, 0.3), (0.1, -0.2, -0.3))
    # pitched 90 deg about y (FLU), a yaw rate is all roll rate
    p, q, r = frames.body_rates(0.0, math.pi / 2, 0.0, 0.0, 1.0)
    assert np.allclose((p, q, r), (-1.0, 0.0, 0.0))


def test_geodetic_round_trip_and_scale():
    lat0, lon0, alt0 = 47.397742, 8.545594, 488.0
    pts = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 5.0], [0.0, 100.0, 0.0], [-1234.5, 987.6, -3.0]])
    lat, lon, alt = frames.enu_to_geodetic(pts, lat0, lon0, alt0)
    back = frames.geodetic_to_enu(lat, lon, alt, lat0, lon0, alt0)
    assert np.allclose(back, pts, atol=1e-6)  # micrometres: the projection is inverted exactly
    # 100 m north is 100 / (R pi / 180) degrees of latitude
    assert np.isclose(lat[2] - lat0, 100.0 / (frames.EARTH_RADIUS * math.pi / 180), rtol=1e-9)
    assert lon[2] == lon0 and alt[1] == alt0 + 5.0


def test_commander_is_a_pure_clock_driven_object():
    """No sockets: arm, offboard with a stream, lose it, and watch the failsafe at exactly COM_OF_LOSS_T."""
    ap = px4.Autopilot(sysid=3, prearm_delay=1.0)
    nan = (math.nan,) * 7
    assert ap.command(px4.CMD_ARM_DISARM, (1.0, *nan[1:]), 0.5) == px4.TEMPORARILY_REJECTED  # pre-arm at 1 s
    sp = px4.Setpoint(np.array([0.0, 0.0, -2.0]), np.full(3, math.nan), np.full(3, math.nan), 0.0, math.nan, 2552)
    assert ap.offer_setpoint(sp, 1.0)
    assert ap.command(px4.CMD_DO_SET_MODE, (1.0, 6.0, *nan[2:]), 1.0) == px4.ACCEPTED
    assert ap.command(px4.CMD_ARM_DISARM, (1.0, *nan[1:]), 1.0) == px4.ACCEPTED
    ref = ap.update(1.0, 0.01, np.zeros(3), np.zeros(3), 0.0, True)
    assert ref.motors and np.array_equal(ref.pos, [0.0, 0.0, -2.0])
    ap.update(1.5, 0.01, np.array([0.0, 0.0, -1.0]), np.zeros(3), 0.0, False)  # in the air
    ap.update(2.0, 0.01, np.array([0.0, 0.0, -2.0]), np.zeros(3), 0.0, False)
    assert ap.custom_mode == 6 << 16  # exactly COM_OF_LOSS_T after the last setpoint: still alive
    ap.update(2.01, 0.01, np.array([0.0, 0.0, -2.0]), np.zeros(3), 0.0, False)
    assert ap.custom_mode == 4 << 16 | 5 << 24 and ap.failsafe_mode == px4.RTL  # COM_OBL_RC_ACT 0: return
    assert [t for _, t in ap.outbox][-2:] == ["No offboard signal", "Failsafe activated"]
    assert ap.command(px4.CMD_DO_SET_MODE, (1.0, 4.0, 3.0, *nan[3:]), 2.1) == px4.ACCEPTED
    assert ap.failsafe_mode is None and ap.mode == px4.HOLD  # a mode command clears the failsafe
