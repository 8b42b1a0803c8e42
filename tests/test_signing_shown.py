"""Signing as the operator sees it: per vehicle, whether its link signs, the key's id (a fingerprint, never the
key), the signed messages the link took and those it dropped, and why it dropped the last one; in the fleet
table's views (real UDP sockets, real keys) and in the API's JSON (the in-memory hub of a virtual rig)."""

from __future__ import annotations

import asyncio
import hashlib
import json
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4
from gcs.link.station import GroundStation
from gcs.station.live import vehicle_views
from testbed.virtual import VirtualRig
from tests.test_executor_mavlink import SMALL
from tests.test_link_security import KEY, OTHER_KEY, Attacker, until_async

KEYED, KEYLESS = "udpin:127.0.0.1:15200", "udpin:127.0.0.1:15201"
FINGERPRINT = hashlib.sha256(bytes.fromhex(KEY)).hexdigest()[:8]
SENT = 10  # heartbeats each vehicle sends


def test_the_fleet_views_show_each_vehicles_signing_and_why_its_messages_were_dropped():
    """Six vehicles over UDP: on the keyed link 1 signs with its key, 2 with another, 3 not at all, 4 with its key
    and then replays its first heartbeat, 5 with its key but a clock two minutes behind; 6 is on a link without a
    key."""
    async def main():
        station = await GroundStation([KEYED, KEYLESS], keys={KEYED: bytes.fromhex(KEY)}).start()
        keys = {1: KEY, 2: OTHER_KEY, 3: None, 4: KEY, 5: KEY, 6: None}
        mavs, socks = {}, {}
        for sysid, key in keys.items():
            mavs[sysid] = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
            if key is not None:
                px4.enable_signing(mavs[sysid], bytes.fromhex(key))
            socks[sysid] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mavs[5].signing.timestamp = px4.signing_timestamp(time.time() - 120)
        started = time.time()
        try:
            first = {}
            for _ in range(SENT):
                for sysid, mav in mavs.items():
                    frame = Attacker.heartbeat(mavlink.MAV_STATE_STANDBY, px4.HOLD).pack(mav)
                    first.setdefault(sysid, frame)
                    socks[sysid].sendto(frame, ("127.0.0.1", 15201 if sysid == 6 else 15200))
                await asyncio.sleep(0.01)
            socks[4].sendto(first[4], ("127.0.0.1", 15200))
            await until_async(lambda: sum(s["accepted"] + s["rejected"] for sysid in range(1, 6)
                                          if (s := station.signing(sysid))) == 2 * SENT + 3 * SENT + 1
                              and 6 in station.vehicles, 5.0)
            return vehicle_views(station, {}, 3.0), started, time.time()
        finally:
            for s in socks.values():
                s.close()
            await station.stop()

    views, started, ended = asyncio.run(main())
    by = {v["sysid"]: v for v in views}
    assert sorted(by) == [1, 2, 3, 4, 5, 6]  # 2, 3 and 5 were never heard: only their dropped messages show them
    assert [by[s]["lost"] for s in sorted(by)] == [False, True, True, False, True, False]
    signing = {s: v["signing"] for s, v in by.items()}
    for sysid in range(1, 6):
        assert signing[sysid]["signed"] is True and signing[sysid]["key_id"] == FINGERPRINT
    assert [(signing[s]["accepted"], signing[s]["rejected"]) for s in range(1, 7)] == [
        (SENT, 0), (0, SENT), (0, SENT), (SENT, 1), (0, SENT), (0, 0)]
    reasons = {s: signing[s]["last_rejection"] and signing[s]["last_rejection"]["reason"] for s in signing}
    assert reasons == {1: None, 2: "bad signature", 3: "unsigned", 4: "replayed timestamp",
                       5: "timestamp over a minute old", 6: None}
    assert all(started <= signing[s]["last_rejection"]["at"] <= ended for s in (2, 3, 4, 5))
    assert signing[6] == {"signed": False, "key_id": None, "accepted": 0, "rejected": 0, "last_rejection": None}
    assert KEY not in json.dumps(views) and KEY[:8] not in json.dumps(views)


@pytest.mark.parametrize(("fleet_key", "station_key", "reason"), [
    (KEY, KEY, None), (OTHER_KEY, KEY, "bad signature"), (None, KEY, "unsigned"), (None, None, None)])
def test_the_api_shows_each_vehicles_signing(tmp_path, fleet_key, station_key, reason):
    async def main():
        async with VirtualRig(SMALL, tmp_path, fleet={"signing_key": fleet_key}, signing_key=station_key) as rig:
            await asyncio.sleep(3.0)  # the vehicles' heartbeats and telemetry have come (or been dropped)
            api = rig.api()
            async with api:
                return (await api.get("/api/v1/vehicles")).json(), (await api.get("/api/v1/vehicles/2")).json()
    vehicles, two = clock.run_virtual(main)
    assert [v["sysid"] for v in vehicles] == [1, 2] and two == vehicles[1]
    for v in vehicles:
        s = v["signing"]
        assert set(s) == {"signed", "key_id", "accepted", "rejected", "last_rejection"}
        assert s["signed"] is (station_key is not None)
        assert s["key_id"] == (FINGERPRINT if station_key else None)
        if reason is None:
            assert v["connected"] and s["rejected"] == 0 and s["last_rejection"] is None
            assert (s["accepted"] > 100) if fleet_key else (s["accepted"] == 0)  # 3 s of telemetry, signed
        else:
            assert not v["connected"] and s["accepted"] == 0 and s["rejected"] > 100
            assert s["last_rejection"]["reason"] == reason
