"""The scenario's geofence: its geometry, the refusals at upload, the planner's boundary and the station's watch."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from pydantic import ValidationError
from pymavlink.dialects.v20 import common as mavlink

from gcs.core.geofence import GF_ACTIONS, FenceGeometry, Geofence
from gcs.core.scenario import GeodeticOrigin, ScenarioError, load_scenario, parse_scenario
from gcs.core.settings import find_scenario
from gcs.link.fence import differences
from gcs.planning.gridmap import build_map
from tests.test_planning_pieces import _small

SQUARE = [[0, 0], [100, 0], [100, 100], [0, 100]]
# s of planner compute charged per cycle of the flights: about this machine's p50 with the CNN-LSTM predictor, fixed
# so that the flight is the same however busy the machine is
CYCLE = 0.06


def test_the_margin_is_the_distance_to_the_nearest_wall_or_ceiling_and_negative_outside():
    fence = Geofence(inclusion=SQUARE, max_altitude=30,
                     exclusions=[{"center": [50, 50], "radius": 10}, {"polygon": [[70, 10], [90, 10], [80, 30]]}])
    g = FenceGeometry(fence)
    points = np.array([
        [20, 20, 5],  # 20 m from the west and south walls; the circle's edge 42.4 - 10 m away
        [50, 62, 5],  # 2 m outside the circle
        [50, 55, 5],  # 5 m inside the circle: on its wrong side
        [110, 50, 5],  # 10 m east of the square
        [20, 50, 29],  # 1 m below the ceiling
        [20, 50, 31],  # 1 m above it
        [80, 15, 5],  # inside the triangle, 5 m above its base
    ], dtype=float)
    expected = [20.0, 2.0, -5.0, -10.0, 1.0, -1.0, -5.0]
    assert np.allclose(g.margin(points), expected, atol=1e-9), g.margin(points)
    assert np.allclose(g.distance(points), np.maximum(expected, 0.0))
    # the triangle's inner point: the nearest of its three edges decides how deep inside it is
    tri = np.array([[70, 10], [90, 10], [80, 30]], dtype=float)
    p = np.array([80.0, 15.0])
    edge_gap = [abs((b - a)[0] * (p - a)[1] - (b - a)[1] * (p - a)[0]) / np.linalg.norm(b - a)
                for a, b in zip(tri, np.roll(tri, -1, axis=0), strict=True)]
    assert math.isclose(-g.margin(points[6:7])[0], min(edge_gap), rel_tol=1e-9)


@pytest.mark.parametrize(("fence", "words"), [
    ({"inclusion": [[0, 0], [10, 10], [10, 0], [0, 10]]}, "edges 0 and 2 cross"),
    ({"inclusion": [[0, 0], [0, 0], [10, 0], [0, 10]]}, "consecutive vertices"),
    ({"inclusion": [[0, 0], [5, 0], [10, 0]]}, "no area"),
    ({"inclusion": SQUARE, "min_altitude": 40, "max_altitude": 30}, "must exceed min_altitude"),
    ({"frame": "geodetic", "inclusion": [[47.4, 8.5], [95.0, 8.5], [47.5, 8.6]]}, "no latitude and longitude"),
    ({"min_altitude": 5}, "needs an inclusion polygon"),
])
def test_a_malformed_fence_is_refused_saying_why(fence, words):
    with pytest.raises(ValidationError, match=words):
        Geofence(**fence)


def test_the_fence_mission_holds_every_vertex_and_circle_at_its_place_on_the_earth():
    origin = GeodeticOrigin()
    fence = Geofence(inclusion=SQUARE, exclusions=[{"center": [50, 50], "radius": 7.5},
                                                   {"polygon": [[60, 60], [80, 60], [70, 80]]}], action="return")
    items = fence.items(origin)
    assert fence.points() == len(items) == 4 + 1 + 3
    assert [i.command for i in items] == [mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4 + [
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION] + [mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION] * 3
    assert [i.param1 for i in items] == [4.0] * 4 + [7.5] + [3.0] * 3
    # back from latitude and longitude to local metres: within the 1e-7 degree grid (1.1 cm of latitude)
    geodetic = Geofence(frame="geodetic", inclusion=[[i.lat_e7 / 1e7, i.lon_e7 / 1e7] for i in items[:4]],
                        exclusions=[{"center": [items[4].lat_e7 / 1e7, items[4].lon_e7 / 1e7], "radius": 7.5}])
    local = geodetic.local(origin)
    assert np.abs(np.asarray(local.inclusion) - SQUARE).max() < 0.012
    assert np.abs(np.asarray(local.exclusions[0].center) - [50, 50]).max() < 0.012
    assert fence.parameters(home_height=0.0) == {"GF_ACTION": 3, "GF_MAX_VER_DIST": 0.0}  # no ceiling: 0 is none
    capped = Geofence(inclusion=SQUARE, max_altitude=40)
    assert capped.parameters(home_height=1.5) == {"GF_ACTION": 2, "GF_MAX_VER_DIST": 38.5}  # PX4: above its home
    assert all(a.same(b) for a, b in zip(items, fence.items(origin), strict=True))


def _fenced_small(fence: dict, **changes) -> dict:
    return _small(geofence=fence, **changes)


@pytest.mark.parametrize(("fence", "path", "words"), [
    ({"inclusion": [[6, 10], [60, 10], [60, 30], [6, 30]]}, "geofence.inclusion",
     "leader_start at (5, 20, 5) is 1.00 m on the wrong side of the inclusion polygon"),
    ({"inclusion": [[4, 0], [60, 0], [60, 40], [4, 40]]}, "geofence.inclusion", "1.00 m inside the inclusion polygon"),
    ({"inclusion": [[0, 0], [54, 0], [54, 40], [0, 40]]}, "geofence.inclusion", "the target's slot 0"),
    ({"exclusions": [{"center": [56, 20], "radius": 2}]}, "geofence.exclusions.0", "on the wrong side of an exclusion"),
    ({"inclusion": [[0, 0], [60, 0], [60, 40], [0, 40]], "max_altitude": 6}, "geofence.max_altitude",
     "1.00 m inside the ceiling"),
    ({"inclusion": [[0, 0], [60, 0], [60, 40], [0, 40]], "min_altitude": 4}, "geofence.min_altitude",
     "below the floor 4 m"),
    ({"inclusion": [[x, 0] for x in range(0, 61)] + [[60, 40], [0, 40]]}, "geofence",
     "63 fence items (one per polygon vertex, one per circle) exceed"),
])
def test_a_fence_that_does_not_hold_the_start_and_target_with_the_safety_distance_is_refused(fence, path, words):
    doc = _fenced_small(fence)
    if "exceed" in words:  # 63 vertices: within PX4's 64, beyond a type that stores 40
        types = _types_storing(40)
        with pytest.raises(ScenarioError) as refused:
            parse_scenario(doc, types)
    else:
        with pytest.raises(ScenarioError) as refused:
            parse_scenario(doc)
    assert any(loc == path and words in msg for loc, msg in refused.value.errors), refused.value.errors


def _types_storing(points: int) -> dict:
    from gcs.core.vehicle_types import load_vehicle_types
    return {name: t.model_copy(update={"fence_points": points}) for name, t in load_vehicle_types().items()}


def test_a_fence_within_the_limits_is_accepted_in_either_frame_and_the_two_agree():
    origin = GeodeticOrigin()
    local = parse_scenario(_fenced_small({"inclusion": [[0, 0], [60, 0], [60, 40], [0, 40]], "max_altitude": 15}))
    items = local.geofence.items(origin)
    geodetic = parse_scenario(_fenced_small({"frame": "geodetic", "max_altitude": 15,
                                             "inclusion": [[i.lat_e7 / 1e7, i.lon_e7 / 1e7] for i in items]}))
    points = np.random.default_rng(3).uniform([-10, -10, 0], [70, 50, 20], (500, 3))
    assert np.abs(local.fence.margin(points) - geodetic.fence.margin(points)).max() < 0.02  # the 1e-7 degree grid


def test_the_planner_grid_is_solid_outside_the_fence_and_its_clearance_counts_the_walls():
    s = parse_scenario(_fenced_small({"inclusion": [[0, 0], [60, 0], [60, 25], [0, 25]], "max_altitude": 12,
                                      "exclusions": [{"center": [45, 10], "radius": 3}]}))
    grid = build_map(s)
    x, y, z = (np.asarray(s.map.min)[k] + s.map.resolution * np.arange(n) for k, n in enumerate(s.map.shape))
    centres = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1)
    outside = s.fence.margin(centres) < 0
    cylinder = s.obstacle_clearance(centres) == 0
    assert np.array_equal(grid.occupied, outside | cylinder)
    assert outside[:, y > 25].all() and outside[..., z > 12].all() and not outside[10, 10, 5]
    # 2 m from the north wall, 1.5 m from the circle, 1.5 m under the ceiling; the cylinder (30, 20) r 3 is farther
    probe = np.array([[15, 23, 5], [45, 14.5, 5], [10, 10, 10.5]])
    assert np.allclose(s.clearance(probe), [2.0, 1.5, 1.5])
    assert np.allclose(s.obstacle_clearance(probe), np.hypot(probe[:, 0] - 30, probe[:, 1] - 20) - 3)


def test_the_packaged_fenced_scenario_is_one_whose_straight_line_leaves_the_fence():
    s = load_scenario(find_scenario("fenced"))
    line = np.linspace(0, 1, 2000)[:, None] * (np.asarray(s.target) - s.formation.leader_start) \
        + s.formation.leader_start
    assert (s.fence.margin(line) < 0).any()


def test_the_api_refuses_a_fence_that_cuts_the_start_off_with_422_naming_the_field(tmp_path):
    from tests.test_upload_refusals import _api

    doc = load_scenario(find_scenario("fenced")).model_dump(mode="json")
    doc["geofence"]["inclusion"][0] = [1.0, -30.0]  # the south-west corner moved east past the start's west side
    doc["geofence"]["inclusion"][-1] = [1.0, 60.0]
    with _api(tmp_path) as api:
        r = api.post("/missions", json=doc)
        assert r.status_code == 422, r.text
        errors = r.json()["detail"]
        assert [e["loc"] for e in errors] == ["geofence.inclusion"], errors
        assert errors[0]["msg"].startswith("leader_start at (0, 0, 0) is 1.00 m on the wrong side of the inclusion "
                                           "polygon, within the safety distance 2 m"), errors
        assert api.get("/missions").json()["total"] == 0  # nothing stored
        doc["geofence"]["inclusion"][0] = [-15.0, -30.0]
        doc["geofence"]["inclusion"][-1] = [-15.0, 60.0]
        assert api.post("/missions", json=doc).status_code == 201


def _north_notch() -> dict:
    """A fence the packaged scenario never flew: six vehicles in a wedge, the notch cut from the north this time,
    the fence given in latitude and longitude, a circle beside the way out."""
    origin = GeodeticOrigin()
    local = Geofence(inclusion=[[-20, -50], [150, -50], [150, 30], [85, 30], [85, -12], [50, -12], [50, 30],
                                [-20, 30]], exclusions=[{"center": [110, -30], "radius": 5}], max_altitude=30)
    items = local.items(origin)
    degrees = [[i.lat_e7 / 1e7, i.lon_e7 / 1e7] for i in items]
    return {
        "name": "north-notch", "map": {"min": [-25, -55, 0], "max": [155, 35, 35], "resolution": 1.0},
        "geofence": {"frame": "geodetic", "inclusion": degrees[:8], "max_altitude": 30, "action": "land",
                     "exclusions": [{"center": degrees[8], "radius": 5}]},
        "formation": {"leader_start": [0, 0, 0], "shape": {"kind": "wedge", "spacing": 3.0,
                                                             "types": {"quad_a": 3, "quad_b": 3}}},
        "target": [135, 0, 15],
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fenced", "north-notch"])
def test_a_fleet_flies_round_a_fence_its_straight_line_leaves_and_keeps_the_safety_distance_inside(tmp_path, name):
    """The bar: over MAVLink on sim-bridge vehicles, every vehicle stays inside the fence by at least the safety
    distance over the whole flight (sampled every 10 ms, gcs.core.metrics), and the target is reached."""
    from gcs.core import clock
    from testbed.virtual import VirtualRig

    doc = load_scenario(find_scenario("fenced")).model_dump(mode="json") if name == "fenced" else _north_notch()
    scenario = parse_scenario(doc)
    line = np.linspace(0, 1, 2000)[:, None] * (np.asarray(scenario.target) - scenario.formation.leader_start)
    assert (scenario.fence.margin(line + scenario.formation.leader_start) < 0).any()  # the straight line leaves it

    async def main():
        async with VirtualRig(scenario, tmp_path, charge=lambda _: CYCLE, plots=False) as rig:
            ex = await rig.fly()
            held = [await v.held_fence() for v in ex.vehicles]
            params = [{n: await v.read_param(n) for n in ("GF_ACTION", "GF_MAX_VER_DIST")} for v in ex.vehicles]
            return ex, held, params

    ex, held, params = clock.run_virtual(main)
    items = scenario.geofence.items(scenario.origin)
    assert all(differences(items, h) == [] for h in held)  # every vehicle enforces the very fence planned in
    action = GF_ACTIONS[scenario.geofence.action]
    assert all(p["GF_ACTION"] == action and p["GF_MAX_VER_DIST"] > 0 for p in params), params
    result = ex.result
    assert result["reached_target"] and not result["collision"], result
    assert not result["left_geofence"]
    assert result["min_geofence_margin_m"] >= scenario.safety_distance, result["min_geofence_margin_m"]


def _watched(scenario, sysids):
    """A Watch over vehicles whose state is fed real MAVLink messages (heartbeats in OFFBOARD, positions)."""
    from types import SimpleNamespace

    from gcs.core import clock, px4
    from gcs.link.state import VehicleState
    from gcs.mission.settings import MissionSettings
    from gcs.mission.watch import Watch

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
    vehicles = [SimpleNamespace(sysid=s, state=VehicleState(sysid=s)) for s in sysids]

    def report(here: np.ndarray, ms: int) -> None:
        now = clock.now()
        main, sub = px4.OFFBOARD_MODE
        for v, (x, y, z) in zip(vehicles, here, strict=True):
            for msg in (mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                          mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                                                          | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                          px4.encode_mode((main, sub)), mavlink.MAV_STATE_ACTIVE, 3),
                        mavlink.MAVLink_local_position_ned_message(ms, y, x, -z, 0, 0, 0)):
                msg.pack(mav)
                msg._timestamp = clock.wall()
                v.state.update(msg, now)
    return Watch(scenario, MissionSettings(), vehicles, clock.wall()), report


@pytest.mark.parametrize(("moved", "words"), [
    ([62.0, 20.0, 5.0], "vehicle 2 left the geofence: 2.00 m beyond the inclusion polygon (geofence.inclusion"),
    ([45.0, 11.0, 5.0], "vehicle 2 left the geofence: 2.00 m beyond an exclusion circle (geofence.exclusions.0"),
    ([20.0, 20.0, 13.5], "vehicle 2 left the geofence: 1.50 m beyond the ceiling (geofence.max_altitude"),
    ([20.0, 20.0, 0.5], "vehicle 2 left the geofence: 1.50 m below its floor (geofence.min_altitude"),
])
def test_the_station_fails_the_mission_naming_the_part_of_the_fence_a_vehicle_crossed(moved, words):
    """Vehicle 2 goes from well inside to beyond one part; the other stays inside. The watch judges the positions
    it is given where the vehicle's last report is fresh (gcs.mission.watch.FRESH)."""
    from gcs.core import clock
    from gcs.mission.watch import MissionError

    s = parse_scenario(_fenced_small({"inclusion": [[0, 0], [60, 0], [60, 40], [0, 40]], "min_altitude": 2,
                                      "max_altitude": 12, "exclusions": [{"center": [45, 10], "radius": 3}]}))

    async def main():
        watch, report = _watched(s, [1, 2])
        inside = np.array([[10.0, 20.0, 5.0], [20.0, 20.0, 5.0]])
        report(inside, 1000)
        watch.flight_ok(inside, None)  # both well inside: nothing to say
        await asyncio.sleep(0.1)
        here = np.array([inside[0], moved])
        report(here, 1100)
        try:
            watch.flight_ok(here, None)
        except MissionError as error:
            return str(error)
        return None

    said = clock.run_virtual(main)
    assert said is not None and said.startswith(words), said


def test_a_formation_that_would_cross_the_fence_does_not_fit_there_even_on_a_map_without_obstacles():
    from gcs.planning.reshaping import fits

    s = parse_scenario({"name": "bare", "map": {"min": [0, 0, 0], "max": [60, 40, 20]},
                        "geofence": {"inclusion": [[0, 0], [60, 0], [60, 30], [0, 30]]},
                        "formation": {"leader_start": [10, 15, 5], "vehicles": [
                            {"sysid": 1, "type": "quad_a", "offset": [0, 5, 0]},
                            {"sysid": 2, "type": "quad_b", "offset": [0, -5, 0]}]},
                        "target": [50, 15, 5]})
    offsets = s.formation.offsets
    # the leader 26 m north: vehicle 1 at 31 m, beyond the north wall; at 15 m both are 10 m inside
    assert fits(s, np.array([[30, 15, 5], [30, 26, 5]]), offsets).tolist() == [True, False]
