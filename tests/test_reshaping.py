"""Reshaping (gcs.planning.reshaping): where the way is narrower than the formation it becomes a column on the
leader's own path, and stands nominal again once the way is wide; stability counts the intended shape."""

from dataclasses import replace

import numpy as np
import pytest

from gcs.core.metrics import Mission, table6
from gcs.core.scenario import parse_scenario
from gcs.core.settings import GUSTY_WIND
from gcs.mission.flight_paths import fly_offline
from gcs.planning.map_suite import SAFETY, suite_map
from gcs.planning.planner import Problem
from gcs.planning.random_fields import PAPER_OFFSETS
from gcs.planning.reshaping import (
    BEND_MIN,
    RESHAPE_ACCELERATION,
    RESHAPE_SPEED,
    Shape,
    bend_speed,
    column_points,
    fits_ahead,
    places,
    shares_over,
    spacing,
)
from gcs.vehicle.dynamics import DT

OFFSETS = np.array(PAPER_OFFSETS)


def test_the_column_takes_the_vehicles_front_first_one_nominal_spacing_apart():
    assert spacing(OFFSETS) == 2.0
    assert places(OFFSETS, np.array([1.0, 0.0, 0.0])).tolist() == [2, 0, 3, 1]  # x = +2 in front
    assert places(OFFSETS, np.array([-1.0, 0.0, 0.0])).tolist() == [0, 2, 1, 3]
    assert places(OFFSETS, np.array([0.0, -1.0, 0.0])).tolist() == [2, 3, 0, 1]  # y = -2 in front


def test_column_points_lie_on_the_path_the_leader_flew_at_their_distances_behind():
    # the leader flew 10 m along x, then 10 m along y, and flies on along y at 8 m/s
    leg = np.linspace(0.0, 10.0, 1001)[:, None]
    trail = np.concatenate([leg * [1.0, 0.0, 0.0], [10.0, 0.0, 0.0] + leg[1:] * [0.0, 1.0, 0.0]])
    shape = Shape(1.0, trail, 20.0, np.arange(4), 20.0)
    leader = np.array([10.0, 10.0, 0.0]) + np.arange(1, 101)[:, None] * [0.0, 0.008, 0.0]  # (100, 3)
    points = column_points(shape, leader[None], np.array([0.0, 2.0, 12.0, 25.0]))[0]  # (100, 4, 3)
    np.testing.assert_allclose(points[:, 0], leader, atol=1e-9)  # the front vehicle flies the leader's point
    np.testing.assert_allclose(points[-1, 1], [10.0, 8.8, 0.0], atol=1e-6)  # 2 m behind, on the y leg
    np.testing.assert_allclose(points[-1, 2], [8.8, 0.0, 0.0], atol=1e-6)  # 12 m behind: round the corner
    np.testing.assert_allclose(points[-1, 3], [-4.2, 0.0, 0.0], atol=1e-6)  # behind the trail: its first leg on
    step = np.linalg.norm(np.diff(points[:, 2], axis=0), axis=1)
    np.testing.assert_allclose(step, 0.008, atol=1e-6)  # every place moves at the leader's speed along the path


def test_the_column_flies_no_faster_than_its_sharpest_bend_behind_the_leader_can_be_turned():
    angle = np.linspace(0.0, np.pi / 2, 786)[:, None]  # a quarter circle of 5 m radius, then 10 m straight on
    bend = np.concatenate([5.0 * np.sin(angle), 5.0 - 5.0 * np.cos(angle), 0.0 * angle], axis=1)
    straight = bend[-1] + np.linspace(0.0, 10.0, 1001)[1:, None] * [0.0, 1.0, 0.0]
    shape = Shape(1.0, np.concatenate([bend, straight]), 20.0, np.arange(4), 20.0)
    assert bend_speed(shape, 20.0, 2.8) == pytest.approx(np.sqrt(2.8 * 5.0), rel=0.02)  # v^2 / r = 2.8 m/s^2
    assert bend_speed(shape, 9.0, 2.8) > 50.0  # the column's length behind is straight: no limit to speak of
    back = Shape(1.0, np.concatenate([straight[::-1], straight[1:]]), 20.0, np.arange(4), 20.0)  # there and back
    assert bend_speed(back, 20.0, 2.8) == BEND_MIN


def test_the_share_moves_within_the_reshaping_speed_and_acceleration_also_where_it_turns_back():
    """A column whose vehicle that moves most has 4 m to go forms in 4 / 2 + 2 / 1.25 = 3.6 s; half way in the way
    turns wide and the share turns back without a jump in any vehicle's velocity (a share at a constant rate jumped
    by twice the reshaping speed there)."""
    moved = 4.0
    shape = Shape(0.0, np.zeros((2, 3)), 0.0, np.arange(4), 6.0, displacement=moved)
    assert shares_over(shape, False, 100)[0].max() == 0.0  # nominal stays nominal

    def fly(shape, narrow, cycles):
        shares = []
        for _ in range(cycles):
            out, pace = shares_over(shape, narrow, 100)
            shares.append(out)
            shape = replace(shape, share=float(out[-1]), pace=pace)
        return np.concatenate(shares), shape

    forming, formed = fly(shape, True, 40)
    arrived = int(np.argmax(forming == 1.0)) * DT
    assert arrived == pytest.approx(moved / RESHAPE_SPEED + RESHAPE_SPEED / RESHAPE_ACCELERATION, abs=0.05)
    assert formed.share == 1.0 and formed.pace == 0.0  # at rest in the column
    rising, mid = fly(shape, True, 10)  # 1 s in: still on its way
    assert 0.0 < mid.share < 1.0 and mid.pace > 0.0
    back, rest = fly(mid, False, 40)
    share = np.concatenate([[0.0], rising, back])
    speed = np.diff(share) / DT * moved  # m/s of the vehicle that moves most, relative to the leader
    assert np.abs(speed).max() <= RESHAPE_SPEED + 1e-9
    # within the acceleration; the step that lands on the goal ends the pace a little sooner (0.17 m/s^2 at 1.5)
    assert np.abs(np.diff(speed)).max() / DT <= RESHAPE_ACCELERATION + 0.2
    assert speed.min() < -1.0  # it did turn back, and came to rest nominal
    assert rest.share == 0.0 and rest.pace == 0.0 and rest.nominal


def test_the_nominal_formation_fits_open_air_and_not_the_door():
    s = suite_map("door", 0)
    problem = Problem.build(s, [], None)
    wall = s.obstacles[0].min[0]
    start = np.asarray(s.formation.leader_start, dtype=float)
    assert fits_ahead(s, problem.guide, start, OFFSETS)  # the start is far from the wall
    near = problem.guide.path_from(start, 200.0, 1.0)
    before = near[np.argmin(np.abs(near[:, 0] - (wall - 15.0)))]  # 15 m before the wall, on the way to the door
    assert not fits_ahead(s, problem.guide, before, OFFSETS)


@pytest.mark.slow
def test_in_gusty_wind_a_column_that_turns_back_as_the_leader_brakes_keeps_its_vehicles_apart():
    """Corridor 9 in the gusty wind file: half way out of a column the way ahead turns narrow again while the leader
    brakes, with a gust of 3.4 m/s^2 from behind. The leader plans within every budget less what a reshaping may ask
    on top, so that the light vehicle at the column's back can still brake for its point instead of overshooting it
    into the vehicle ahead: no two come nearer each other than their rotors and a spacing's quarter (0.79 + 0.5 m;
    1.61 m measured)."""
    s = suite_map("corridor", 9)
    m = fly_offline(s, wind=GUSTY_WIND, progress=False).result
    print({k: m[k] for k in ("reached_target", "min_vehicle_distance_m", "min_obstacle_clearance_m", "mean_speed_mps",
                             "tracking_error_m", "formation_stability")})
    reach = max(t.reach for t in s.formation.vehicle_types())
    assert m["reached_target"] and not m["collision"] and not m["under_safety_distance"]
    assert m["min_vehicle_distance_m"] >= 2 * reach + 0.25 * spacing(s.formation.offsets)


@pytest.mark.slow
def test_a_door_as_wide_as_the_formation_plus_twice_the_safety_distance_is_flown_in_a_column_and_left_nominal():
    """The door is 6 m wide: the nominal formation (2 m across) would pass it with its outer vehicles exactly at the
    safety distance. The planned points go through it in a column, all at the safety distance or more, no two nearer
    each other than their separation minimum (their size and a margin), and the formation arrives nominal."""
    s = suite_map("door", 0)
    executor = fly_offline(s, progress=False)
    m = executor.result
    targets = np.array(executor.record.targets)  # (T, N, 3)
    planned = s.clearance(targets)
    print({k: m[k] for k in ("reached_target", "min_obstacle_clearance_m", "reshaped_share", "formation_stability",
                             "mean_speed_mps", "tracking_error_m")}, "planned points' least clearance", planned.min())
    assert m["reached_target"] and not m["collision"]
    assert 0.1 < m["reshaped_share"] < 0.9  # a column for the door, nominal before and after it
    assert planned.min() >= SAFETY  # the points fly the leader's path through the door's middle (3 m from each jamb)
    # the blend into the column brings the two vehicles of one side nearer than the nominal 2 m while it lasts; the
    # vehicles, where the predictor expects them, are kept their separation minimum apart and more
    assert m["min_separation_excess_m"] >= 0.0
    np.testing.assert_allclose(targets[-1] - targets[-1, 0], OFFSETS - OFFSETS[0], atol=1e-6)  # restored at the end


def test_formation_stability_counts_the_intended_shape_not_the_nominal():
    s = parse_scenario({"name": "open", "map": {"min": [0, 0, 0], "max": [60, 40, 20]},
                        "formation": {"leader_start": [10, 20, 5], "vehicles": [
                            {"sysid": k + 1, "type": "quad_a", "offset": o} for k, o in enumerate(PAPER_OFFSETS)]},
                        "target": [50, 20, 5]})
    t = np.arange(0.0, 4.0, 0.01)
    leader = np.array([10.0, 20.0, 5.0]) + (t / 4.0)[:, None] * [40.0, 0.0, 0.0]
    column = OFFSETS * [1.0, 0.0, 0.0]  # vehicles 0 and 1 keep 4 m in the column too: squeeze them to 1 m
    column[1, 0] = -1.0
    reshaped = (t > 1.0) & (t < 3.0)
    targets = leader[:, None] + np.where(reshaped[:, None, None], column, OFFSETS)
    state = np.zeros((len(t), 4, 12))
    state[:, :, :3] = targets
    row = table6(Mission(t, state, targets, leader, np.zeros((0, 4)), np.zeros((0, 2)), np.zeros(0), {}), s, True)
    assert row["formation_stability"] == 1.0  # the vehicles flew the shape they were given
    assert row["reshaped_share"] == pytest.approx(reshaped.mean())
    nominal = table6(Mission(t, state, np.full_like(targets, np.nan), leader, np.zeros((0, 4)), np.zeros((0, 2)),
                             np.zeros(0), {}), s, True)  # a log without setpoints: the nominal shape is the measure
    assert nominal["formation_stability"] == pytest.approx(1.0 - reshaped.mean())


def test_a_paused_formation_brakes_its_reshaping_and_stands_in_the_shape_it_has():
    """Half way into a column when the mission pauses: the share's pace brakes at the reshaping acceleration to
    rest (2 m/s relative at most, 1.6 s to stop) and stays there, nominal or column neither, while the leader holds;
    a nominal formation that reaches a narrow way while paused does not start a column."""
    moved = 4.0
    shape = Shape(0.0, np.zeros((2, 3)), 0.0, np.arange(4), 6.0, displacement=moved)
    for _ in range(10):  # 1 s on the way into the column
        out, pace = shares_over(shape, True, 100)
        shape = replace(shape, share=float(out[-1]), pace=pace)
    assert 0.0 < shape.share < 1.0 and shape.pace > 0.0
    held = []
    for _ in range(40):
        out, pace = shares_over(shape, True, 100, hold=True)
        held.append(out)
        shape = replace(shape, share=float(out[-1]), pace=pace)
    held = np.concatenate(held)
    speed = np.diff(held) / DT * moved
    assert speed.min() >= -1e-9  # it never turns back either
    stopped = int(np.argmax(speed <= 1e-9)) * DT
    assert stopped <= RESHAPE_SPEED / RESHAPE_ACCELERATION + 0.05  # braked within its stopping time
    assert shape.pace == 0.0 and 0.0 < shape.share < 1.0
    assert np.ptp(held[int(2.0 / DT):]) == 0.0  # at rest where it stopped
    nominal = Shape(0.0, np.zeros((2, 3)), 0.0, np.arange(4), 6.0, displacement=moved)
    assert shares_over(nominal, True, 100, hold=True)[0].max() == 0.0
