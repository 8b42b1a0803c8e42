"""The geofence on real PX4 SITL autopilots: the station's fence mission protocol (gcs.link.fence) against every
vehicle of a four-vehicle fleet, the GF_* parameters, and PX4's limit of 64 fence items."""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.geofence import PX4_FENCE_POINTS, FenceItem, Geofence
from gcs.core.scenario import load_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.link.fence import FenceError, download_fence, load_fence, upload_fence
from gcs.link.station import GroundStation
from tests.px4 import READY_TIMEOUT

pytestmark = [pytest.mark.px4, pytest.mark.realtime, pytest.mark.subprocess]
# an inclusion square 60 m a side about the origin, an exclusion triangle and circle, a 25 m ceiling, return
FENCE = Geofence(inclusion=[[-30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [-30.0, 30.0]],
                 exclusions=[{"polygon": [[10.0, 10.0], [15.0, 10.0], [12.0, 15.0]]},
                             {"center": [-12.0, 12.0], "radius": 3.5}],
                 max_altitude=25.0, action="return")


def test_the_uploaded_fence_reads_back_equal_from_every_px4_vehicle(px4_fleet):
    scenario = load_scenario(PAPER_SCENARIO)
    fleet = px4_fleet(scenario)
    items, params = FENCE.items(scenario.origin), FENCE.parameters(0.0)

    async def main():
        station = await GroundStation(fleet.links).start()
        try:
            deadline = time.monotonic() + READY_TIMEOUT
            while len(station.vehicles) < len(fleet.sysids) and time.monotonic() < deadline:
                await asyncio.sleep(0.1)
            vehicles = [station.vehicles[s] for s in fleet.sysids]
            await asyncio.gather(*(load_fence(v, items, params) for v in vehicles))
            out = {"held": [await download_fence(v) for v in vehicles],
                   "params": [{n: await v.read_param(n) for n in (*params, "GF_PREDICT")} for v in vehicles]}
            v = vehicles[0]
            circles = [FenceItem(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 5.0, items[0].lat_e7 + 100 * k,
                                 items[0].lon_e7) for k in range(PX4_FENCE_POINTS + 1)]
            with pytest.raises(FenceError) as refused:
                await upload_fence(v, circles)
            out["refused"], out["kept"] = str(refused.value), await download_fence(v)
            await upload_fence(v, circles[:PX4_FENCE_POINTS])
            out["full"] = await download_fence(v)
            await upload_fence(v, [])
            out["cleared"] = await download_fence(v)
            return out
        finally:
            await station.stop()

    out = asyncio.run(main())
    assert len(items) == 8 and len(out["held"]) == len(fleet.sysids) == 4
    for held in out["held"]:
        assert len(held) == len(items) and all(a.same(b) for a, b in zip(items, held, strict=True))
    for got in out["params"]:  # GF_ACTION 3 (return), the ceiling 25 m above a home at the origin's height
        assert got == {"GF_ACTION": 3, "GF_MAX_VER_DIST": pytest.approx(25.0, abs=1e-6), "GF_PREDICT": 0}
    assert out["refused"] == (f"vehicle {fleet.sysids[0]}: fence upload of 65 items, after MISSION_COUNT 65: "
                              "refused: MISSION_ACK MAV_MISSION_NO_SPACE")
    assert len(out["kept"]) == len(items) and all(a.same(b) for a, b in zip(items, out["kept"], strict=True))
    assert len(out["full"]) == PX4_FENCE_POINTS
    assert out["cleared"] == []
