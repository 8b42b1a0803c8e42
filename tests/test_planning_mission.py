"""The receding-horizon planner flying a small scenario against the simulator, and `gcs plan`."""

import json

import numpy as np
import pytest
import yaml

from gcs.cli import main
from gcs.core.scenario import load_scenario, parse_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.mission.flight_paths import fly_offline
from gcs.planning.planner import Problem, plan_cycle
from gcs.planning.random_fields import random_field
from gcs.prediction.predictors import load_predictor
from tests.test_planning_pieces import _small


def test_planning_cycles_are_deterministic_for_a_seed(types):
    s = parse_scenario(_small())
    vehicle_types = s.formation.vehicle_types(types)
    problem = Problem.build(s, vehicle_types, load_predictor(s.planner.predictor, vehicle_types))
    history = np.zeros((2, problem.predictor.history_length, 12))
    history[:, :, :3] = s.starts()[:, None]
    a = plan_cycle(problem, s.formation.leader_start, history, np.random.default_rng(3))
    b = plan_cycle(problem, s.formation.leader_start, history, np.random.default_rng(3))
    assert np.array_equal(a.targets, b.targets) and (a.step, a.rp) == (b.step, b.rp)
    assert a.targets.shape == (100, 2, 3)
    # from rest the leader may only speed up at the planner's acceleration limit, whatever Delta_r it chose
    speed = np.linalg.norm(np.diff(a.leader, axis=0), axis=1) / 1e-3
    assert speed.max() <= s.planner.max_acceleration * 0.1 + 1e-9
    assert np.linalg.norm(a.acceleration, axis=-1).max() <= s.planner.max_acceleration + 1e-9


def test_proposed_method_flies_around_the_cylinder_to_the_target():
    s = parse_scenario(_small())
    mission = fly_offline(s, progress=False).mission
    m = mission.metrics
    assert m["reached_target"] and not m["collision"]
    assert m["min_obstacle_clearance_m"] > 0.5  # m: the vehicles pass the cylinder, not graze it
    assert m["formation_stability"] > 0.9
    assert m["total_distance_m"] >= 50.0  # at least the straight line


@pytest.mark.slow
def test_paper_scenario_flies_better_than_the_papers_table6():
    m = fly_offline(load_scenario(PAPER_SCENARIO), progress=False).mission.metrics
    assert m["reached_target"] and not m["collision"]
    # the project's bars, each better than the paper's proposed method in its Table 6 (8.43 m/s, 0.72 m, 89.39 %)
    assert m["mean_speed_mps"] >= 8.0
    assert m["tracking_error_m"] <= 0.5
    assert m["formation_stability"] >= 0.95


@pytest.mark.slow
def test_proposed_method_reaches_the_target_safely_in_nine_of_ten_random_fields():
    outcomes = {seed: fly_offline(random_field(seed), progress=False).mission.metrics for seed in range(10)}
    safe = [seed for seed, m in outcomes.items() if m["reached_target"] and not m["collision"]]
    assert len(safe) >= 9, {seed: (m["reached_target"], m["collision"], round(m["min_obstacle_clearance_m"], 2))
                            for seed, m in outcomes.items()}


@pytest.mark.slow
def test_gcs_plan_prints_table6_and_writes_json(tmp_path, capsys):
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(_small()))
    out, plot = tmp_path / "plan.json", tmp_path / "plan.png"
    assert main(["plan", str(path), "--method", "apf-fixed", "--step", "0.005", "--rp", "20",
                 "--json", str(out), "--plot", str(plot)]) == 0
    assert plot.stat().st_size > 20_000
    printed = capsys.readouterr().out
    assert "formation stability" in printed and "planning cycle (ms)" in printed
    result = json.loads(out.read_text())
    assert result["method"] == "apf-fixed" and result["reached_target"]
    # apf-fixed at 0.005 m per ms flies 5 m/s once up to speed
    assert 3.0 < result["mean_speed_mps"] < 5.5


def test_gcs_plan_reports_an_invalid_scenario(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_small(target=[30, 20, 5])))
    assert main(["plan", str(path)]) == 2
    assert "target" in capsys.readouterr().err


def _straight_flight(scenario, through: np.ndarray, seconds: float = 10.0):
    """A Mission of every vehicle flying its start -> ``through`` (offset per vehicle) -> its final point at 100 Hz."""
    from gcs.core.metrics import Mission

    offsets = scenario.formation.offsets
    legs = [np.asarray(scenario.formation.leader_start), through, np.asarray(scenario.target)]
    t = np.arange(0.0, seconds, 0.01)
    s = np.clip(t / seconds * 2, 0, 2)  # 0..1 first leg, 1..2 second
    leader = np.where((s < 1)[:, None], legs[0] + np.minimum(s, 1)[:, None] * (legs[1] - legs[0]),
                      legs[1] + (s - 1)[:, None] * (legs[2] - legs[1]))
    state = np.zeros((len(t), len(offsets), 12))
    state[:, :, :3] = leader[:, None] + offsets
    return Mission(t, state, state[:, :, :3].copy(), leader, np.zeros((0, 4)), np.zeros((0, 2)), np.zeros(0), {})


def test_a_flight_that_hits_an_obstacle_reached_nothing_and_one_too_close_is_flagged():
    """Offline, live and replayed flights take their outcome from gcs.core.metrics.table6: a collision is never a
    reached target, and a pass nearer than the safety distance (2 m here) is its own flag."""
    from gcs.core.metrics import table6

    s = parse_scenario(_small(obstacles=[{"kind": "cylinder", "center": [30, 20], "radius": 3, "top": 20}]))
    # vehicles at y = 20 +- 1: through the cylinder's middle; past it (at x = 30) 1 m and 5 m from its side
    hit, near, clear = (table6(_straight_flight(s, np.array([30.0, y, 5.0])), s, leader_arrived=True)
                        for y in (20.0, 25.0, 29.0))
    assert hit["collision"] and not hit["reached_target"] and hit["under_safety_distance"]
    assert not near["collision"] and near["reached_target"] and near["under_safety_distance"]
    assert 0.0 < near["min_obstacle_clearance_m"] <= 1.0 < s.safety_distance  # the legs are not level: 0.92 m
    assert clear["reached_target"] and not clear["under_safety_distance"] and not clear["collision"]
    assert s.safety_distance < clear["min_obstacle_clearance_m"] <= 5.0


def test_the_least_distance_between_two_vehicles_is_a_metric():
    """A translating formation keeps its offsets' least distance; one vehicle swinging to 0.3 m of another for a
    single 10 ms sample is seen."""
    from gcs.core.metrics import pair_indices, table6

    s = parse_scenario(_small(obstacles=[]))
    offsets = s.formation.offsets
    i, j = pair_indices(len(offsets))
    nominal = float(np.linalg.norm(offsets[i] - offsets[j], axis=-1).min())
    flight = _straight_flight(s, np.array([30.0, 20.0, 5.0]))
    assert table6(flight, s, leader_arrived=True)["min_vehicle_distance_m"] == pytest.approx(nominal)
    k = len(flight.time) // 3
    flight.state[k, 1, :3] = flight.state[k, 0, :3] + [0.3, 0.0, 0.0]
    assert table6(flight, s, leader_arrived=True)["min_vehicle_distance_m"] == pytest.approx(0.3)


def test_two_vehicles_whose_propellers_touch_collided_and_reached_nothing():
    """Vehicles touch where they come nearer each other than their two reaches (arm plus propeller radius): then the
    flight collided, in an obstacle-free sky, and reached no target; a hair farther apart it did not collide."""
    from gcs.core.metrics import table6

    s = parse_scenario(_small(obstacles=[]))
    a, b = s.formation.vehicle_types()[:2]
    assert a.reach == pytest.approx(a.airframe.arm_length * (1 + 2**-0.5))  # no propeller given: the X frame's most
    touching = a.reach + b.reach
    flight = _straight_flight(s, np.array([30.0, 20.0, 5.0]))
    assert not table6(flight, s, leader_arrived=True)["collision"]
    k = len(flight.time) // 3
    for gap, collided in ((touching - 0.01, True), (touching + 0.01, False)):
        flight.state[k, 1, :3] = flight.state[k, 0, :3] + [0.0, gap, 0.0]
        row = table6(flight, s, leader_arrived=True)
        assert row["vehicle_contact"] == row["collision"] == collided
        assert row["reached_target"] == (not collided)
