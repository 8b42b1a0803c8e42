"""Flying PX4 as it is: the setpoints shaped for PX4's controller, the plan kept inside the flight envelope,
and PX4's own limits checked before a flight (the measurements behind each: bench/px4_response.py)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.core import clock, px4, wire
from gcs.core.frames import VehicleFrame
from gcs.core.scenario import ApfSettings, load_scenario, parse_scenario
from gcs.core.setpoints import FormationErrors, Shaping
from gcs.core.settings import find_scenario
from gcs.core.vehicle_types import load_vehicle_types
from gcs.link.station import GroundStation
from gcs.planning.apf import THRUST_SHARE, Envelope, leader_paths
from gcs.planning.gridmap import build_map
from gcs.station.manager import MissionConflictError
from gcs.vehicle.dynamics import DT
from testbed.virtual import VirtualRig
from tests.test_planning_pieces import _small


class ScriptedVehicle:
    """One vehicle on a memory hub: sends what the test gives it, keeps the setpoints the station sends."""

    def __init__(self, hub_name: str, sysid: int = 1):
        self.hub = wire.hub(hub_name)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.address = self.hub.attach_vehicle(self._receive)
        self.setpoints: list = []

    def _receive(self, data: bytes, _sender) -> None:
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                self.setpoints.append(m)

    def send(self, msg) -> None:
        self.hub.to_station(msg.pack(self.mav), self.address)

    def tell(self, mode: tuple[int, int], position_ned, velocity_ned) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 29,
                                                    px4.encode_mode(mode), mavlink.MAV_STATE_ACTIVE, 3))
        self.send(mavlink.MAVLink_local_position_ned_message(int(clock.now() * 1e3), *position_ned, *velocity_ned))
        self.send(mavlink.MAVLink_attitude_message(int(clock.now() * 1e3), 0, 0, 0, 0, 0, 0))


def stream_for(shaping: Shaping, mode, behind: float, hand_over_at: float | None = None) -> list:
    """Setpoints sent for 1 s from a cubic plan (x = t^3 / 3 east) to a vehicle ``behind`` m west of it; the
    stream hands over ``hand_over_at`` s in."""
    frame = VehicleFrame(np.zeros(3))

    def plan(t):
        return np.array([t**3 / 3, 0.0, 5.0]), np.array([t * t, 0.0, 0.0]), np.array([2 * t, 0.0, 0.0])

    async def main():
        vehicle = ScriptedVehicle("shaping")
        station = await GroundStation(["memory:shaping"]).start()
        try:
            while 1 not in station.vehicles:
                vehicle.tell(mode, [0, 0, -5], [0, 0, 0])
                await asyncio.sleep(0.1)
            v = station.vehicles[1]
            streamer = v.stream(frame, plan, 50.0, 0.0, True, shaping).start()
            begin = clock.now()
            while clock.now() < begin + 1.0:
                if hand_over_at is not None and not streamer.handing_over and clock.now() >= begin + hand_over_at:
                    streamer.hand_over()
                p, vel, _ = plan(clock.now())
                vehicle.tell(mode, frame.to_local(p - [behind, 0, 0]), [vel[1], vel[0], 0])
                await asyncio.sleep(0.02)
            await streamer.stop()
            return vehicle.setpoints
        finally:
            await station.stop()

    return clock.run_virtual(main, start=2.0)


def test_drag_and_window_make_the_acceleration_px4_is_sent():
    """PX4 gets the plan's mean acceleration over the window plus the airframe's drag per m/s of the plan:
    the cubic plan's mean acceleration over any window is its acceleration at the centre, 2 t, exactly."""
    sent = stream_for(Shaping(window=0.2, drag=(1.0, 1.0, 1.0)), px4.HOLD, 0.0)
    assert len(sent) >= 45  # 50 Hz for 1 s
    for m in sent:
        t = m.time_boot_ms / 1e3 + 0.01  # each setpoint is the plan half a period ahead
        assert m.afy == pytest.approx(2 * t + t * t, abs=0.05)  # east is NED y; 0.05: the 1 ms sampling
        assert m.vy == pytest.approx(t * t, abs=0.05)
    as_planned = stream_for(Shaping(), px4.HOLD, 0.0)
    assert all(m.afy == pytest.approx(2 * (m.time_boot_ms / 1e3 + 0.01), abs=0.05) for m in as_planned)


def test_the_station_loop_acts_in_offboard_only():
    """1 m behind the plan in OFFBOARD: 0.7 m/s more velocity at once, growing by 0.3 m/s each second;
    in Hold the plan's velocity goes out untouched (nothing winds up while PX4 flies something else)."""
    shaping = Shaping(position_gain=0.7, integral_gain=0.3)
    held = stream_for(shaping, px4.HOLD, 1.0)
    assert all(m.vy == pytest.approx((m.time_boot_ms / 1e3 + 0.01) ** 2, abs=0.05) for m in held)
    flying = stream_for(shaping, px4.OFFBOARD_MODE, 1.0)
    extra = np.array([m.vy - (m.time_boot_ms / 1e3 + 0.01) ** 2 for m in flying])
    # the first setpoint may precede the first OFFBOARD telemetry; after it, P + I: 0.7 + 0.3 t
    assert extra[5:].min() > 0.65 and extra[5:].max() < 0.7 + 0.3 * 1.05 + 0.1
    assert extra[-1] - extra[5] == pytest.approx(0.3 * (len(extra) - 6) / 50, abs=0.05)


def test_a_vehicle_corrects_the_part_of_its_distance_the_formation_does_not_share():
    """Two vehicles 1 m and 0.2 m behind their plans (east) and one 0.3 m north of its: the formation's mean is
    (0.4, -0.1, 0) m, each vehicle's own part its distance less that; a vehicle out of OFFBOARD is left out."""
    formation = FormationErrors()
    parts = [formation.own_part(sysid, np.array(e)) for sysid, e in ((1, [1.0, 0, 0]), (2, [0.2, 0, 0]))]
    assert parts[1] == pytest.approx([-0.4, 0, 0])  # the mean of both so far: 0.6 m east
    third = formation.own_part(3, np.array([0.0, -0.3, 0]))
    assert third == pytest.approx([-0.4, -0.2, 0])
    assert formation.own_part(1, np.array([1.0, 0, 0])) == pytest.approx([0.6, 0.1, 0])
    formation.forget(3)
    assert formation.own_part(1, np.array([1.0, 0, 0])) == pytest.approx([0.4, 0, 0])


def test_the_stream_hands_over_the_vehicles_own_state():
    """After hand_over (before the station asks PX4 for Hold or Land, whose trajectories start from the last
    setpoint) every setpoint is where the vehicle is and how fast it goes, acceleration ignored: no feed-forward
    and no correction, 1 m behind the plan."""
    sent = stream_for(Shaping(window=0.2, drag=(1.0, 1.0, 1.0), position_gain=0.7, integral_gain=0.3),
                      px4.OFFBOARD_MODE, 1.0, hand_over_at=0.5)
    handed = [(m.type_mask & px4.ACCELERATION_IGNORE) == px4.ACCELERATION_IGNORE for m in sent]
    assert handed == sorted(handed) and handed.count(False) >= 20 and handed.count(True) >= 20  # 0.5 s each at 50 Hz
    before, after = sent[:handed.count(False)], sent[handed.count(False):]
    assert all(m.afy > 0 for m in before)  # the plan's acceleration (2 t) and drag
    for m in after:
        t = m.time_boot_ms / 1e3
        # the vehicle told at 50 Hz, its position carried on at its velocity to the send: the 20 ms of the telling
        assert m.y == pytest.approx(t**3 / 3 - 1.0, abs=t * t * 0.02 + 0.01)
        assert m.vy == pytest.approx(t * t, abs=2 * t * 0.02 + 0.01)
        assert (m.x, m.vx, m.z, m.vz) == pytest.approx((0.0, 0.0, -5.0, 0.0), abs=1e-6)


def test_the_px4_type_shapes_and_the_paper_types_do_not():
    types = load_vehicle_types()
    assert Shaping.of(types["quad_a"]) == Shaping()
    px = Shaping.of(types["px4_sih_quadx"])
    assert px.drag == (1.0, 1.0, 1.0) and px.window == 0.2  # SIH_KDV / SIH_MASS


def test_the_leader_plans_inside_the_envelope_of_a_draggy_vehicle():
    """A PX4 SIH vehicle's 45 degrees give 9.8 m/s^2, of which its 1 /s drag takes 1 m/s^2 per m/s: the leader
    speeds up ever more gently, never asking for more than the share of thrust the envelope allows, cruises at
    the speed that leaves its turns, and climbs no faster than PX4's 3 m/s."""
    scenario = load_scenario(find_scenario("paper"))  # south of its cylinders: nothing repels
    gridmap = build_map(scenario)
    envelope = Envelope.of([load_vehicle_types()["px4_sih_quadx"]])
    assert envelope.thrust == pytest.approx(THRUST_SHARE * 9.8) and envelope.drag == 1.0 and envelope.climb == 3.0
    def fly(start, target, cycles):
        velocity, out = np.zeros(3), []
        for _ in range(cycles):
            paths = leader_paths(gridmap, start, target, [0.01], [20.0], ApfSettings(), 100, escape=False,
                                 velocity=velocity, max_acceleration=3.5, envelope=envelope)
            start, velocity = paths.position[0, -1], paths.velocity[0, -1]
            out.append(paths.velocity[0])
        return np.concatenate(out)

    target = np.array([195.0, -15.0, 20.0])
    v = fly(np.array([-15.0, -15.0, 2.0]), target, 150)  # 15 s east, climbing gently
    a = np.diff(v, axis=0) / DT
    need = np.linalg.norm(a[:, :2] + envelope.drag * v[:-1, :2], axis=1)  # drag at the speed it changes from
    assert need.max() <= envelope.thrust + 1e-6
    assert np.linalg.norm(v[-1]) == pytest.approx(envelope.cruise(3.5), rel=0.02)
    up = fly(np.array([-15.0, -15.0, 2.0]), np.array([-15.0, -15.0, 95.0]), 50)  # straight up
    assert up[:, 2].max() == pytest.approx(3.0, abs=1e-9)  # MPC_Z_VEL_MAX_UP
    plain = leader_paths(gridmap, [-15, -15, 2], target, [0.01], [20.0], ApfSettings(), 100, escape=False,
                         max_acceleration=3.5, envelope=Envelope.of([load_vehicle_types()["quad_a"]]))
    free = leader_paths(gridmap, [-15, -15, 2], target, [0.01], [20.0], ApfSettings(), 100, escape=False,
                        max_acceleration=3.5)
    np.testing.assert_array_equal(plain.position, free.position)  # the paper's types: the envelope never binds


def _small_px4():
    doc = _small(planner={"method": "mass-point"})
    for v in doc["formation"]["vehicles"]:
        v["type"] = "px4_sih_quadx"
    doc["formation"]["vehicles"][1]["offset"] = [0, -2, 0]  # 3 m apart: PX4-like vehicles wander more
    return parse_scenario(doc)


def test_a_vehicle_whose_px4_limits_are_tighter_than_its_type_is_refused(tmp_path):
    """The station reads MPC_* from each PX4 vehicle: one that tilts at most 35 degrees cannot fly a plan made
    for PX4's stock 45; the reason says which limit and both ways out."""
    small = _small_px4()

    async def main():
        vehicles = [{"sysid": k + 1, "type": "px4_sih_quadx", "spawn": [float(p[0]), float(p[1]), 0.0]}
                    for k, p in enumerate(small.starts())]
        async with VirtualRig(small, tmp_path, fleet={"vehicles": vehicles, "params": {"MPC_TILTMAX_AIR": 35.0}}) as r:
            await r.introduced()
            while any("MPC_TILTMAX_AIR" not in v.state.params for v in r.station.vehicles.values()):
                await asyncio.sleep(0.1)
            mission = await r.manager.upload(small.model_dump(mode="json"))
            with pytest.raises(MissionConflictError) as refused:
                await r.manager.start(mission)
            return str(refused.value)

    why = clock.run_virtual(main)
    assert ("vehicle 1 tilts at most 35 deg (MPC_TILTMAX_AIR), but this mission plans its px4_sih_quadx for 45 deg: "
            "lower the type's position.max_tilt_deg or raise MPC_TILTMAX_AIR") in why
    assert "vehicle 2 tilts at most 35 deg" in why


def test_a_vehicle_flying_other_gains_than_its_learned_response_is_refused_before_it_takes_off(tmp_path):
    """px4_sih_heavy's shipped response was learned with PX4's stock position gains (from its calibration's log); a
    vehicle whose MPC_XY_P is 1.2 flies another response: the preflight reads the gains and says which differ."""
    doc = _small(planner={"method": "proposed", "predictor": "response"})
    for v in doc["formation"]["vehicles"]:
        v["type"] = "px4_sih_heavy"
    doc["formation"]["vehicles"][1]["offset"] = [0, -2, 0]
    small = parse_scenario(doc)

    async def fly(params: dict):
        vehicles = [{"sysid": k + 1, "type": "px4_sih_heavy", "spawn": [float(p[0]), float(p[1]), 0.0]}
                    for k, p in enumerate(small.starts())]
        async with VirtualRig(small, tmp_path / str(len(params)), fleet={"vehicles": vehicles, "params": params}) as r:
            await r.introduced()
            mission = await r.manager.upload(small.model_dump(mode="json"))
            await r.manager.start(mission)
            executor = r.manager.live[mission]
            while executor.state.value in ("queued", "preflight"):
                await asyncio.sleep(0.05)
            state, reason = executor.state.value, executor.reason
            if state != "failed":
                await r.manager.abort(mission)
            return state, reason

    state, why = clock.run_virtual(lambda: fly({"MPC_XY_P": 1.2}))
    assert state == "failed"
    assert ("vehicle 1 flies MPC_XY_P 1.2 (learned with 0.95): the px4_sih_heavy response model was learned from logs "
            "flown with other position-controller gains; learn it again from logs flown with these (gcs learn)") in why
    assert "vehicle 2 flies MPC_XY_P 1.2" in why and "MPC_Z_P" not in why
    state, why = clock.run_virtual(lambda: fly({}))  # the stock gains: past the preflight
    assert state not in ("failed", "queued", "preflight"), why


@pytest.mark.slow
def test_px4_like_vehicles_fly_a_mission_on_virtual_time(tmp_path):
    """The whole station against sim_bridge's PX4-like response (PX4's gains, drag, tilt limit): the shaping
    keeps the vehicles on the plan. Measured: 0.40 m here (PX4 SIH itself flew the paper mission at 0.48-0.56 m);
    the bound is the 0.5 m PX4 must meet: without the drag feed-forward the emulator lags by more than 1 m."""
    small = _small_px4()

    async def main():
        async with VirtualRig(small, tmp_path, charge=lambda _: 0.01) as r:
            ex = await r.fly()
            return ex

    ex = clock.run_virtual(main)
    assert ex.state.value == "completed", ex.reason
    assert ex.result["reached_target"] and not ex.result["collision"]
    assert ex.result["tracking_error_m"] < 0.5
    assert ex.result["formation_stability"] > 0.95
