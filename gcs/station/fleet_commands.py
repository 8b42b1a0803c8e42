"""Commands that act on many vehicles at once: every vehicle told in parallel, each one's acknowledgement (or why
not) tracked on its own, so that one slow or silent vehicle never holds the others back.

Return goes through PX4's own RTL: each vehicle climbs to its return altitude where it is, flies straight home at
that height and lands there. Their return altitudes are staggered so that no vehicle climbs or descends through the
height another flies across it at: each return leg runs close to parallel to the others (a formation going home to
where it took off from), a vehicle's leg passes over the place where a vehicle ahead of it on its lane climbs, so
the vehicle ahead takes the lower altitude and is gone from that height before the one behind crosses it; a vehicle
behind descends at its home only after the ones ahead have passed over it, since it climbed higher and flies the
same way. Vehicles on different lanes (further apart across the way than their separation minimum) fly on parallel
legs apart and share altitudes.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

import numpy as np

from gcs.core import clock, px4
from gcs.core.frames import VehicleFrame
from gcs.core.scenario import GeodeticOrigin
from gcs.link.station import Vehicle

LANE_MARGIN = 0.5  # m beyond two vehicles' separation minimum within which they share a lane going home
LEVEL_GAP = 2.0  # m between two return altitudes, at least (more where a pair's separation minimum is more)


@dataclass
class Outcome:
    """What a command to many vehicles came to: the sysids that acknowledged it, those that did not (with why), those
    it was not for (with why), and the seconds from the call to the last answer."""

    acknowledged: list[int] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    altitudes: dict[int, float] = field(default_factory=dict)  # m above home, for a return

    def as_dict(self) -> dict:
        return {"acknowledged": self.acknowledged, "failed": self.failed, "skipped": self.skipped,
                "seconds": round(self.seconds, 4), "return_altitudes_m": {str(k): v for k, v in self.altitudes.items()}}


def flying(vehicles: dict[int, Vehicle], why_not: dict[int, str]) -> tuple[dict[int, Vehicle], list[dict]]:
    """The vehicles a fleet command is for: armed ones not in ``why_not`` (sysid -> why it is left out)."""
    chosen, skipped = {}, []
    for sysid, v in sorted(vehicles.items()):
        why = why_not.get(sysid) or (None if v.state.armed else "not armed: on the ground")
        if why is None:
            chosen[sysid] = v
        else:
            skipped.append({"sysid": sysid, "why": why})
    return chosen, skipped


async def together(vehicles: dict[int, Vehicle], act) -> Outcome:
    """``act(vehicle)`` for every one of ``vehicles`` at once; each acknowledged or failed with its reason."""
    started = clock.now()
    results = await asyncio.gather(*(act(v) for v in vehicles.values()), return_exceptions=True)
    out = Outcome(seconds=clock.now() - started)
    for sysid, result in zip(vehicles, results, strict=True):
        if isinstance(result, BaseException):
            if not isinstance(result, Exception):
                raise result
            out.failed.append({"sysid": sysid, "why": str(result) or type(result).__name__})
        else:
            out.acknowledged.append(sysid)
    return out


async def land(vehicles: dict[int, Vehicle]) -> Outcome:
    """Every vehicle lands where it is."""
    return await together(vehicles, lambda v: v.land())


def return_levels(here: np.ndarray, home: np.ndarray, minimum: float) -> np.ndarray:
    """(N,) each vehicle's return level, 0 the lowest: ``here`` and ``home`` (N, 3) in one local frame, ``minimum``
    (m) the separation minimum of any pair. Along the fleet's mean way home, a vehicle takes the level above every
    vehicle ahead of it on its lane (module docstring)."""
    way = np.mean(home[:, :2] - here[:, :2], axis=0)
    norm = float(np.linalg.norm(way))
    if norm < 1e-6:  # all home already: nobody crosses anyone
        return np.zeros(len(here), dtype=int)
    way /= norm
    ahead = here[:, :2] @ way
    across = here[:, :2] @ np.array([-way[1], way[0]])
    levels = np.zeros(len(here), dtype=int)
    for i in np.argsort(-ahead, kind="stable"):  # the front first
        lane = np.abs(across - across[i]) < minimum + LANE_MARGIN
        before = lane & (ahead > ahead[i])
        levels[i] = levels[before].max(initial=-1) + 1
    return levels


async def go_home(vehicles: dict[int, Vehicle], minimum: float) -> Outcome:
    """Every vehicle returns to its launch point and lands, at staggered altitudes (RTL_RETURN_ALT, then RTL);
    ``minimum`` (m) the separation minimum of any pair. A vehicle that has not told its home position yet is left
    out, with why."""
    homeless = [s for s, v in vehicles.items() if v.state.home is None or v.state.position_ned is None]
    vehicles = {s: v for s, v in vehicles.items() if s not in homeless}
    if not vehicles:
        return Outcome(failed=[{"sysid": s, "why": "no home position yet"} for s in homeless])
    sysids = list(vehicles)
    first = vehicles[sysids[0]].state.home
    origin = GeodeticOrigin(latitude=first[0], longitude=first[1], altitude=first[2])
    now = clock.now()
    here = np.array([vehicles[s].state.world_state(vehicles[s].state.frame(origin), now)[:3] for s in sysids])
    home = np.array([VehicleFrame.from_geodetic(*vehicles[s].state.home[:3], origin).origin_enu for s in sysids])
    levels = return_levels(here, home, minimum)
    gap = max(LEVEL_GAP, minimum + LANE_MARGIN)
    base = float(np.max(here[:, 2] - home[:, 2], initial=0.0)) + gap  # above every vehicle: each one climbs to its own
    altitudes = {s: round(base + gap * int(level), 2) for s, level in zip(sysids, levels, strict=True)}

    async def home_at(v: Vehicle) -> None:
        await v.set_param("RTL_RETURN_ALT", altitudes[v.sysid])
        await v.set_mode(px4.RETURN)

    out = await together(vehicles, home_at)
    out.failed += [{"sysid": s, "why": "no home position yet"} for s in homeless]
    out.altitudes = altitudes
    return out
