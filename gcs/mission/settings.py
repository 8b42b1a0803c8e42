"""How the executor flies a mission: the ground station's settings (configs/gcs.yaml ``mission``)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class MissionSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    setpoint_rate: Annotated[float, Field(ge=2, le=200)] = 50.0  # Hz; PX4 needs >= 2 Hz for offboard
    acceleration_feed_forward: bool = True  # send the plan's accelerations with its velocities
    start_tolerance: Positive = 1.5  # m: a vehicle this far from its formation start (horizontally) cannot start
    takeoff_altitude: Positive = 3.0  # m above home: the least height the formation starts at
    takeoff_timeout: Positive = 30.0  # s for every vehicle to reach it
    assembly_timeout: Positive = 15.0  # s for the formation to gather at its start points after the take-off
    lost_timeout: Positive = 3.0  # s without a HEARTBEAT (MAVSDK's disconnect time): lost, the vehicle leaves
    # share of a vehicle's messages lost on the way (sequence gaps, gcs.link.state.LOSS_WINDOW s) above which preflight
    # refuses to start: at 20 % a command's four tries each fail (lost either way) with 36 %, all four with 1.7 %, and
    # a 3 s lost_timeout misses three heartbeats in a row 0.8 % of the seconds
    max_link_loss: Annotated[float, Field(ge=0, le=1)] = 0.2
    # the fewest vehicles a formation flies on with after others leave it in flight (lost, or released over the API),
    # the rest closing up; unset (or the fleet's size or more): every vehicle, a lost one fails the mission
    min_vehicles: Annotated[int, Field(ge=1, le=255)] | None = None
    formation_limit: Positive = 5.0  # m from its planned point: the vehicle has left the formation
    obstacle_margin: Annotated[float, Field(ge=0)] = 0.0  # m: closer to an obstacle than this is a breach
    settle_time: Positive = 5.0  # s after the leader arrives for every vehicle to reach its final point
    plan_lead: Annotated[float, Field(gt=0, lt=0.1)] = 0.08  # s before a segment ends that the next is planned
    stale_after: Positive = 0.5  # s a late plan may leave the streams on the last planned point
    # % of a full battery each vehicle must still have on landing (PX4's BAT_LOW_THR is 15 %, BAT_CRIT_THR 7 %):
    # preflight refuses a mission that would leave less, and in flight a vehicle down to it leaves for home
    battery_reserve_pct: Annotated[float, Field(ge=0, lt=100)] = 15.0
    battery_detour: Annotated[float, Field(ge=1, le=5)] = 1.3  # the way to the target, for its battery: straight x this
    command_timeout: Positive = 0.5  # s per try (MAVSDK's for PX4)
    command_retries: Annotated[int, Field(ge=1, le=20)] = 4
