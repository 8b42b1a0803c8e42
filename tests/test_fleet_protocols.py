"""Both stations the mission loop flies satisfy gcs.mission.fleet's Protocols, member by member: the ground station
over MAVLink (GroundStation, its Vehicle and VehicleState, SetpointStreamer) and the offline fleet (DirectFleet,
DirectVehicle, DirectState, DirectStream).

The check is structural, as a type checker's would be, on real instances: every attribute a Protocol declares is
there; every method is there, async where the Protocol's is, and takes the Protocol's parameters by the same
names with nothing more required. A class that breaks any of these is reported by name, as the last test shows.
"""

from __future__ import annotations

import inspect
from typing import Protocol, get_type_hints

import numpy as np

from gcs.core.frames import VehicleFrame
from gcs.core.setpoints import AS_PLANNED, FormationErrors
from gcs.core.vehicle_types import load_vehicle_types
from gcs.link.connection import make_link
from gcs.link.station import GroundStation, Vehicle
from gcs.mission import fleet
from gcs.mission.direct import DirectFleet


def members(protocol: type) -> dict[str, object]:
    """Name -> what the Protocol declares: an attribute's annotation, a property or a function."""
    found = {name: get_type_hints(protocol).get(name) for name in getattr(protocol, "__annotations__", {})}
    for name, value in vars(protocol).items():
        if not name.startswith("_") and (inspect.isfunction(value) or isinstance(value, property)):
            found[name] = value
    return found


def mismatches(protocol: type, obj: object) -> list[str]:
    """Every way ``obj`` fails ``protocol``, in words (empty: it satisfies it)."""
    out = []
    for name, declared in members(protocol).items():
        if not hasattr(obj, name):
            out.append(f"{type(obj).__name__} has no {name}")
            continue
        if not inspect.isfunction(declared):
            continue
        got = getattr(obj, name)
        if not callable(got):
            out.append(f"{type(obj).__name__}.{name} is not a method")
            continue
        if inspect.iscoroutinefunction(declared) != inspect.iscoroutinefunction(got):
            out.append(f"{type(obj).__name__}.{name} is {'not ' if inspect.iscoroutinefunction(declared) else ''}"
                       "async")
        want = [p for p in inspect.signature(declared).parameters.values() if p.name != "self"]
        have = inspect.signature(got).parameters
        flexible = any(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in have.values())
        for p in want:
            if p.name not in have and not flexible:
                out.append(f"{type(obj).__name__}.{name} takes no {p.name}")
        required = [n for n, p in have.items()
                    if p.default is p.empty and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
        out += [f"{type(obj).__name__}.{name} requires {n}, which the loop never gives" for n in required
                if n not in {p.name for p in want}]
    return out


def assert_fleet(station: object) -> None:
    """The station, each of its vehicles, each vehicle's view and a stream of each satisfy the Protocols."""
    problems = mismatches(fleet.Station, station)
    assert station.vehicles, "a station with vehicles to check"
    frame = VehicleFrame(np.zeros(3))
    for v in station.vehicles.values():
        problems += mismatches(fleet.Vehicle, v) + mismatches(fleet.VehicleView, v.state)
        stream = v.stream(frame, lambda t: None, 50.0, 0.0, True, AS_PLANNED, FormationErrors())
        problems += mismatches(fleet.Stream, stream)
    assert problems == []


def _types(n: int):
    types = load_vehicle_types()
    return [types[name] for name in sorted(types)][:n]


def test_the_ground_station_over_mavlink_is_a_fleet():
    station = GroundStation([])
    link = make_link("memory:protocols", lambda *a: None, [])
    station.vehicles = {sysid: Vehicle(sysid, link, 0.5, 4) for sysid in (1, 2)}  # as two vehicles heard on it
    assert_fleet(station)


def test_the_offline_fleet_is_a_fleet():
    types = _types(2)
    assert_fleet(DirectFleet([1, 2], types, np.array([[0.0, 0, 0], [3.0, 0, 0]]), 100.0))


def test_the_check_names_what_breaks_a_protocol():
    class Half:
        sysid = 1
        state = None

        def stream(self, frame, source, rate):  # no yaw_enu, acceleration, shaping, formation
            return None

        def read_param(self, name, retries):  # not async, and requires what the loop never gives
            return 0.0

        async def arm(self):
            pass

    assert sorted(mismatches(fleet.Vehicle, Half())) == sorted([
        "Half has no held_fence", "Half has no land", "Half has no load_fence", "Half has no set_mode",
        "Half has no takeoff",
        "Half.read_param is not async", "Half.read_param requires retries, which the loop never gives",
        "Half.stream takes no acceleration", "Half.stream takes no formation", "Half.stream takes no shaping",
        "Half.stream takes no yaw_enu"])
    assert issubclass(fleet.Vehicle, Protocol) and members(fleet.Station).keys() == {"vehicles", "signing_problem"}
