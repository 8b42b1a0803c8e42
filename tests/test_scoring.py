"""The scoring sample (gcs.planning.scoring): a fleet larger than ``scoring_vehicles`` is scored on that many, each
type by its share, those with the most at stake first; a smaller fleet whole; the costs scaled to the fleet."""

import numpy as np
import pytest

from gcs.core.scenario import load_scenario, parse_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.planner import Memory, build_problem, evaluate, plan_cycle
from gcs.planning.scoring import choose, everyone, quotas

KNOWN = load_vehicle_types()


def test_quotas_follow_the_types_shares_and_give_every_type_one():
    assert quotas(["a"] * 32 + ["b"] * 32, 8) == {"a": 4, "b": 4}
    assert quotas(["a"] * 60 + ["b"] * 4, 8) == {"a": 7, "b": 1}
    assert quotas(["a"] * 62 + ["b"] + ["c"], 4) == {"a": 2, "b": 1, "c": 1}
    assert sum(quotas(["a"] * 5 + ["b"] * 6 + ["c"] * 7, 8).values()) == 8


def test_a_small_fleet_is_scored_whole_and_a_large_one_on_those_nearest_obstacles_and_farthest_off_first():
    names = ["a", "b"] * 16
    assert np.array_equal(choose(names, np.ones(32), np.zeros(32), 32).index, everyone(32).index)
    clearance = np.full(32, 10.0)
    clearance[[6, 9]] = 0.5  # an a and a b beside an obstacle
    error = np.zeros(32)
    error[[20, 31]] = 2.0  # an a and a b far off their points
    sample = choose(names, clearance, error, 8, near=1.0, off=0.5)
    assert len(sample.index) == 8 and sample.weights.sum() == 32.0
    assert {6, 9, 20, 31} <= set(sample.index.tolist())
    np.testing.assert_array_equal(sample.weights[np.isin(sample.index, [6, 9, 20, 31])], 1.0)  # for themselves
    calm = choose(names, np.full(32, 10.0), np.zeros(32), 8, near=1.0, off=0.5)  # none at stake: spread evenly
    np.testing.assert_array_equal(calm.weights, 4.0)
    np.testing.assert_array_equal(calm.index, [0, 1, 10, 11, 20, 21, 30, 31])  # each type from its front to its back
    assert [names[k] for k in sample.index].count("a") == 4
    assert np.all(np.diff(sample.index) > 0)  # formation order, for J1's cyclic pairs


def test_with_every_vehicle_at_stake_one_of_each_type_still_stands_for_the_rest():
    # all 64 far off their points (a live fleet shaken by its links): the stake picks stop one short of each quota, so
    # that the weights still sum to the fleet and the sample is not taken for the whole fleet
    names = ["a", "b"] * 32
    sample = choose(names, np.full(64, 10.0), np.linspace(1.0, 2.0, 64), 8, near=1.0, off=0.5)
    assert len(sample.index) == 8 and not sample.whole and sample.weights.sum() == 64.0
    assert sorted(sample.weights.tolist()) == [1.0] * 6 + [29.0] * 2  # three at stake and one for 29 others, per type
    assert everyone(8).whole


def scenario(n: int, limit: int):
    doc = load_scenario(PAPER_SCENARIO).model_dump()
    doc["formation"] = {"shape": {"kind": "grid", "spacing": 3.0, "types": {"quad_a": n // 2, "quad_b": n - n // 2}}}
    doc["planner"]["scoring_vehicles"] = limit
    return parse_scenario(doc, KNOWN)


def at_rest(s):
    n = len(s.formation.vehicles)
    history = np.zeros((n, 30, 12))
    history[:, :, :3] = (np.asarray(s.formation.leader_start) + s.formation.offsets)[:, None]
    return history


def test_a_sample_of_a_fleet_at_rest_in_formation_scores_as_the_whole_fleet_does():
    """At rest in the open, in formation, every vehicle of a type responds alike: the sample's weighted tracking and
    risk equal the whole fleet's to a part in a thousand (float32 networks); J1 is measured on the sample's own
    cyclic pairs, other pairs than the fleet's, and is only checked to be a cost."""
    s = scenario(32, 8)
    problem = build_problem(s, s.formation.vehicle_types(KNOWN))
    history = at_rest(s)
    memory = Memory(targets=s.formation.offsets + s.formation.leader_start,
                    target_velocity=np.zeros_like(s.formation.offsets))
    params = np.array([[0.004, 30.0], [0.009, 80.0]])
    start = np.asarray(s.formation.leader_start)
    whole = evaluate(problem, start, history, params, memory)
    sample = problem.sample(history[:, -1], memory.targets)
    assert len(sample.index) == 8
    part = evaluate(problem, start, history, params, memory, sample=sample)
    np.testing.assert_allclose(part[:, 1:], whole[:, 1:], rtol=1e-3)
    assert np.all(part[:, 0] >= 0.0) and np.isfinite(part[:, 0]).all()


@pytest.mark.parametrize("n, shaken", [(4, 0.0), (64, 0.0), (64, 1.0)])
def test_a_cycle_plans_every_vehicle_whatever_the_sample(n, shaken):
    s = scenario(n, 8)
    problem = build_problem(s, s.formation.vehicle_types(KNOWN))
    history = at_rest(s)
    history[:, :, :3] += np.random.default_rng(1).normal(0.0, shaken, (n, 1, 3))  # 1 m: every vehicle at stake
    cycle = plan_cycle(problem, s.formation.leader_start, history, np.random.default_rng(0))
    assert cycle.targets.shape == (100, n, 3) and np.isfinite(cycle.targets).all()
    if not shaken:  # in formation: no pair near enough for separation to move its points
        np.testing.assert_allclose(cycle.targets[-1] - cycle.leader[-1], s.formation.offsets, atol=1e-6)
