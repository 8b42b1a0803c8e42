"""PX4's commander as a pure object driven by a simulated clock, without sockets."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as ma

from gcs.core import px4 as protocol
from sim_bridge import px4

POSITION_YAW = protocol.VELOCITY_IGNORE | protocol.ACCELERATION_IGNORE | ma.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


def test_commander_is_a_pure_clock_driven_object():
    """No sockets: arm, offboard with a stream, lose it, and watch the failsafe at exactly COM_OF_LOSS_T."""
    ap = px4.Autopilot(sysid=3, prearm_delay=1.0)
    nan = (math.nan,) * 7
    early = ap.command(ma.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, *nan[1:]), 0.5)
    assert early == ma.MAV_RESULT_TEMPORARILY_REJECTED  # the pre-arm checks pass at 1 s
    sp = px4.Setpoint(np.array([0.0, 0.0, -2.0]), np.full(3, math.nan), np.full(3, math.nan), 0.0, math.nan,
                      POSITION_YAW)
    assert ap.offer_setpoint(sp, 1.0)
    assert ap.command(ma.MAV_CMD_DO_SET_MODE, (1.0, 6.0, *nan[2:]), 1.0) == ma.MAV_RESULT_ACCEPTED
    assert ap.command(ma.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, *nan[1:]), 1.0) == ma.MAV_RESULT_ACCEPTED
    ref = ap.update(1.0, 0.01, np.zeros(3), np.zeros(3), 0.0, True)
    assert ref.motors and np.array_equal(ref.pos, [0.0, 0.0, -2.0])
    ap.update(1.5, 0.01, np.array([0.0, 0.0, -1.0]), np.zeros(3), 0.0, False)  # in the air
    ap.update(2.0, 0.01, np.array([0.0, 0.0, -2.0]), np.zeros(3), 0.0, False)
    assert ap.custom_mode == 6 << 16  # exactly COM_OF_LOSS_T after the last setpoint: still alive
    ap.update(2.01, 0.01, np.array([0.0, 0.0, -2.0]), np.zeros(3), 0.0, False)
    assert ap.custom_mode == 4 << 16 | 5 << 24 and ap.failsafe_mode == protocol.RETURN  # COM_OBL_RC_ACT 0: return
    assert [t for _, t in ap.outbox][-3:] == [  # near home it lands where it is
        "Failsafe activated\t", "RTL: start return at 2 m (2 m above destination)\t", "RTL: land at destination\t"]
    assert ap.command(ma.MAV_CMD_DO_SET_MODE, (1.0, 4.0, 3.0, *nan[3:]), 2.1) == ma.MAV_RESULT_ACCEPTED
    assert ap.failsafe_mode is None and ap.mode == protocol.HOLD  # a mode command clears the failsafe
