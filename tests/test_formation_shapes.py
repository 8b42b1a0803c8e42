"""Formations given as a shape and a count: the slots' geometry, the types' mix, the errors with their fields,
the least-distance slot assignment, and a flight whose vehicles stand in the wrong slots at take-off."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gcs.core import clock
from gcs.core.formation import Shape, assign_slots
from gcs.core.scenario import ScenarioError, parse_scenario
from gcs.mission.direct import DirectFleet
from gcs.mission.executor import MissionExecutor
from gcs.mission.flight_paths import run_mission
from gcs.mission.planners import InlinePlanner
from gcs.mission.settings import MissionSettings
from gcs.mission.snapshot import State
from tests.test_planning_pieces import _small

KINDS = ("line", "column", "wedge", "grid", "circle", "sphere")


def _pairs(offsets: np.ndarray) -> np.ndarray:
    i, j = np.triu_indices(len(offsets), 1)
    return np.linalg.norm(offsets[i] - offsets[j], axis=1)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("count", [2, 5, 16, 64])
def test_every_shape_keeps_its_slots_a_spacing_apart_at_any_count(kind, count):
    offsets = Shape(kind=kind, spacing=2.5, types="quad_a", count=count).offsets()
    assert offsets.shape == (count, 3) and np.all(np.isfinite(offsets))
    gaps = _pairs(offsets)
    assert gaps.min() >= 2.5 - 1e-6  # no pair closer than the spacing (offsets are rounded to a nanometre)
    if kind in ("line", "column", "circle", "grid"):
        assert gaps.min() == pytest.approx(2.5)  # ... and neighbours exactly at it
        assert np.all(offsets[:, 2] == 0)  # flat shapes stay at the leader's height
    if kind in ("line", "circle", "sphere"):
        assert np.allclose(offsets.mean(axis=0), 0, atol=1e-6)  # centred on the leader
    if kind in ("column", "wedge"):
        assert np.allclose(offsets[0], 0)  # the leader's own slot first, the rest behind it
        assert np.all(offsets[1:, 0] < 0)


def test_a_shape_faces_its_heading_and_a_scenario_faces_the_target_by_default():
    north = Shape(kind="column", spacing=3.0, types="quad_a", count=3, heading_deg=90).offsets()
    assert np.allclose(north, [[0, 0, 0], [0, -3, 0], [0, -6, 0]])  # behind the leader is south
    doc = _small(formation={"leader_start": [5, 20, 5], "shape": {"kind": "line", "spacing": 2.0, "types": "quad_a",
                                                                  "count": 3}})
    s = parse_scenario(doc)  # the target is due east: the line stands north-south, abreast of the way
    assert s.formation.shape.heading_deg == 0.0
    assert np.allclose(s.formation.offsets, [[0, -2, 0], [0, 0, 0], [0, 2, 0]])
    assert [v.sysid for v in s.formation.vehicles] == [1, 2, 3]
    doc["formation"]["shape"] |= {"heading_deg": 90.0, "first_sysid": 11}
    s = parse_scenario(doc)
    assert np.allclose(s.formation.offsets, [[2, 0, 0], [0, 0, 0], [-2, 0, 0]])
    assert [v.sysid for v in s.formation.vehicles] == [11, 12, 13]


def test_a_mix_gives_each_type_its_count_spread_over_the_shape():
    names = Shape(kind="grid", types={"quad_a": 32, "quad_b": 32}).type_names()
    assert names.count("quad_a") == names.count("quad_b") == 32 and names[:4] == ["quad_a", "quad_b"] * 2
    names = Shape(kind="grid", types={"quad_a": 3, "quad_b": 1}).type_names()
    assert names == ["quad_a", "quad_a", "quad_b", "quad_a"]  # the lone one mid-shape, not at an end
    assert Shape(kind="line", types=["quad_b", "quad_a", "quad_b"]).type_names() == ["quad_b", "quad_a", "quad_b"]


@pytest.mark.parametrize(("shape", "path", "words"), [
    ({"kind": "grid", "types": "quad_a"}, "formation", "shape: Value error, count: how many quad_a vehicles"),
    ({"kind": "grid", "types": {"quad_a": 2}, "count": 3}, "formation", "count: 3, but the types give 2"),
    ({"kind": "grid", "types": "quad_a", "count": 4, "spacing": 0.5}, "formation", "shape.spacing"),
    ({"kind": "hexagon", "types": "quad_a", "count": 4}, "formation", "shape.kind"),
    ({"kind": "line", "types": "quad_a", "count": 10, "first_sysid": 250}, "formation", "passes sysid 254"),
    ({"kind": "line", "types": {"quad_a": 2, "quad_z": 2}}, "formation.shape.types", "unknown vehicle type 'quad_z'"),
    ({"kind": "line", "types": "quad_a", "count": 30, "spacing": 3.0}, "formation.shape (slot 0, sysid 1)",
     "outside the map"),  # 87 m wide on a 40 m map
])
def test_a_wrong_shape_is_refused_with_its_field(shape, path, words):
    with pytest.raises(ScenarioError) as refused:
        parse_scenario(_small(formation={"leader_start": [5, 20, 5], "shape": shape}))
    assert any(where == path and words in what for where, what in refused.value.errors), refused.value.errors


@pytest.mark.parametrize("formation", [{"shape": []}, {"shape": "grid"}, {"shape": {"kind": "grid"}},
                                       {"shape": {"kind": "grid", "types": "quad_a", "count": 2}, "leader_start": "x"}])
def test_a_malformed_shape_is_refused_not_crashed_on(formation):
    """What arrives over the network is checked before it is believed: any shape that is not one is a field error."""
    with pytest.raises(ScenarioError) as refused:
        parse_scenario(_small(formation=formation))
    assert all(where.startswith("formation") for where, _ in refused.value.errors), refused.value.errors


def test_a_shapes_scenario_written_out_reads_back_as_the_same_vehicles():
    """A dump names every vehicle (the planner's process, a recording's scenario.yaml read it back)."""
    s = parse_scenario(_small(formation={"leader_start": [5, 20, 5], "shape": {"kind": "wedge", "types": "quad_a",
                                                                              "count": 3}}))
    again = parse_scenario(s.model_dump(mode="json"))
    assert again.formation.shape is None and again.formation == s.formation.model_copy(update={"shape": None})


def test_a_formation_gives_vehicles_or_a_shape_not_both():
    doc = _small()
    doc["formation"]["shape"] = {"kind": "line", "types": "quad_a", "count": 2}
    with pytest.raises(ScenarioError, match="vehicles or its shape, not both"):
        parse_scenario(doc)


@pytest.mark.parametrize("seed", range(5))
def test_slots_go_to_the_vehicles_by_the_least_total_distance(seed):
    rng = np.random.default_rng(seed)
    here, slots = rng.uniform(-10, 10, (6, 3)), rng.uniform(-10, 10, (6, 3))
    chosen = assign_slots(here, slots)
    assert sorted(chosen) == list(range(6))
    total = np.linalg.norm(here - slots[chosen], axis=1).sum()
    best = min(np.linalg.norm(here - slots[list(p)], axis=1).sum() for p in itertools.permutations(range(6)))
    assert total == pytest.approx(best)  # the brute force over all 720 ways agrees
    assert list(assign_slots(slots, slots)) == list(range(6))  # vehicles on their slots keep them


def test_vehicles_standing_in_each_others_slots_take_the_nearest_and_fly_the_mission():
    """Four vehicles of a grid spawn in the slots of others: preflight gives each the slot it stands on, so none
    crosses another's way, and the mission flies with them there (a formation given vehicle by vehicle would
    refuse them, too far from their own starts)."""
    scenario = parse_scenario(_small(planner={"method": "mass-point"}, formation={
        "leader_start": [5, 20, 5], "shape": {"kind": "grid", "spacing": 3.0, "types": {"quad_a": 2, "quad_b": 2}}}))
    standing = [2, 3, 0, 1]  # vehicle k spawns on slot standing[k]
    spawn = scenario.starts()[standing]
    types = scenario.formation.vehicle_types()

    async def main():
        fleet = DirectFleet([1, 2, 3, 4], types, spawn, scenario.origin.altitude)
        executor = MissionExecutor(scenario, fleet, MissionSettings(), lambda state, reason: None,
                                   planner=lambda sc, leader: InlinePlanner(sc, leader, charge=None))
        physics = fleet.start()
        try:
            return await run_mission(executor, progress=False)
        finally:
            physics.cancel()

    executor = clock.run_virtual(main)
    assert executor.state == State.COMPLETED and executor.result["reached_target"], executor.reason
    assert np.allclose(executor.scenario.formation.offsets, scenario.formation.offsets[standing])
    assert executor.snapshot.scenario is executor.scenario  # what the console draws: the slots as assigned
    flown = executor.mission.state[-1, :, :3]
    assert np.linalg.norm(flown - (np.asarray(scenario.target) + scenario.formation.offsets[standing]),
                          axis=1).max() < scenario.planner.arrival_tolerance
