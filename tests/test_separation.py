"""Separation (gcs.planning.separation): vehicles are kept apart where the predictor expects them, by the larger of
two sizes plus the scenario's margin, through neighbour lists; a formation that cannot keep its own vehicles apart is
refused."""

import numpy as np
import pytest

from gcs.core.scenario import ScenarioError, parse_scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.planning.separation import keep_separated, minimum, near_pairs, sizes

KNOWN = load_vehicle_types()
SIZE = np.array([0.8, 0.8, 1.0])  # m: two small vehicles and a larger one
MARGIN = 0.5


def horizon(points, steps=10):
    """A horizon (S, N, 3) that stands at ``points`` (N, 3)."""
    return np.repeat(np.asarray(points, dtype=np.float64)[None], steps, axis=0)


def test_a_size_is_the_propellers_span_and_the_minimum_takes_the_larger_of_two():
    a, b = KNOWN["quad_a"], KNOWN["quad_b"]
    np.testing.assert_allclose(sizes([a, b]), [2 * a.reach, 2 * b.reach])
    i, j = np.array([0, 0, 1]), np.array([1, 2, 2])
    np.testing.assert_allclose(minimum(SIZE, MARGIN, i, j), [1.3, 1.5, 1.5])


def test_planned_points_nearer_than_the_spacing_part_to_three_quarters_of_it():
    """Planned points 0.3 m apart, flown as planned (the prediction agrees): held at 1.5 m, 0.75 of the 2 m spacing
    and more than the 1.3 m minimum, from the spacing on (two rounds of the smooth floor)."""
    offsets = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    targets = horizon([[0.0, 0.0, 5.0], [0.3, 0.0, 5.0]], 100)
    out = keep_separated(targets, horizon(targets[0]), SIZE[:2], MARGIN, offsets, 2.0)
    once = 1.5 + 0.5 * np.exp((0.3 - 2.0) / 0.5)
    assert np.linalg.norm(out[50, 1] - out[50, 0]) == pytest.approx(1.5 + 0.5 * np.exp((once - 2.0) / 0.5), abs=1e-9)


def test_a_formation_flown_as_planned_is_never_moved():
    offsets = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    targets = horizon(offsets + [10.0, 10.0, 5.0], 100)
    out = keep_separated(targets, horizon(targets[0]), SIZE, MARGIN, offsets, 2.0)
    np.testing.assert_array_equal(out, targets)


def test_a_pair_predicted_too_near_is_parted_along_their_line_by_half_each_even_where_the_points_are_apart():
    """The points stand the nominal 2 m apart, but the vehicles are predicted 0.4 m apart (both drifting): their points
    move apart by what the predicted pair lacks, mapped smoothly (never below the 1.3 m minimum, from 0.5 m beyond
    it on), half each along x; the third vehicle, far away, is not moved. With a spacing of 1.5 m the push starts at
    the spacing."""
    offsets = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 9.0, 0.0]])
    targets = horizon(offsets + [0.0, 0.0, 5.0], 100)
    predicted = horizon([[0.8, 0.0, 5.0], [1.2, 0.0, 5.0], [0.0, 9.0, 5.0]])
    out = keep_separated(targets, predicted, SIZE, MARGIN, offsets, 2.0)
    move = out[0] - targets[0]
    assert move[0, 0] < 0 < move[1, 0] and move[0, 0] == pytest.approx(-move[1, 0])
    np.testing.assert_array_equal(move[:, 1:], 0.0)
    np.testing.assert_array_equal(move[2], 0.0)
    keep, soft = 1.3, 0.5
    once = keep + soft * np.exp((0.4 - keep - soft) / soft)  # the first round's floor
    twice = keep + soft * np.exp((once - keep - soft) / soft)  # the second sees the moved prediction
    assert 1.3 < 0.4 + (move[1, 0] - move[0, 0]) == pytest.approx(twice, abs=1e-9)
    np.testing.assert_allclose(out - out[:1], targets - targets[:1], atol=1e-12)  # a steady pair: one move throughout
    tight = keep_separated(targets, predicted, SIZE, MARGIN, offsets, 1.5)[0]
    assert 1.3 < tight[1, 0] - tight[0, 0] - (targets[0, 1, 0] - targets[0, 0, 0]) + 0.4 < 1.5


def test_each_sample_judges_a_pair_and_the_moves_run_smoothly_between_samples():
    """Two on one point at one sample (the 6th of ten, planned step 59) part there along their nominal offsets, by
    more than their minimum; before the 5th and after the 7th sample nothing moves, and between them the move runs
    linearly (no step in the points, so none in their feed-forward)."""
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    targets = horizon(offsets, 100)
    predicted = horizon(offsets)
    predicted[5] = [[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]]
    out = keep_separated(targets, predicted, SIZE[:2], MARGIN, offsets, 3.0)
    move = out - targets
    assert move[59, 0, 1] < 0 < move[59, 1, 1] and move[59, 1, 1] - move[59, 0, 1] > 1.3
    np.testing.assert_array_equal(move[:, :, [0, 2]], 0.0)
    np.testing.assert_array_equal(move[:50], 0.0)
    np.testing.assert_array_equal(move[69:], 0.0)
    steps = np.abs(np.diff(move[:, 1, 1]))
    assert steps.max() <= move[59, 1, 1] / 10 + 1e-12  # ten steps from one sample to the next


def test_neighbour_lists_find_every_pair_that_can_come_within_reach_and_no_far_one():
    """Against all pairs measured sample by sample, on 200 vehicles scattered over 60 m moving up to 1 m within the
    horizon (seeded)."""
    rng = np.random.default_rng(7)
    start = rng.uniform(0, 60, (200, 3))
    velocity = rng.uniform(-1, 1, (200, 3))
    points = start + np.linspace(0, 1, 10)[:, None, None] * velocity
    i, j = near_pairs(points, 2.5)
    found = set(zip(i.tolist(), j.tolist(), strict=True))
    a, b = np.triu_indices(200, 1)
    within = np.linalg.norm(points[:, a] - points[:, b], axis=-1).min(axis=0) < 2.5
    assert set(zip(a[within].tolist(), b[within].tolist(), strict=True)) <= found
    assert len(found) < 0.05 * len(a)  # a neighbour list, not all pairs


def test_a_formation_nearer_than_its_separation_minimum_is_refused_naming_the_slots():
    doc = {"name": "tight", "map": {"min": [0, 0, 0], "max": [60, 40, 20]}, "target": [50, 20, 5],
           "formation": {"leader_start": [10, 20, 5], "shape": {"kind": "line", "spacing": 1.2, "types": "quad_a",
                                                                 "count": 3}}}
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(doc, KNOWN)
    where, message = caught.value.errors[0]
    assert where == "formation.shape (slots 0 and 1, sysids 1 and 2)"
    assert "1.20 m from vehicles.0, nearer than their separation minimum 1.29 m" in message
    parse_scenario({**doc, "separation_margin": 0.3}, KNOWN)  # 0.79 m + 0.3 m: allowed
