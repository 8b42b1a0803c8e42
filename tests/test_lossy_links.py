"""Lossy, jittery links: what the station measures of them, and the line it draws (preflight's max_link_loss).

The loss a vehicle's link shows is its sequence gaps, less the messages that arrive late (jitter reorders
datagrams): over the last LOSS_WINDOW seconds it is what preflight holds against max_link_loss. At 10 % a mission
flies (tests/test_executor_mavlink.py's test_ten_percent_loss_completes_and_lands; on PX4 through a jittery
relay: tests/test_px4_lossy.py); at 30 % preflight refuses it, naming the vehicles and their loss.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock
from gcs.link.state import LOSS_WINDOW, VehicleState
from gcs.station.manager import MissionConflictError
from testbed.virtual import VirtualRig
from tests.test_executor_mavlink import CYCLE, SMALL


def _stream(n: int, loss: float, swap: float, seed: int) -> tuple[list, int, int]:
    """``n`` frames of one component at 100 Hz, each lost with ``loss``, each pair of neighbours that survive swapped
    with ``swap`` (a jitter larger than their spacing): (messages with their arrival times, lost, swapped)."""
    rng = np.random.default_rng(seed)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
    parser = mavlink.MAVLink(None)
    kept = []
    for k in range(n):
        frame = mavlink.MAVLink_attitude_message(k, 0, 0, 0, 0, 0, 0).pack(mav)
        mav.seq = (mav.seq + 1) % 256
        if rng.random() >= loss:
            kept.append((k * 0.01, parser.parse_buffer(frame)[0]))
    swapped, k = 0, 0
    while k + 1 < len(kept):
        if rng.random() < swap:
            (t0, a), (t1, b) = kept[k], kept[k + 1]
            kept[k], kept[k + 1] = (t0, b), (t1, a)
            swapped, k = swapped + 1, k + 2
        else:
            k += 1
    return kept, n - len(kept), swapped


def test_reordered_messages_are_late_not_lost_and_the_recent_loss_is_measured():
    messages, lost, swapped = _stream(3000, 0.1, 0.2, seed=4)  # 30 s: 10 % lost, a fifth of the pairs reordered
    state = VehicleState(1)
    for t, msg in messages:
        state.update(msg, t)
    q = state.quality
    assert q.reordered == swapped > 400
    assert q.dropped == lost  # exactly: each late message fills the gap its successor opened
    # over the last LOSS_WINDOW s, about 1000 messages sent: 10 % +- 2 % (binomial: 3 standard deviations)
    assert state.link_loss(29.99) == pytest.approx(0.1, abs=0.02)
    assert state.link_loss(29.99 + LOSS_WINDOW) is None  # nothing heard in the window


@pytest.mark.slow
def test_thirty_percent_loss_is_refused_at_preflight_naming_the_loss(tmp_path):
    async def main():
        async with VirtualRig(SMALL, tmp_path, loss=0.3, charge=lambda _: CYCLE) as r:
            await r.introduced()
            await asyncio.sleep(LOSS_WINDOW)  # a whole window measured
            mission = await r.manager.upload(SMALL.model_dump(mode="json"))
            with pytest.raises(MissionConflictError) as refused:
                await r.manager.start(mission)
            losses = [r.station.vehicles[s].state.link_loss(clock.now()) for s in (1, 2)]
            return str(refused.value), losses, [r.station.vehicles[s].state.armed for s in (1, 2)]

    reason, losses, armed = clock.run_virtual(main)
    assert all(0.25 <= x <= 0.35 for x in losses), losses  # 30 % +- 5 % over > 1000 messages each
    for sysid, loss in zip((1, 2), losses, strict=True):
        assert f"vehicle {sysid}'s link loses {loss:.0%} of its messages" in reason
    assert "more than max_link_loss 20%" in reason
    assert armed == [False, False]
