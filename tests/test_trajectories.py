"""Leader references: analytic derivatives agree with the positions; limits are kept."""

import numpy as np
import pytest

from gcs.vehicle.trajectories import Circle, FigureEight, Waypoints, curve_size_for, line

DT = 1e-3


def _check_derivatives(traj, t):
    pos, vel, acc = traj.sample(t)
    # central differences at 1 ms have O(dt^2 * jerk) error, < 1e-4 for these smooth curves;
    # the rest-to-rest profiles have acceleration steps, so compare away from the switch points
    fd_vel = (pos[2:] - pos[:-2]) / (2 * DT)
    fd_acc = (vel[2:] - vel[:-2]) / (2 * DT)
    smooth = np.all(np.abs(acc[2:] - acc[:-2]) < 0.01, axis=1)
    assert smooth.mean() > 0.99
    np.testing.assert_allclose(fd_vel[smooth], vel[1:-1][smooth], atol=1e-4)
    np.testing.assert_allclose(fd_acc[smooth], acc[1:-1][smooth], atol=1e-4)
    return pos, vel, acc


@pytest.mark.parametrize("cls", [Circle, FigureEight])
def test_curves_reach_their_speed_within_the_acceleration_budget(cls):
    speed = 10.0
    traj = cls(start=np.array([1.0, 2.0, 3.0]), speed=speed, size=curve_size_for(speed))
    pos, vel, acc = _check_derivatives(traj, np.arange(0, 40, DT))
    np.testing.assert_allclose(pos[0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(vel[0], 0.0)
    assert np.linalg.norm(vel, axis=1).max() == pytest.approx(speed, rel=1e-3)
    assert np.abs(acc).max() <= 4.0 + 1e-9  # curve_size_for sizes for a 4 m/s^2 per-axis peak


def test_waypoints_rest_at_each_corner_and_end():
    pts = np.array([[0, 0, 0], [30, 0, 0], [30, 30, 10], [31, 30, 10]], float)
    traj = Waypoints(pts, speed=8.0, acceleration=2.0)
    t = np.arange(0, traj.duration + 2, DT)
    pos, vel, acc = _check_derivatives(traj, t)
    np.testing.assert_allclose(pos[-1], pts[-1], atol=1e-9)
    assert np.linalg.norm(vel, axis=1).max() <= 8.0 + 1e-9
    assert np.linalg.norm(acc, axis=1).max() <= 2.0 + 1e-9
    for corner in traj._starts[1:-1]:  # the leader stops at every waypoint
        _, v, _ = traj.sample(np.array([corner]))
        assert np.linalg.norm(v) < 1e-9


def test_line_duration_matches_the_trapezoid():
    traj = line([0, 0, 0], [200, 0, 0], speed=8.0, acceleration=2.0)
    # 4 s ramp up (16 m), 168 m cruise (21 s), 4 s ramp down
    assert traj.duration == pytest.approx(29.0)


def test_bad_waypoints_are_rejected():
    with pytest.raises(ValueError, match="coincide at index 1"):
        Waypoints(np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0]], float))
    with pytest.raises(ValueError, match="at least two"):
        Waypoints(np.array([[0, 0, 0]], float))
