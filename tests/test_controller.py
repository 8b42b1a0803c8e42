"""Closed-loop behaviour of the sliding-mode controller and its RBF observers (both types mixed)."""

import numpy as np
import pytest

from gcs.core.formation import Formation
from gcs.core.metrics import formation_summary, tracking_error
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.dynamics import DT, hover_rotor_speed, rotor_speed_from_throttle
from gcs.vehicle.fly import fly_formation
from gcs.vehicle.simulation import Fleet
from gcs.vehicle.trajectories import FigureEight, curve_size_for, line
from tests.conftest import hold

GUSTY = Disturbances.model_validate({
    "seed": 11,
    "wind": {
        "mean": [1.5, -1.0, 0.5, 0.0, 0.0, 0.0],
        "sinusoids": [{"frequency": 0.2, "amplitude": [1.0, 1.0, 0.5, 0.01, 0.01, 0.005]}],
        "gust_std": [0.5, 0.5, 0.3, 0.01, 0.01, 0.005],
        "gust_time_constant": 0.8,
        "bound": [3.0, 3.0, 1.5, 0.04, 0.04, 0.02],
    },
})


def test_hover_holds_within_a_centimetre_and_at_the_analytic_rotor_speed(mixed):
    start = np.array([[0, 0, 0], [3, 0, 0], [0, 3, 10], [3, 3, 10]], float)
    fleet = Fleet(mixed, Fleet.hovering_at(start))
    chunk = fleet.run(hold(start, 10_000))
    assert np.abs(chunk.state[:, :, :3] - start).max() < 0.01
    w = rotor_speed_from_throttle(chunk.throttle[-1], fleet.params)
    np.testing.assert_allclose(w, np.repeat(hover_rotor_speed(fleet.params)[:, None], 4, 1), rtol=0.01)


def test_hover_recovers_from_a_kick(mixed):
    """1 m/s sideways, 10 degrees of roll and a yaw-rate kick: back within 1 cm after 4 s."""
    start = np.zeros((4, 3)) + np.arange(4)[:, None] * [3.0, 0, 0]
    state = Fleet.hovering_at(start)
    state[:, 4], state[:, 6], state[:, 11] = 1.0, np.radians(10), 0.5
    fleet = Fleet(mixed, state)
    chunk = fleet.run(hold(start, 10_000))
    late = chunk.state[4000:, :, :3]
    assert np.abs(late - start).max() < 0.01
    assert np.abs(chunk.state[4000:, :, 8]).max() < np.radians(0.5)  # yaw back to 0


def test_5m_step_settles_without_overshoot(mixed):
    """Steps along x (types A, B) and z (A, B) in one batch.

    The approach profile plans braking at 3 of the 5 m/s^2 available, so in theory there
    is no overshoot at all; 1 cm (0.2 % of the step) allows for the attitude lag. Measured:
    0.1 mm short of the target at most, within 10 cm (2 %) by 3.4 s.
    """
    goal = np.array([[5, 0, 0], [5, 0, 0], [0, 0, 5], [0, 0, 5]], float)
    fleet = Fleet(mixed, Fleet.hovering_at(np.zeros((4, 3))))
    pos = fleet.run(hold(goal, 8000)).state[:, :, :3]
    along = np.array([pos[:, 0, 0], pos[:, 1, 0], pos[:, 2, 2], pos[:, 3, 2]]).T
    assert along.max() - 5.0 < 0.01
    assert np.abs(along[4000:] - 5.0).max() < 0.1  # settled (2 %) by 4 s
    assert np.abs(along[-1] - 5.0).max() < 0.005
    cross = np.array([pos[:, 0, 1:], pos[:, 1, 1:], pos[:, 2, :2], pos[:, 3, :2]])
    assert np.abs(cross).max() < 0.03  # the other axes stay put (tilting costs ~1 cm of height)


def test_long_step_respects_velocity_and_acceleration_limits(mixed):
    """60 m moves, two of them with a 30 m climb: per-axis speed and acceleration capped.

    Thrust is set for the commanded vertical acceleration at the current tilt, so the
    attitude lag cannot push the flown acceleration past the command: measured peak
    4.99997 m/s^2 and 10.0004 m/s; 1 % tolerance on both for other platforms' rounding.
    """
    goal = np.array([[60, 0, 0], [60, 0, 0], [0, 60, 30], [0, -60, 30]], float)
    fleet = Fleet(mixed, Fleet.hovering_at(np.zeros((4, 3))))
    state = fleet.run(hold(goal, 20_000)).state
    vel = state[:, :, 3:6]
    acc = np.abs(np.diff(vel, axis=0) / DT)
    assert np.abs(vel).max() < 10.0 * 1.01
    assert acc.max() < 5.0 * 1.01
    assert np.abs(fleet.state[:, :3] - goal).max() < 0.01


def test_10mps_figure_eight_tracking(mixed):
    """Peak speed 10 m/s, per-axis acceleration up to 4 m/s^2, both types, 25 s.

    The feed-forward of the leader's velocity and acceleration leaves only the attitude
    lag (command filter at 40 rad/s, attitude surface at 12 1/s) as error: measured RMS
    8-9 mm, max 19 mm. Bound: 2 cm RMS, 5 cm max.
    """
    offsets = np.array([[-2, 0, 0], [2, 0, 0], [-2, -2, 0], [2, -2, 0]], float)
    formation = Formation(vehicles=[{"sysid": k + 1, "type": t.name, "offset": o}
                                    for k, (t, o) in enumerate(zip(mixed, offsets.tolist(), strict=True))])
    leader = FigureEight(start=np.zeros(3), speed=10.0, size=curve_size_for(10.0))
    flight = fly_formation(formation, mixed, leader, 25.0)
    err = tracking_error(flight.position, flight.target)
    assert np.linalg.norm(flight.state[:, 0, 3:6], axis=1).max() > 9.9  # it really flies 10 m/s
    assert np.sqrt(np.mean(err**2, axis=0)).max() < 0.02
    assert err.max() < 0.05


def _gusty_figure_eight_errors(mixed, observers):
    start = np.arange(4)[:, None] * np.array([3.0, 0, 0])
    # 1.5 m/s^2 peak leader acceleration plus up to 2.9 m/s^2 of wind to cancel stays under the
    # 5 m/s^2 limit: the comparison measures the observer, not the acceleration limit
    leader = FigureEight(start=np.zeros(3), speed=6.0, size=curve_size_for(6.0, 1.5))
    t = np.arange(20_000) * DT
    pos, vel, acc = leader.sample(t)
    fleet = Fleet(mixed, Fleet.hovering_at(start), GUSTY, observers=observers)
    ref = pos[:, None] + start
    b = lambda a: np.broadcast_to(a[:, None], (len(t), 4, 3))  # noqa: E731
    chunk = fleet.run(ref, b(vel), b(acc))
    return np.sqrt(np.mean(tracking_error(chunk.state[:, :, :3], ref)[2000:] ** 2, axis=0))


def test_rbf_observer_halves_tracking_error_in_wind(mixed):
    """Same seeded wind (mean push, sinusoidal gust, turbulence; forces and torques).

    Measured RMS error 11-14 mm with the observers, 173-250 mm without (ratio 15-18); the
    bar is a ratio of 2, the halving the test is named for.
    """
    on = _gusty_figure_eight_errors(mixed, observers=True)
    off = _gusty_figure_eight_errors(mixed, observers=False)
    assert np.all(off / on >= 2.0), (on, off)
    assert on.max() < 0.1


def test_paper_formation_keeps_its_shape_on_a_200m_line(paper_formation, types):
    """A B A B at the paper's offsets, 200 m at 8 m/s, in gusty wind (seed 11).

    Bar: every pairwise distance within 0.5 m of nominal for at least 95 % of steps.
    """
    formation_types = paper_formation.vehicle_types(types)
    leader = line([0, 0, 0], [200, 0, 0], speed=8.0)
    flight = fly_formation(paper_formation, formation_types, leader, leader.duration + 2.0, GUSTY)
    summary = formation_summary(flight.position, flight.offsets)
    assert flight.position[-1, :, 0].min() > 197.0  # the formation did fly the line
    assert summary["all_pairs_within_tolerance"] >= 0.95
    assert summary["max_pair_error_m"] < 1.0


@pytest.mark.parametrize("noise", [0.0, 0.02])
def test_sensor_noise_is_tolerated(mixed, noise):
    """2 cm position noise (plus velocity/attitude noise) moves the hover by a few cm at most."""
    d = Disturbances.model_validate({"seed": 3, "sensor_noise": {
        "position": noise, "velocity": noise, "attitude": noise / 10, "rate": noise}})
    start = np.arange(4)[:, None] * np.array([3.0, 0, 0])
    fleet = Fleet(mixed, Fleet.hovering_at(start), d)
    dev = np.abs(fleet.run(hold(start, 5000)).state[:, :, :3] - start).max()
    assert (dev > 1e-4) == (noise > 0)
    assert dev < 0.05


def test_the_heavy_type_keeps_its_height_when_its_attitude_control_saturates(types):
    """A track whose acceleration turns by 80 degrees every 100 ms (the feed-forward a receding plan can give): the
    heavy type's attitude needs more torque than its rotors have. Clipping each rotor on its own would run two full
    and two idle and climb metres off the track; keeping the collective first: 0.09 m of height error, 0.52 m in
    all (the light type 0.31 m)."""
    steps = 3000
    acceleration = np.where(((np.arange(steps) // 100) % 2 == 0)[:, None], [-3.4, -0.6, -0.5], [-0.7, -2.95, -1.75])
    velocity = np.array([8.0, 4.0, 3.0]) + np.cumsum(acceleration, axis=0) * DT
    track = np.array([0.0, 0.0, 20.0]) + np.cumsum(velocity, axis=0) * DT
    pair = [types["quad_a"], types["quad_b"]]
    fleet = Fleet(pair, Fleet.hovering_at(np.tile([0.0, 0.0, 20.0], (2, 1))))
    fleet.state[:, 3:6] = velocity[0]
    both = lambda a: np.repeat(a[:, None], 2, axis=1)  # noqa: E731
    chunk = fleet.run(both(track), both(velocity), both(acceleration))
    error = np.linalg.norm(chunk.state[500:, :, :3] - track[500:, None], axis=-1)  # after the start's transient
    height = np.abs(chunk.state[500:, :, 2] - track[500:, None, 2])
    print("largest error", error.max(axis=0), "height", height.max(axis=0))
    assert height.max() < 0.25  # measured 0.09 both
    assert error.max() < 1.0  # measured 0.52 (heavy), 0.31 (light)
