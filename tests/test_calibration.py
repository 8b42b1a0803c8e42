"""Calibration flights: the excitation's bounds, its flight through the whole station, `gcs calibrate`'s refusals."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from gcs.calibration.excitation import ExcitationError, Limits, Settings, draw
from gcs.calibration.flight import ExcitationPlanner, calibration_scenario, free_box, paper_layout
from gcs.cli import main
from gcs.core import clock
from gcs.core.scenario import GeodeticOrigin
from gcs.core.vehicle_types import load_vehicle_type
from gcs.logs import read_log
from gcs.mission.snapshot import State
from gcs.prediction.predictors import load_predictor
from gcs.prediction.response import Windows, fit, split
from testbed.virtual import VirtualRig

LIMITS = Limits(speed=8.0, climb=2.4, descent=1.2, acceleration=4.0)
BOXES = {"flat": ([-40.0, -25.0, 2.0], [40.0, 25.0, 14.0]), "tall": ([-6.0, -6.0, 2.0], [6.0, 6.0, 30.0])}


@pytest.mark.parametrize("box", BOXES)
@pytest.mark.parametrize("seed", range(6))
def test_an_excitation_stays_in_its_box_within_its_limits_and_asks_for_everything(box, seed):
    low, high = (np.array(c) for c in BOXES[box])
    rng = np.random.default_rng(seed)
    start, end = rng.uniform(low, high), rng.uniform(low, high)
    e = draw(start, end, low, high, LIMITS, Settings(duration=120.0, seed=seed), keep_off=1.0)
    p, v, a = e.position, e.velocity, e.acceleration
    assert np.all(p >= low - 1e-9) and np.all(p <= high + 1e-9)  # a convex combination of points in the box
    horizontal = np.linalg.norm(v[:, :2], axis=1)
    assert horizontal.max() <= LIMITS.speed + 1e-6
    assert v[:, 2].max() <= LIMITS.climb + 1e-6 and v[:, 2].min() >= -LIMITS.descent - 1e-6
    # half the budget on the legs, the smoothed corners' change of velocity at most the other half; 2 %: the
    # finite differences of a 1 ms path at the ends of a moving average (measured: 1.000 of the budget at most)
    assert np.linalg.norm(a, axis=1).max() <= 1.02 * LIMITS.acceleration
    assert np.allclose(p[0], start) and np.allclose(p[-1], end) and horizontal[[0, -1]].max() < 1e-6
    # the reference's steps at stops: out and back, at most 2 m and 1 m up or down, held with no feed-forward
    jumps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    stepped = np.flatnonzero(jumps > 0.1)  # a smooth path at 8 m/s moves 8 mm a ms
    assert len(stepped) >= 2 and len(stepped) % 2 == 0 and jumps[stepped].max() <= np.hypot(2.0, 1.0) + 1e-9
    assert np.all(v[stepped + 1] == 0) and np.all(a[stepped + 1] == 0)
    assert 0.8 * 120.0 <= e.duration <= 2 * 120.0  # the legs' time is estimated as they are drawn
    # what the planner asks: fast legs (where the box has room to reach them), stops, climbs, descents, turns at speed
    assert horizontal.max() >= (0.5 * LIMITS.speed if box == "flat" else 2.0)
    middle = slice(round(2 / 1e-3), -round(2 / 1e-3))
    assert np.count_nonzero(np.diff((np.linalg.norm(v[middle], axis=1) < 0.3).astype(int)) == 1) >= 2
    assert v[:, 2].max() >= 0.5 * LIMITS.climb and v[:, 2].min() <= -0.5 * LIMITS.descent
    heading = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    turning = np.abs(np.gradient(heading, 1e-3)) * horizontal  # centripetal acceleration, m/s^2
    if box == "flat":  # a 12 m box has no room to turn at speed
        assert turning[horizontal > 1.5].max() >= 0.5  # m/s^2 (a corner may take at most half the budget)


def test_an_excitation_refuses_what_it_cannot_fly():
    low, high = np.array([0.0, 0.0, 2.0]), np.array([20.0, 20.0, 10.0])
    with pytest.raises(ExcitationError, match=r"start \[0.0, 0.0, 0.0\] lies outside its box"):
        draw([0, 0, 0], [10, 10, 5], low, high, LIMITS)
    e = draw([1, 1, 1.5], [10, 10, 5], low, high, LIMITS, entry=1.0)  # half a metre under the box: flown into it first
    assert np.all(e.position[:, 2] >= 1.5) and np.all(e.position[round(10 / 1e-3):] >= low - 1e-9)
    with pytest.raises(ExcitationError, match="less than 2 x 2 m"):
        draw([0, 0, 3], [1, 1, 3], [0, 0, 2], [1, 1, 10], LIMITS)


SIM_BOX = (np.array([-20.0, -20.0, 2.0]), np.array([20.0, 20.0, 12.0]))


@pytest.mark.slow
def test_a_calibration_flies_its_box_on_sim_bridge_and_its_log_learns_the_vehicle(tmp_path, types):
    """Two px4_sih_quadx (sim_bridge flies PX4's position controller for them) over in-memory MAVLink on virtual
    time: preflight, take-off, the excitation, landing; then the response fitted to the .tlog's first 75 % of each
    vehicle's flying beats the point mass on the rest."""
    low, high = SIM_BOX
    scenario = calibration_scenario(paper_layout(["px4_sih_quadx"] * 2), GeodeticOrigin(), low, high, 3.0, 30.0)
    limits = Limits.of([types["px4_sih_quadx"]])
    settings = Settings(duration=30.0, seed=3)

    async def fly():
        async with VirtualRig(scenario, tmp_path, charge=None, plots=False,
                              planner=lambda sc, leader: ExcitationPlanner(sc, leader, low, high, limits, settings)) \
                as rig:
            executor = await rig.fly(land=True)
            return executor, rig.run_folder, {s: v.state.armed for s, v in rig.station.vehicles.items()}

    executor, folder, armed = clock.run_virtual(fly)
    assert executor.state == State.COMPLETED, executor.reason
    assert executor.result["reached_target"] and not any(armed.values())
    flown = executor.mission.state[:, :, :3]
    # every vehicle in the box; 0.3 m: the 1-2 m margin the plan keeps, less sim_bridge's tracking (0.03 m mean)
    assert np.all(flown >= low + 0.3) and np.all(flown <= high - 0.3)
    # tracking: PX4's loop lags its smooth references (no station loop in a calibration), and each of the reference's
    # steps (2.2 m, out and back) leaves the vehicle metres behind for about a second: 0.21 m over the flight measured;
    # 0.5 m is the PX4 fleet's tracking bar
    assert executor.result["mean_speed_mps"] >= 2.0 and executor.result["tracking_error_m"] <= 0.5

    segments = [s for streams in read_log(folder / "flight.tlog") for s in streams.segments(0.01)]
    assert sum(len(s.t) for s in segments) * 0.01 >= 2 * 30.0  # both vehicles' whole excitation, at least
    train, test = split(segments, 0.25)
    model = fit(train, "px4_sih_quadx", window=8.0)
    assert model.record["airframe"] == types["px4_sih_quadx"].autostart  # asked again once the .tlog recorded
    # so were PX4's position-controller gains (sim_bridge's stock values), which the fit then keeps
    assert model.record["gains_from_logs"] == pytest.approx(
        {"MPC_XY_P": 0.95, "MPC_XY_VEL_P_ACC": 1.8, "MPC_Z_P": 1.0, "MPC_Z_VEL_P_ACC": 4.0})
    assert (model.horizontal.k_p, model.horizontal.k_v, model.vertical.k_p, model.vertical.k_v) == pytest.approx(
        (0.95, 1.8, 1.0, 4.0))
    windows = Windows.cut(test, 100, 10)
    learned = windows.errors(model).mean()
    px4_type = types["px4_sih_quadx"]
    point_mass = windows.predictor_errors(load_predictor("mass_point", [px4_type]), px4_type, 0.01).mean()
    assert learned <= 0.5 * point_mass, (learned, point_mass)  # measured: 0.038 m against 0.349 m at 1 s


def test_gcs_calibrate_refuses_a_box_that_does_not_hold_the_take_off(capsys):
    code = main(["calibrate", "--types", "quad_a", "--box=-20,-20,5,20,20,12", "--link", "udpin:127.0.0.1:1"])
    assert code == 2
    assert ("the box [-20.0, -20.0, 5.0]..[20.0, 20.0, 12.0] does not hold the formation at its take-off points "
            "[[-2.0, 0.0, 3.0]] with [2.0, 2.0, 1.0] m to spare" in capsys.readouterr().err)
    code = main(["calibrate", "--types", "quad_a", "--box=-20,-20,5,20,20", "--link", "udpin:127.0.0.1:1"])
    assert code == 2 and "--box: expected 6 comma-separated numbers" in capsys.readouterr().err


def test_the_free_box_keeps_every_vehicle_a_margin_inside():
    offsets = paper_layout(["quad_a"] * 4).offsets
    low, high = free_box([-10, -10, 2], [10, 10, 12], offsets)
    assert low.tolist() == [-6.0, -6.0, 3.0] and high.tolist() == [6.0, 8.0, 11.0]


def test_a_scaled_clock_runs_its_timers_faster_than_the_wall():
    async def main_():
        started = clock.now()
        await asyncio.sleep(4.0)
        return clock.now() - started

    wall = time.monotonic()
    elapsed = clock.run_scaled(main_, 8.0)
    assert elapsed >= 4.0
    assert time.monotonic() - wall < 4.0  # 0.5 s at 8x: a stall of 3.5 s would be needed to fail it


@pytest.mark.px4
@pytest.mark.realtime
@pytest.mark.subprocess
def test_gcs_calibrate_flies_a_heavier_px4_airframe_faster_than_real_time_and_learns_it(tmp_path):
    """`gcs calibrate --px4` as a user runs it: a PX4 SIH vehicle made heavier and draggier by parameters, at PX4's
    speed factor 2 with the station on the same clock; the .tlog and PX4's ULog say what flew, and gcs learn finds
    the airframe's drag (SIH_KDV / SIH_MASS = 1.33 /s)."""
    from pyulog import ULog

    from tests.px4 import FIRST_INSTANCE, px4_root

    root, out = px4_root(), tmp_path / "cal"
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "gcs", "calibrate", "--px4", str(root), "--px4-first-instance",
                           str(FIRST_INSTANCE), "--types", "px4_sih_quadx", "--box=-15,-15,2,15,15,10",
                           "--duration", "30", "--speed", "2", "--out", str(out),
                           *[f"--px4-param={p}" for p in ("SIH_MASS=1.5", "SIH_T_MAX=7", "SIH_KDV=2")]],
                          capture_output=True, text=True, timeout=400)
    wall = time.monotonic() - started
    print(done.stdout[-2000:], done.stderr[-3000:])
    assert done.returncode == 0
    record = json.loads((out / "calibration.json").read_text())
    assert record["state"] == "completed" and record["result"]["reached_target"]
    streams, = read_log(record["tlog"])
    assert (streams.airframe, streams.sysid) == (10040, 1)
    segment, = streams.segments(0.01)
    assert segment.duration >= 30.0, segment.duration
    # the vehicle's own clock (the .tlog's LOCAL_POSITION_NED boot times) runs faster than the wall: PX4 keeps less
    # than the 2 asked for on a loaded machine, but more than 1; the whole command, start-up and landing included,
    # is the wall here
    flown = streams.position.t[-1] - streams.position.t[0]
    assert flown / wall > 1.0, (flown, wall)
    home = np.array([-2.0, 0.0])  # vehicle 1's home in the world: the tlog's positions are from its local origin
    horizontal = segment.position[:, :2] + home
    # in the box: 2 m planned margin, less PX4's overshoot (up to 0.5 m) and its frame's offset from its home (0.4 m)
    assert np.abs(horizontal).max() <= 15.0 - 0.5, np.abs(horizontal).max(axis=0)  # in it, 0.5 m to spare
    ulog, = record["ulogs"]
    assert ULog(ulog, ["vehicle_local_position"]).initial_parameters["SIH_MASS"] == pytest.approx(1.5)
    type_out, model_out = tmp_path / "heavy.yaml", tmp_path / "heavy_response.json"
    assert main(["learn", record["tlog"], "--type", "heavy", "--template", "px4_sih_quadx", "--window", "8",
                 "--network", "none", "--out", str(model_out), "--type-out", str(type_out)]) == 0
    learned = load_vehicle_type(type_out)
    # SIH_KDV / SIH_MASS times the template's 1 kg: 1.285 from a 96 s calibration; a 30 s one sees fewer fast legs
    # (1.19-1.30 in four runs), 20 % apart from the point mass's 1.0 of the template it started from
    assert learned.airframe.drag_translational[0] == pytest.approx(2.0 / 1.5 * 1.0, rel=0.15)
    assert learned.autostart == 10040
