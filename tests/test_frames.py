"""gcs.core.frames: the conventions with numbers, every pair round-tripped over batches (hypothesis), and the
attitude conversions checked against rotation matrices built independently here."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gcs.core import frames
from gcs.core.scenario import GeodeticOrigin

PROPERTY = settings(derandomize=True, max_examples=150, deadline=None)  # seeded: the same examples every run
BATCH = st.tuples(st.integers(1, 3), st.integers(1, 4))  # two leading batch axes of any small size


def batch_of(shape, low, high):
    """(batch..., *shape) arrays of finite floats in [low, high]."""
    return BATCH.flatmap(lambda b: hnp.arrays(np.float64, (*b, *shape), elements=st.floats(low, high)))


def angles(low=-10.0, high=10.0):
    return batch_of((3,), low, high)


def rotation(roll, pitch, yaw) -> np.ndarray:
    """(..., 3, 3) ZYX rotation body -> world, R = Rz(yaw) Ry(pitch) Rx(roll), written out here on its own."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
                     np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
                     np.stack([-sp, cp * sr, cp * cr], -1)], -2)


ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def angle_gap(a, b) -> np.ndarray:
    return np.abs(frames.wrap_pi(np.asarray(a) - np.asarray(b)))


# ---------------------------------------------------------------------------------------------- conventions
def test_conventions_with_numbers():
    assert np.array_equal(frames.vector_enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])  # (n, e, d) = (y, x, -z)
    assert np.array_equal(frames.vector_ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    # a vehicle whose local origin is at world (10, 20, 5): the world point (11, 22, 2) is 2 m north, 1 m east and
    # 3 m below it
    frame = frames.VehicleFrame(np.array([10.0, 20.0, 5.0]))
    assert np.array_equal(frame.to_local([11.0, 22.0, 2.0]), [2.0, 1.0, 3.0])
    assert frames.yaw_enu_to_ned(0.0) == math.pi / 2  # facing east
    assert frames.yaw_enu_to_ned(math.pi / 2) == 0.0  # facing north
    assert np.isclose(frames.yaw_enu_to_ned(math.pi), -math.pi / 2)  # facing west
    assert frames.yaw_enu_to_ned(-math.pi / 2) == math.pi  # facing south: wrapped to (-pi, pi], not 3 pi / 2
    assert frames.wrap_pi(-math.pi) == math.pi  # (-pi, pi]
    q = frames.euler_to_quaternion(0.0, 0.0, math.pi / 2)
    assert np.allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-15)  # float rounding


def test_body_rates_of_euler_rates_with_numbers():
    # level: the body rates are the Euler rates, with FLU -> FRD flipping q and r
    assert np.allclose(frames.euler_rates_to_body_rates(0.0, 0.0, 0.1, 0.2, 0.3), (0.1, -0.2, -0.3), atol=1e-15)
    # pitched 90 deg about y (FLU), a yaw rate is all roll rate
    p, q, r = frames.euler_rates_to_body_rates(0.0, math.pi / 2, 0.0, 0.0, 1.0)
    assert np.allclose((p, q, r), (-1.0, 0.0, 0.0), atol=1e-15)


def test_geodetic_scale_with_numbers():
    lat0, lon0, alt0 = 47.397742, 8.545594, 488.0
    pts = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 5.0], [0.0, 100.0, 0.0], [-1234.5, 987.6, -3.0]])
    lat, lon, alt = frames.enu_to_geodetic(pts, lat0, lon0, alt0)
    # 100 m north is 100 / (R pi / 180) degrees of latitude; rtol: a great circle's arc is exact to rounding
    assert np.isclose(lat[2] - lat0, 100.0 / (frames.EARTH_RADIUS * math.pi / 180), rtol=1e-9)
    assert lon[2] == lon0 and alt[1] == alt0 + 5.0
    assert lat[0] == lat0 and lon[0] == lon0  # the origin is the origin


# ---------------------------------------------------------------------------------------------- round trips
@PROPERTY
@given(points=batch_of((3,), -1e4, 1e4), origin=hnp.arrays(np.float64, 3, elements=st.floats(-1e4, 1e4)))
def test_point_round_trip_through_a_vehicle_frame(points, origin):
    frame = frames.VehicleFrame(origin)
    local = frame.to_local(points)
    assert local.shape == points.shape
    # 1e-8 m: sums of values up to 1e4 m carry about 2e-12 m of rounding each
    assert np.allclose(frame.to_world(local), points, rtol=0, atol=1e-8)
    assert np.allclose(frame.to_local(frame.to_world(points)), points, rtol=0, atol=1e-8)
    assert np.allclose(np.linalg.norm(local, axis=-1), np.linalg.norm(points - origin, axis=-1), rtol=0, atol=1e-8)


@PROPERTY
@given(points=batch_of((3,), -1e4, 1e4))
def test_a_batch_of_frames_maps_a_batch_of_points_row_by_row(points):
    origins = points[..., ::-1] * 0.5
    local = frames.VehicleFrame(origins).to_local(points)
    for idx in np.ndindex(points.shape[:-1]):
        assert np.array_equal(local[idx], frames.VehicleFrame(origins[idx]).to_local(points[idx]))


@PROPERTY
@given(v=batch_of((3,), -1e3, 1e3))
def test_vector_round_trip(v):
    ned = frames.vector_enu_to_ned(v)
    assert np.array_equal(frames.vector_ned_to_enu(ned), v)  # a permutation and a sign: exact
    assert np.array_equal(ned, v @ ENU_TO_NED.T)


@PROPERTY
@given(yaw=batch_of((), -1e3, 1e3))
def test_yaw_round_trip_is_wrapped(yaw):
    ned = frames.yaw_enu_to_ned(yaw)
    back = frames.yaw_ned_to_enu(ned)
    for a in (ned, back):
        assert np.all((a > -math.pi) & (a <= math.pi))
    assert np.all(angle_gap(back, yaw) < 1e-9)  # rounding of a 1e3 rad angle is about 1e-13 rad


@PROPERTY
@given(rpy=angles(-math.pi, math.pi))
def test_euler_round_trip_and_the_same_rotation(rpy):
    roll, pitch, yaw = np.moveaxis(rpy, -1, 0)
    pitch = pitch / 2  # (-pi/2, pi/2]: the range in which ZYX angles are unique
    ned = frames.euler_enu_to_ned(roll, pitch, yaw)
    back = frames.euler_ned_to_enu(*ned)
    assert np.all(angle_gap(back[0], roll) < 1e-12) and np.all(np.abs(back[1] - pitch) < 1e-12)
    assert np.all(angle_gap(back[2], yaw) < 1e-12)  # 1e-12 rad: one subtraction from pi/2 and a wrap
    # the FRD body in NED is the FLU body in ENU seen through both axis changes: R_ned = T R_enu F
    expected = ENU_TO_NED @ rotation(roll, pitch, yaw) @ FLU_TO_FRD
    assert np.allclose(rotation(*ned), expected, rtol=0, atol=1e-12)


@PROPERTY
@given(unit=batch_of((6,), -1.0, 1.0))
def test_body_rates_round_trip_and_the_rotation_derivative(unit):
    rpy, rates = unit[..., :3] * math.pi, unit[..., 3:] * 20.0  # angles within +-pi, rates within +-20 rad/s
    roll, pitch, yaw = np.moveaxis(rpy, -1, 0)
    pitch = pitch * 0.45  # within +-81 deg: Euler-angle rates are singular at +-90
    droll, dpitch, dyaw = np.moveaxis(rates, -1, 0)
    pqr = frames.euler_rates_to_body_rates(roll, pitch, droll, dpitch, dyaw)
    back = frames.body_rates_to_euler_rates(roll, pitch, *pqr)
    # 1e-9 rad/s: at 81 deg, 1 / cos(pitch) amplifies the rounding of rates up to 20 rad/s about 6 times
    assert np.allclose(np.stack(back, -1), rates, rtol=0, atol=1e-9)
    # the body rates are R^T dR/dt (FLU), flipped to FRD: the derivative by central differences, h = 1e-6 s
    h = 1e-6
    r_dot = (rotation(roll + h * droll, pitch + h * dpitch, yaw + h * dyaw)
             - rotation(roll - h * droll, pitch - h * dpitch, yaw - h * dyaw)) / (2 * h)
    omega = np.swapaxes(rotation(roll, pitch, yaw), -1, -2) @ r_dot
    flu = np.stack([omega[..., 2, 1], omega[..., 0, 2], omega[..., 1, 0]], -1)
    # 1e-5 rad/s: the central difference's error is h^2 |rate|^3 / 6 plus 1e-16 / h of rounding per entry
    assert np.allclose(np.stack(pqr, -1), flu @ FLU_TO_FRD, rtol=0, atol=1e-5)


@PROPERTY
@given(rpy=angles(-math.pi, math.pi))
def test_quaternion_round_trip_from_euler(rpy):
    roll, pitch, yaw = np.moveaxis(rpy, -1, 0)
    pitch = pitch * 0.45  # away from +-90 deg, where roll and yaw are not unique
    q = frames.euler_to_quaternion(roll, pitch, yaw)
    assert q.shape == rpy.shape[:-1] + (4,)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0, rtol=0, atol=1e-12)
    back = frames.quaternion_to_euler(q)
    # 1e-9 rad: arcsin near 81 deg amplifies rounding by 1 / cos(pitch), about 6
    assert np.all(angle_gap(back[0], roll) < 1e-9) and np.all(np.abs(back[1] - pitch) < 1e-9)
    assert np.all(angle_gap(back[2], yaw) < 1e-9)


@PROPERTY
@given(q=batch_of((4,), -1.0, 1.0))
def test_quaternion_round_trip_to_euler(q):
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(norm > 0.1, q, [1.0, 0.0, 0.0, 0.0]) / np.where(norm > 0.1, norm, 1.0)
    w, x, y, z = np.moveaxis(q, -1, 0)
    steep = np.abs(2 * (w * y - z * x)) > 0.99  # pitch beyond +-82 deg: roll and yaw are not unique there
    q = np.where(steep[..., None], [1.0, 0.0, 0.0, 0.0], q)
    back = frames.euler_to_quaternion(*frames.quaternion_to_euler(q))
    sign = np.where(np.sum(back * q, axis=-1, keepdims=True) < 0, -1.0, 1.0)  # q and -q are the same rotation
    assert np.allclose(back * sign, q, rtol=0, atol=1e-9)  # 1e-9: arcsin's amplified rounding, as above


@PROPERTY
@given(enu=batch_of((3,), -2e4, 2e4), lat0=st.floats(-80.0, 80.0), lon0=st.floats(-180.0, 180.0),
       alt0=st.floats(-100.0, 5000.0))
def test_geodetic_round_trip(enu, lat0, lon0, alt0):
    lat, lon, alt = frames.enu_to_geodetic(enu, lat0, lon0, alt0)
    assert lat.shape == enu.shape[:-1]
    back = frames.geodetic_to_enu(lat, lon, alt, lat0, lon0, alt0)
    # 1e-6 m within 20 km: the projection is inverted exactly; what is left is rounding of degrees (1e-14 deg is
    # 1e-9 m) and of the altitude's sum (5e3 m carries 1e-12 m)
    assert np.allclose(back, enu, rtol=0, atol=1e-6)
    # the projection keeps distances from the origin along the ground (azimuthal equidistant)
    assert np.allclose(np.linalg.norm(back[..., :2], axis=-1), np.linalg.norm(enu[..., :2], axis=-1), rtol=0,
                       atol=1e-6)


@PROPERTY
@given(enu=batch_of((3,), -2e4, 2e4))
def test_vehicle_frame_from_its_geodetic_origin(enu):
    class Origin:
        latitude, longitude, altitude = 47.397742, 8.545594, 488.0

    lat, lon, alt = frames.enu_to_geodetic(enu, Origin.latitude, Origin.longitude, Origin.altitude)
    frame = frames.VehicleFrame.from_geodetic(lat, lon, alt, Origin)
    assert np.allclose(frame.origin_enu, enu, rtol=0, atol=1e-6)  # as test_geodetic_round_trip


@PROPERTY
@given(up=st.floats(-1.5, 1.5), east=st.floats(-300, 300), north=st.floats(-300, 300),
       ned=hnp.arrays(np.float64, 3, elements=st.floats(-50, 50)))
def test_a_vehicle_frame_keeps_px4s_altitude(up, east, north, ned):
    """Whatever the local origin's offset (PX4's comes from GPS, up to ~0.7 m off the ground), a local point's world
    z is the altitude PX4 gives it (origin altitude less local z) less the mission origin's: so the AMSL height a
    NAV_TAKEOFF asks for is the world height the station reads once PX4 is there."""
    origin = GeodeticOrigin(latitude=47.397742, longitude=8.545594, altitude=488.0)
    lat, lon, alt = frames.enu_to_geodetic([east, north, up], origin.latitude, origin.longitude, origin.altitude)
    frame = frames.VehicleFrame.from_geodetic(lat, lon, alt, origin)
    world = frame.to_world(ned)
    assert math.isclose(world[2], alt - ned[2] - origin.altitude, abs_tol=1e-9)
    assert np.allclose(world[:2], [east + ned[1], north + ned[0]], atol=1e-6)  # 300 m out: 1 um of projection
    assert np.allclose(frame.to_local(world), ned, atol=1e-9)


def test_a_vehicle_states_world_row_is_the_frames_conversions_of_its_reports():
    """VehicleState.world_state computes in plain floats for speed: it must equal gcs.core.frames' conversions
    (seeded random reports, angles over every quadrant, to float64 round-off)."""
    from gcs.core.frames import VehicleFrame, body_rates_to_euler_rates, euler_ned_to_enu, vector_ned_to_enu
    from gcs.link.state import VehicleState

    rng = np.random.default_rng(3)
    for _ in range(200):
        s = VehicleState(1)
        s.position_ned, s.velocity_ned = rng.normal(0, 50, 3), rng.normal(0, 5, 3)
        s.position_at = 10.0
        s.attitude = (*rng.uniform(-1.2, 1.2, 2), rng.uniform(-7, 7), *rng.normal(0, 1, 3))
        frame = VehicleFrame(rng.normal(0, 100, 3))
        now = 10.0 + rng.uniform(-0.1, 0.3)  # a report from the future is not carried back
        roll, pitch, yaw, p, q, r = s.attitude
        euler = euler_ned_to_enu(roll, pitch, yaw)
        expected = np.concatenate([frame.to_world(s.position_ned + s.velocity_ned * max(0.0, now - 10.0)),
                                   vector_ned_to_enu(s.velocity_ned), euler,
                                   body_rates_to_euler_rates(euler[0], euler[1], p, q, r)])
        np.testing.assert_allclose(s.world_state(frame, now), expected, rtol=1e-12, atol=1e-9)
