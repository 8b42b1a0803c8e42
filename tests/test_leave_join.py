"""Vehicles that leave a formation in flight: lost, or released over the REST API, the others close up.

Every flight runs the whole station (in-memory MAVLink hub, mission manager, SQLite store) against a ``sim_bridge``
fleet of 16 simulated PX4 vehicles on virtual time (testbed.virtual.VirtualRig), the fleet's faults seeded by the
rig (seed 7) and the planner's swarm by the scenario's; a vehicle is killed by a hang fault: from then on it neither
sends nor reads.
"""

from __future__ import annotations

import asyncio
import json
import logging

import numpy as np
import pytest

from gcs.core import clock, px4
from gcs.core.formation import Shape
from gcs.core.metrics import Mission, table6
from gcs.core.scenario import parse_scenario
from gcs.mission.reform import CLOSING_SPEED
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import State
from gcs.station.live import LiveFeed, vehicle_views
from testbed.virtual import VirtualRig

CYCLE = 0.04  # s of planner compute charged per cycle, as tests/test_executor_mavlink.py charges
# 16 vehicles in a 4 x 4 grid 3 m apart, 40 m east over an open map; the point-mass predictor: what is tested is the
# executor's closing up, not the prediction
DOCUMENT = {"name": "open16", "map": {"min": [0, 0, 0], "max": [70, 50, 20], "resolution": 1.0}, "obstacles": [],
            "formation": {"leader_start": [12, 25, 5],
                          "shape": {"kind": "grid", "spacing": 3.0, "types": {"quad_a": 8, "quad_b": 8}}},
            "target": [52, 25, 5], "planner": {"method": "mass-point"}}
OPEN16 = parse_scenario(DOCUMENT)
KILLED = 6  # a vehicle inside the grid's second row: others move up into the slots it leaves
HANG = {"hang": {"start": 8.0, "duration": 120.0}}  # 8 s into the fleet's life (1 s pre-arm, take-off): mid-flight


def _fleet(hung: tuple[int, ...] = ()) -> dict:
    starts = OPEN16.starts()
    return {"vehicles": [{"sysid": v.sysid, "type": v.type, "spawn": [float(starts[k, 0]), float(starts[k, 1]), 0.0]}
                         | ({"faults": HANG} if v.sysid in hung else {})
                         for k, v in enumerate(OPEN16.formation.vehicles)]}


def _fly(tmp_path, settings: MissionSettings, hung: tuple[int, ...] = (), during=None):
    """Fly DOCUMENT (uploaded as a document: its shape stays a shape) with ``hung`` vehicles hanging; ``during(rig,
    mission id, executor)`` runs beside the flight. (executor, stored row, what ``during`` gave, final states)."""
    async def main():
        async with VirtualRig(OPEN16, tmp_path, charge=lambda _: CYCLE, settings=settings, fleet=_fleet(hung),
                              plots=False) as rig:
            await rig.introduced()
            mission = await rig.manager.upload(DOCUMENT)
            await rig.manager.start(mission)
            ex = rig.manager.live[mission]
            beside = asyncio.get_running_loop().create_task(during(rig, mission, ex)) if during else None
            await ex.start()
            got = await beside if beside else None
            await asyncio.sleep(1.5)  # a heartbeat or so after the end: the modes the vehicles were left in
            return ex, await rig.manager.get(mission), got, {s: v.state for s, v in rig.station.vehicles.items()}
    return clock.run_virtual(main)


def _closed_up(ex, n: int) -> None:
    """The formation flown at the end is the n-slot grid, each vehicle left at its final point, none too near."""
    assert len(ex.present) == n and ex.flying.shape.size == n
    nominal = Shape(kind="grid", spacing=3.0, types=["quad_a"] * n, heading_deg=ex.flying.shape.heading_deg).offsets()
    assert sorted(map(tuple, ex.flying.offsets.round(6))) == sorted(map(tuple, nominal.round(6)))
    final = np.asarray(OPEN16.target) + ex.flying.offsets
    last = ex.mission.state[-1, ex.present, :3]
    assert np.linalg.norm(last - final, axis=1).max() <= OPEN16.planner.arrival_tolerance
    assert ex.result["min_separation_excess_m"] >= 0.0  # no pair of those present nearer than its minimum
    # no jump in any vehicle's setpoints from the last sample before the closing on: between samples they move no
    # faster than a vehicle flies (10 m/s an axis, about 17 m/s in all) and the closing adds (1 m/s at its fastest); a
    # slot taken in one step would be 3 m in 10 ms. (Before the departure the planner keeps the others apart from a
    # silent vehicle's extrapolated track, which is the planner's separation at work, not the closing.)
    first = int(np.searchsorted(np.asarray(ex.record.time), ex.closing.start)) - 1
    targets = ex.mission.targets[first:, ex.present]
    speed = np.linalg.norm(np.diff(targets, axis=0), axis=-1).max() / ex.mission.step
    assert speed <= np.sqrt(3) * 10.0 + CLOSING_SPEED


@pytest.mark.slow
def test_a_vehicle_lost_in_flight_leaves_and_the_others_close_up(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="gcs.mission.executor"):
        ex, row, _, _ = _fly(tmp_path, MissionSettings(min_vehicles=8), hung=(KILLED,))
    assert ex.state == State.COMPLETED, ex.reason
    assert ex.result["reached_target"] and not ex.result["collision"]
    _closed_up(ex, 15)
    assert KILLED not in [ex.sysids[k] for k in ex.present]
    # the departure: in the progress (as GET /missions/{id} shows it) and in the log, with its sysid
    (departed,) = row["progress"]["departed"]
    assert departed["sysid"] == KILLED and departed["why"].startswith("lost: no heartbeat for 3.")
    assert 0.0 < departed["at_s"] < ex.result["flight_time_s"]
    assert any(getattr(r, "sysid", None) == KILLED and "left the formation" in r.getMessage() for r in caplog.records)
    # the record keeps all 16, the lost one NaN once its reports stopped (no evidence of where it is)
    assert ex.mission.state.shape[1] == 16 and np.isnan(ex.mission.state[-1, ex.sysids.index(KILLED)]).all()


@pytest.mark.slow
def test_with_every_vehicle_needed_a_lost_one_fails_the_mission(tmp_path):
    ex, _, _, states = _fly(tmp_path, MissionSettings(min_vehicles=16), hung=(KILLED,))
    assert ex.state == State.FAILED and ex.reason.startswith(f"vehicle {KILLED} lost: no heartbeat for"), ex.reason
    assert all(s.mode == px4.HOLD for sysid, s in states.items() if sysid != KILLED)


@pytest.mark.slow
def test_below_min_vehicles_the_mission_fails_naming_the_vehicles_lost(tmp_path):
    ex, _, _, _ = _fly(tmp_path, MissionSettings(min_vehicles=15), hung=(KILLED, 7))
    assert ex.state == State.FAILED
    assert "vehicle 6 lost: no heartbeat" in ex.reason and "vehicle 7 lost: no heartbeat" in ex.reason
    assert ex.reason.endswith("14 vehicles left, fewer than the 15 the mission flies with (min_vehicles)")


@pytest.mark.slow
def test_a_vehicle_released_over_the_api_holds_and_the_others_close_up(tmp_path):
    async def release(rig, mission, ex):
        api = rig.api()
        async with api:
            while ex.state != State.FLYING:
                await asyncio.sleep(0.05)
            await asyncio.sleep(2.0)  # s into the flight: under way
            url = f"/api/v1/missions/{mission}/vehicles"
            answers = [await api.post(f"{url}/{KILLED}/release")]
            await asyncio.sleep(0.5)  # it has left (at the next cycle, within 0.1 s)
            answers += [await api.post(f"{url}/{KILLED}/release"), await api.post(f"{url}/99/release"),
                        await api.post(f"{url}/7/release")]
            shown = (await api.get(f"/api/v1/missions/{mission}")).json()
            spec = (await api.get("/api/v1/openapi.json")).json()
        # what the console is sent, the vehicle that left NaN in the record: JSON without NaN (a browser refuses it)
        console = [LiveFeed().frame(rig.manager.views),
                   vehicle_views(rig.station, rig.manager.views, rig.settings.lost_timeout)]
        return answers, shown, spec, json.dumps(console, allow_nan=False)

    ex, _, (answers, shown, spec, _), states = _fly(tmp_path, MissionSettings(min_vehicles=15), during=release)
    first, again, stranger, too_many = answers
    assert first.status_code == 202, first.text
    assert again.status_code == 409 and "already left" in again.json()["detail"]
    assert stranger.status_code == 404 and "not in mission" in stranger.json()["detail"]
    assert too_many.status_code == 409 and "min_vehicles" in too_many.json()["detail"]
    assert shown["progress"]["departed"][0] | {"at_s": 0} == {"sysid": KILLED, "why": "released by the operator",
                                                              "at_s": 0}
    assert spec["paths"]["/api/v1/missions/{mission_id}/vehicles/{sysid}/release"]["post"]["summary"]
    assert ex.state == State.COMPLETED, ex.reason
    _closed_up(ex, 15)
    assert states[KILLED].mode == px4.HOLD and states[KILLED].armed  # told to hold where it was, still answering


def test_the_metrics_judge_the_vehicles_present_at_each_sample():
    # three vehicles, the third gone (NaN) after half the flight: every metric of the first two is theirs alone
    rng = np.random.default_rng(3)
    t = np.arange(200) * 0.01
    state = np.zeros((200, 3, 12))
    state[:, :, 0] = t[:, None] + [0.0, 0.0, 5.0]
    state[:, :, 1] = [0.0, 3.0, 6.0]
    state[:, :, :3] += rng.normal(0.0, 0.05, (200, 3, 3))
    targets = state[:, :, :3] + 0.1
    gone = state.copy(), targets.copy()
    gone[0][100:, 2], gone[1][100:, 2] = np.nan, np.nan

    def row(s, g):
        return table6(Mission(t, s, g, np.zeros((1, 3)), np.zeros((1, 4)), np.zeros((1, 2)), np.zeros(1), {}), None,
                      True)

    pair, left = row(state[:, :2], targets[:, :2]), row(*gone)
    assert left["formation_stability"] == pair["formation_stability"]  # the pair (0, 1) was there throughout
    assert np.isfinite(left["tracking_error_m"]) and np.isfinite(left["min_vehicle_distance_m"])
    assert left["min_vehicle_distance_m"] <= pair["min_vehicle_distance_m"]  # the third counted while it flew
