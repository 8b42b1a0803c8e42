"""A fleet of 64 (configs/scenarios/fleet64.yaml: 32 of each type in an 8 x 8 grid past seven cylinders) flown by the
whole ground station over in-memory MAVLink on virtual time: reached, no collision, every pair beyond its separation
minimum, in formation. Each cycle is charged a fixed 60 ms (about what one takes on this project's 2-core machine, and
what `gcs plan fleet64 --path mavlink` charges as measured), so that the flight is the same however loaded the machine
is: how fast it plans is bench/scale.py's to say."""

import pytest

from gcs.core import clock
from gcs.core.scenario import load_scenario
from gcs.core.settings import find_scenario
from testbed.virtual import VirtualRig

CYCLE = 0.06  # s of planner compute charged per cycle


@pytest.mark.slow
def test_sixty_four_vehicles_fly_a_cluttered_map_apart_and_in_formation(tmp_path):
    scenario = load_scenario(find_scenario("fleet64"))
    assert len(scenario.formation.vehicles) == 64
    assert len({v.type for v in scenario.formation.vehicles}) == 2

    async def main():
        async with VirtualRig(scenario, tmp_path, charge=lambda _: CYCLE, plots=False) as rig:
            return await rig.fly()

    flown = clock.run_virtual(main)
    m = flown.result
    print({k: m[k] for k in ("reached_target", "min_separation_excess_m", "mean_speed_mps", "tracking_error_m",
                             "formation_stability", "min_obstacle_clearance_m")})
    assert flown.state.value == "completed" and m["reached_target"] and not m["collision"]
    assert m["min_separation_excess_m"] >= 0.0  # no pair ever nearer than the larger size plus the 0.5 m margin
    assert not m["under_safety_distance"]
    assert m["formation_stability"] >= 0.9  # the bar for a fleet
    # a 64-vehicle grid keeps up with the paper mission's pace: 8.8 m/s and 0.1 m measured; the bars leave room for
    # the swarm's seeded search to go another way on another machine's float round-off
    assert m["mean_speed_mps"] >= 5.0 and m["tracking_error_m"] <= 0.5
