"""The seeded map suite (gcs.planning.map_suite): every class draws valid missions with its own kind of trouble."""

import numpy as np
import pytest

from gcs.planning.gridmap import build_map
from gcs.planning.guide import build_guide
from gcs.planning.map_suite import CLASSES, SAFETY, opening, suite_map
from gcs.planning.planner import Problem

SEEDS = range(3)


@pytest.mark.slow
@pytest.mark.parametrize("kind", CLASSES)
def test_every_class_draws_valid_missions_with_a_way_to_the_target(kind):
    for seed in SEEDS:
        s = suite_map(kind, seed)
        assert s.name == f"{kind}-{seed}" and s.safety_distance == SAFETY
        guide = build_guide(build_map(s), s.target, Problem.margin_of(s))
        start = np.asarray(s.formation.leader_start, dtype=float)
        assert np.isfinite(guide.distance_at(start[None])[0]), (kind, seed)  # the target can be reached
    assert suite_map(kind, 1).obstacles != suite_map(kind, 2).obstacles  # seeds draw other maps
    assert suite_map(kind, 1) == suite_map(kind, 1)


def test_the_door_is_as_wide_as_the_formation_plus_twice_the_safety_distance():
    width = opening()
    assert width == 2.0 + 2 * SAFETY  # the paper formation: 4 m along the way, 2 m across it
    for seed in SEEDS:
        s = suite_map("door", seed)
        x = s.obstacles[0].min[0] + 1.0  # in the wall
        ys = np.arange(0.0, 60.0, 0.05)
        free = s.clearance(np.stack([np.full_like(ys, x), ys, np.full_like(ys, 2.0 + width / 2)], axis=1)) > 0
        assert free.sum() * 0.05 == pytest.approx(width, abs=0.1)  # one hole, of the door's width


def test_the_forest_has_at_least_25_trees_and_the_start_near_class_starts_next_to_one():
    for seed in SEEDS:
        assert len(suite_map("forest", seed).obstacles) >= 25
        s = suite_map("start_near", seed)
        nearest = s.clearance(s.starts()).min()
        assert SAFETY < nearest <= SAFETY + 1.5


def test_climb_and_overhang_block_the_whole_width_so_the_way_is_over_or_under():
    for kind, over in (("climb", True), ("overhang", False)):
        for seed in SEEDS:
            [box] = suite_map(kind, seed).obstacles
            assert box.min[1] == 0.0 and box.max[1] == 60.0
            assert (box.min[2] == 0.0) == over and (box.max[2] == 40.0) == (not over)
