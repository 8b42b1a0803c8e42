"""Wind: the disturbance read from telemetry, the headroom it leaves the plan, and the paper mission flown in it."""

from dataclasses import replace

import numpy as np
import pytest

from gcs.core.scenario import load_scenario
from gcs.core.settings import GUSTY_WIND, PAPER_SCENARIO
from gcs.mission.flight_paths import fly_offline
from gcs.planning.wind import MIN_SHARE, WindEstimate, budget, headroom
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.simulation import Fleet

WIND = Disturbances.load(GUSTY_WIND)


def _hover_estimates(vehicle_types, disturbances: Disturbances | None, cycles: int = 200) -> np.ndarray:
    """(cycles - 10, N, 3) estimates of vehicles hovering at 20 m, read once per 100 ms cycle as the planner does."""
    fleet = Fleet(vehicle_types, Fleet.hovering_at(np.tile([0.0, 0.0, 20.0], (len(vehicle_types), 1))), disturbances)
    drag = np.array([t.drag for t in vehicle_types])
    hover = np.tile([0.0, 0.0, 20.0], (100, len(vehicle_types), 1))
    estimate, out = None, []
    for _ in range(cycles):
        fleet.run(hover)
        estimate = WindEstimate.start(fleet.state, drag) if estimate is None else estimate.updated(fleet.state, 0.1)
        out.append(estimate.disturbance)
    return np.array(out[10:])


def test_the_estimate_reads_the_mean_wind_of_the_gusty_file_for_both_types(types):
    """The file pushes 1.5 N along x and -0.5 N along y on average: 1.47 / -0.49 m/s^2 on the light type, 1.07 /
    -0.36 on the heavy one. Measured over 19 s of hover: within 0.06 and 0.16 m/s^2 (the gusts of 0.8 s and the 0.2 Hz
    sinusoid do not average out in 19 s: half a metre per second squared of standard deviation, as the wind has)."""
    pair = [types["quad_a"], types["quad_b"]]
    mean = _hover_estimates(pair, WIND).mean(axis=0)
    expected = np.array(WIND.wind.mean[:2]) / np.array([[t.airframe.mass] for t in pair])
    np.testing.assert_allclose(mean[:, :2], expected, atol=0.25)
    assert np.all(mean[:, 2] == 0.0)  # horizontal only


def test_the_estimate_reads_no_wind_in_calm_air(types):
    calm = _hover_estimates([types["quad_a"], types["quad_b"]], None, cycles=40)
    assert np.abs(calm).max() < 0.05


def test_a_wind_stronger_than_the_budget_is_cut_to_leave_the_plan_its_least_share(types):
    light = types["quad_a"]
    disc, box = budget(light)
    assert box < disc  # this project's controller: its per-axis limit (5 m/s^2) binds before its tilt (40 degrees)
    seen = np.array([[[2.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[9.0, 0.0, 0.0], [1.0, -1.0, 0.0]]])  # two cycles
    estimate = replace(WindEstimate.start(np.zeros((2, 12)), np.zeros((2, 3))), seen=seen)
    room = headroom(np.array([budget(light)] * 2), estimate, 3.5)
    np.testing.assert_allclose(room["wind"][0], [box - MIN_SHARE * 3.5, 0.0])
    np.testing.assert_allclose(room["wind"][1], [1.0, -1.0])  # within the budget: as it is
    # the stops are planned against the corners of the box round each vehicle's recent disturbances, cut alike
    np.testing.assert_allclose(room["gusts"][:, 0], [[2.0, 0.0], [2.0, 0.0], room["wind"][0], room["wind"][0]])
    np.testing.assert_allclose(room["gusts"][:, 1], [[0.0, -1.0], [0.0, 0.0], [1.0, -1.0], [1.0, 0.0]])
    assert budget(types["px4_sih_quadx"])[1] == np.inf  # PX4 flies it: its tilt alone


@pytest.mark.slow
def test_the_paper_mission_in_gusty_wind_keeps_both_types_on_their_points():
    """With the wind behind it the plan must not overshoot the target, a light vehicle braking must not fall behind
    its point, and a heavy one must not leave its point under saturated attitude control. The plan leaves every
    vehicle the 1.25 m/s^2 a reshaping may ask on top: the flight keeps stability at 100 %, every vehicle within
    0.45 m of its point, at 7.0 m/s."""
    s = load_scenario(PAPER_SCENARIO)
    executor = fly_offline(s, wind=GUSTY_WIND, progress=False)
    m = executor.result
    error = np.linalg.norm(executor.mission.state[:, :, :3] - executor.mission.targets, axis=-1)
    positions = executor.mission.state[:, :, :3]
    final = np.asarray(s.target) + s.formation.offsets
    # how far past its final point each vehicle flew, along the way the formation came in (its mean velocity over
    # the 3 s before every vehicle was within the arrival tolerance)
    arrived = int(np.flatnonzero(np.linalg.norm(positions - final, axis=-1).max(axis=1) <= 1.0)[0])
    way = positions[arrived, :, :3].mean(axis=0) - positions[arrived - 300, :, :3].mean(axis=0)
    past = ((positions[arrived:] - final) @ (way / np.linalg.norm(way))).max(axis=0)
    print({k: m[k] for k in ("mean_speed_mps", "tracking_error_m", "formation_stability", "min_obstacle_clearance_m")},
          "largest error per vehicle", error.max(axis=0), "past the final points", past)
    assert m["reached_target"] and not m["under_safety_distance"]
    assert m["formation_stability"] >= 0.98
    assert error.max() <= 0.7  # 0.45 m measured: a vehicle as far off its point as the arrival tolerance's 1 m fails
    assert past.max() <= 0.5  # stopped on them, not flown through with the wind behind
    # the wind costs speed, within what the acceleration budget explains: 7.0 m/s flown; the round-off of other
    # machines and library builds moves a mission's speed by a fraction of a percent, and this bound leaves 3 %
    assert m["mean_speed_mps"] >= 6.8
