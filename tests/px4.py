"""The PX4 SITL tier (marker ``px4``): real PX4 autopilots (SIH quadrotors) started from the build that
``PX4_SITL_DIR`` names, through the project's own launcher (:class:`gcs.link.px4_sitl.Px4Fleet`).

Every test of the tier skips, saying why, when ``PX4_SITL_DIR`` is unset or names no PX4 SITL build.
The tier runs serially (``make test``'s last pytest run), so each test takes the same instance numbers
and stops its fleet before the next starts.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs.core.scenario import Scenario
from gcs.link.px4_sitl import Px4Fleet, Px4SitlError, sitl_dir

# PX4 instances 4..7 (their API links on UDP 14544-14547): PX4's defaults 0..3 (14540-14543, the packaged gcs.yaml
# and `gcs demo --px4`) are left to a user's own fleet on the same machine
FIRST_INSTANCE = 4
READY_TIMEOUT = 30.0  # s from start to pre-arm passed: PX4 SITL passes its checks 4.5-7 s after boot


def px4_root():
    """The PX4 SITL build of ``PX4_SITL_DIR``, or a skip that says what is missing."""
    try:
        return sitl_dir()
    except Px4SitlError as exc:
        pytest.skip(f"PX4 SITL tier: {exc}")


@pytest.fixture
def px4_fleet(tmp_path):
    """Factory: ``px4_fleet(scenario, homes=None, **Px4Fleet options)`` -> a started fleet of PX4 instances from
    FIRST_INSTANCE on, at ``homes`` (N, 3 world ENU) or landed at the scenario's formation start; every fleet is
    stopped (SIGINT, then SIGKILL) after the test. Skips when PX4_SITL_DIR names no PX4 build."""
    root = px4_root()
    fleets: list[Px4Fleet] = []

    def start(scenario: Scenario, homes=None, **options) -> Px4Fleet:
        work = tmp_path / f"px4-{len(fleets)}"
        options.setdefault("first_instance", FIRST_INSTANCE)
        fleet = (Px4Fleet.for_scenario(root, work, scenario, **options) if homes is None
                 else Px4Fleet(root, work, scenario, np.asarray(homes, dtype=np.float64), **options))
        fleets.append(fleet)
        return fleet.start()

    yield start
    for fleet in fleets:
        fleet.stop()
