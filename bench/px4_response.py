"""How a real PX4 vehicle follows offboard setpoints, per way of shaping them (needs PX4_SITL_DIR).

One PX4 SIH quadrotor climbs in OFFBOARD, then flies the same path once per way of sending
it, forth and back (climbing again on the way back): the paper scenario's leader path as the planner plans it offline
(``--path plan``), or a straight line at ``--speed`` with ``--accel`` ramps (``--path line``).
The ways: the plan as it is (position, velocity, acceleration), and with the station's PX4
shaping (gcs/link/streamer.py) switched on piece by piece: drag added to the acceleration,
the acceleration averaged over a window, each setpoint led by a time. Printed per way: the
distance from the planned point while moving (mean, p95), the overshoot past the end and
the distance left 2 s and 5 s after it. JSON in --out.

    PX4_SITL_DIR=... python bench/px4_response.py --path plan --out out/bench/px4_response.json
"""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path

import numpy as np

from gcs.core import clock, px4
from gcs.core.scenario import load_scenario
from gcs.core.setpoints import Shaping
from gcs.core.settings import find_scenario
from gcs.link.px4_sitl import Px4Fleet, sitl_dir
from gcs.link.station import GroundStation
from gcs.mission.flight_paths import fly_offline
from gcs.vehicle.dynamics import DT

HOLD_S = 5.0
HEIGHT = 5.0  # m the vehicle climbs to before the first leg
DRAG = (1.0, 1.0, 1.0)  # 1/s: PX4 SIH's (SIH_KDV / SIH_MASS)
WAYS = {  # name: (acceleration sent, shaping); each flown forth and back
    "pos+vel": (False, Shaping()),
    "pos+vel+acc (the plan)": (True, Shaping()),
    "+drag": (True, Shaping(drag=DRAG)),
    "+drag+window 0.2": (True, Shaping(0.2, DRAG)),
    "+drag+window 0.2+lead 0.08": (True, Shaping(0.2, DRAG, 0.08)),
}


def line(speed: float, accel: float, length: float) -> np.ndarray:
    """(T, 3) points 1 ms apart along +x: a trapezoidal speed profile from rest to rest."""
    ta = speed / accel
    cruise = (length - speed * ta) / speed
    t = np.arange(0.0, 2 * ta + cruise, DT)
    s = np.where(t < ta, 0.5 * accel * t**2,
                 np.where(t < ta + cruise, 0.5 * accel * ta**2 + speed * (t - ta),
                          length - 0.5 * accel * np.maximum(2 * ta + cruise - t, 0.0) ** 2))
    return np.column_stack([s, np.zeros_like(s), np.zeros_like(s)])


def planned(scenario_name: str) -> np.ndarray:
    """(T, 3) the leader's planned points, 1 ms apart, of the scenario flown offline, from its start."""
    executor = fly_offline(load_scenario(find_scenario(scenario_name)), progress=False)
    return executor.mission.leader - executor.mission.leader[0]


class Leg:
    """Points (T, 3) 1 ms apart from ``start``: position, velocity, acceleration at a time after ``t0``."""

    def __init__(self, points: np.ndarray, origin: np.ndarray, t0: float):
        self.points, self.origin, self.t0 = points + origin, origin, t0
        self.velocity = np.gradient(self.points, DT, axis=0)
        self.acceleration = np.diff(self.velocity, axis=0, prepend=self.velocity[:1]) / DT
        self.end = t0 + len(points) * DT

    def __call__(self, t: float):
        k = int(np.clip(round((t - self.t0) / DT), 0, len(self.points) - 1))
        moving = self.t0 <= t < self.end
        z = np.zeros(3)
        return self.points[k], self.velocity[k] if moving else z, self.acceleration[k] if moving else z


async def measure(v, frame, leg: Leg) -> dict:
    """Fly ``leg`` and hold after it: how far from the plan while moving and after its end."""
    moving, after = [], []
    while clock.now() < leg.end + HOLD_S:
        now = clock.now()
        off = v.state.world_state(frame, now)[:3] - leg(now)[0]
        (moving if now < leg.end else after).append((now - leg.end, *off))
        await asyncio.sleep(0.02)
    moving, after = np.array(moving), np.array(after)
    error = np.linalg.norm(moving[:, 1:], axis=1)
    end_direction = leg.velocity[-200] / max(np.linalg.norm(leg.velocity[-200]), 1e-9)
    return {"error_mean_m": float(error.mean()), "error_p95_m": float(np.percentile(error, 95)),
            "overshoot_m": float(max(0.0, (after[:, 1:] @ end_direction).max())),
            "off_2s_m": float(np.linalg.norm(after[np.searchsorted(after[:, 0], 2.0), 1:])),
            "off_5s_m": float(np.linalg.norm(after[-1, 1:]))}


async def fly(args, path: np.ndarray) -> dict:
    scenario = load_scenario(find_scenario("paper"))
    fleet = Px4Fleet(sitl_dir(), Path(args.work), scenario, np.zeros((1, 3)), first_instance=args.instance).start()
    station = await GroundStation(fleet.links).start()
    results = {}
    try:
        v = None
        while v is None or not (v.state.prearm_ok and v.state.position_ned is not None
                                and v.state.frame(scenario.origin) is not None):
            await asyncio.sleep(0.2)
            v = station.vehicles.get(1)
        frame = v.state.frame(scenario.origin)
        hold = v.state.world_state(frame, clock.now())[:3] + [0, 0, HEIGHT]
        current = {"source": Leg(np.zeros((2, 3)), hold, 0.0)}
        streamer = None

        def source(t):
            return current["source"](t)

        async def restream(acceleration, shaping):
            nonlocal streamer
            if streamer is not None:
                await streamer.stop()
            streamer = v.stream(frame, source, 50.0, 0.0, acceleration, shaping).start()

        await restream(True, Shaping())
        await asyncio.sleep(0.5)
        await v.arm()
        await v.set_mode(px4.OFFBOARD_MODE)
        await asyncio.sleep(HEIGHT / 1.0 + 3.0)
        back = path[::-1] - path[-1]
        back[:, 2] *= -1  # back the way it came, climbing again: PX4 descends at 1.5 m/s at most (MPC_Z_VEL_MAX_DN)
        for way, shaping in WAYS.items():
            await restream(*shaping)
            results[way] = {}
            for direction, points in (("forth", path), ("back", back)):
                leg = Leg(points, hold, clock.now() + 0.2)
                current["source"] = leg
                results[way][direction] = r = await measure(v, frame, leg)
                print(f"{way:<28} {direction:<5} error mean {r['error_mean_m']:5.2f}  p95 {r['error_p95_m']:5.2f} m  "
                      f"overshoot {r['overshoot_m']:5.2f} m  off after 2 s {r['off_2s_m']:5.2f}  "
                      f"5 s {r['off_5s_m']:5.2f} m", flush=True)
                hold = leg.points[-1]
        await streamer.stop()
        return {"path": args.path, "ways": results}
    finally:
        await station.stop()
        fleet.stop()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--path", choices=("plan", "line"), default="plan")
    p.add_argument("--scenario", default="paper_px4", help="--path plan: whose leader path (default paper_px4)")
    p.add_argument("--speed", type=float, default=8.0, help="--path line: m/s")
    p.add_argument("--accel", type=float, default=3.0, help="--path line: m/s^2")
    p.add_argument("--length", type=float, default=60.0, help="--path line: m")
    p.add_argument("--instance", type=int, default=0, help="PX4 instance (API link to UDP 14540 + instance)")
    p.add_argument("--work", default="out/px4_response")
    p.add_argument("--out", type=Path, default=Path("out/bench/px4_response.json"))
    args = p.parse_args()
    path = planned(args.scenario) if args.path == "plan" else line(args.speed, args.accel, args.length)
    out = asyncio.run(fly(args, path))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
