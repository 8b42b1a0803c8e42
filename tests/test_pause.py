"""Pausing a flying mission over the REST API: the formation brakes as one, holds its place, and flies on to the
target when resumed.

The flight runs the whole station (in-memory MAVLink hub, mission manager, SQLite store, the REST API over ASGI)
against a ``sim_bridge`` fleet of simulated PX4 vehicles on virtual time (testbed.virtual.VirtualRig), the paper's
mission with the point-mass predictor: what is tested is the executor's pause, not the prediction.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from gcs.core import clock
from gcs.core.scenario import load_scenario, parse_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.mission.snapshot import State
from testbed.virtual import VirtualRig

CYCLE = 0.04  # s of planner compute charged per cycle, as tests/test_leave_join.py charges
PAUSE_AT = 10.0  # s into the flight: under way
HELD = 5.0  # s paused
STOPPED = 0.3  # m/s: the bar every vehicle is below within 3 s of the pause


@pytest.mark.slow
def test_a_paused_mission_stops_holds_and_completes_when_resumed(tmp_path):
    document = load_scenario(PAPER_SCENARIO).model_dump(mode="json")
    document["planner"]["method"] = "mass-point"
    scenario = parse_scenario(document)

    async def main():
        async with VirtualRig(scenario, tmp_path, charge=lambda _: CYCLE, plots=False) as rig:
            await rig.introduced()
            mission = await rig.manager.upload(document)
            api = rig.api()
            url = f"/api/v1/missions/{mission}"
            async with api:
                early = await api.post(f"{url}/pause")  # queued: nothing to pause
                await rig.manager.start(mission)
                ex = rig.manager.live[mission]
                flight = ex.start()
                while ex.state != State.FLYING:
                    await asyncio.sleep(0.05)
                await asyncio.sleep(PAUSE_AT)

                def speeds():
                    now = clock.now()
                    return np.array([np.linalg.norm(v.state.world_state(f, now)[3:6])
                                     for v, f in zip(ex.vehicles, ex.frames, strict=True)])

                before = speeds()
                paused_at = clock.now()
                answers = [await api.post(f"{url}/pause"), await api.post(f"{url}/pause"),
                           await api.post(f"{url}/resume"), await api.post("/api/v1/missions/nope/pause")]
                trace = []  # (s since the pause, the fastest vehicle's speed)
                while clock.now() - paused_at < 3.0 + HELD:
                    trace.append((clock.now() - paused_at, float(speeds().max())))
                    await asyncio.sleep(0.05)
                state_paused = ex.state
                held = np.array([v.state.world_state(f, clock.now())[:3]
                                 for v, f in zip(ex.vehicles, ex.frames, strict=True)])
                resumed = [await api.post(f"{url}/resume"), await api.post(f"{url}/resume")]
                await flight
                await asyncio.sleep(3.0)  # its record written and its end stored
                row = (await api.get(url)).json()
            return ex, early, before, answers, np.array(trace), state_paused, held, resumed, row

    ex, early, before, answers, trace, state_paused, held, resumed, row = clock.run_virtual(main)
    assert early.status_code == 409 and "only a live mission can pause" in early.json()["detail"]
    paused, again, resume_early, unknown = answers
    assert paused.status_code == 202, paused.text
    assert again.status_code == 409 and "pausing already" in again.json()["detail"]  # the first is under way
    assert resume_early.status_code == 409 and "pausing already" in resume_early.json()["detail"]
    assert unknown.status_code == 404
    assert before.min() > 3.0  # it was flying
    # every vehicle below 0.3 m/s within 3 s, and it stays so while paused
    assert trace[trace[:, 0] >= 3.0, 1].max() < STOPPED, trace[trace[:, 0] >= 3.0][:5]
    assert state_paused == State.PAUSED
    assert resumed[0].status_code == 202 and resumed[1].status_code == 409
    assert ex.state == State.COMPLETED, ex.reason
    assert ex.result["reached_target"] and not ex.result["collision"]
    assert ex.result["min_separation_excess_m"] >= 0.0
    # the formation held its shape while it stopped and held: the paper's stability band (0.5 m) over the flight
    assert ex.result["formation_stability"] >= 0.97
    states = [t["state"] for t in row["transitions"]]
    assert states[states.index("flying"):] == ["flying", "paused", "flying", "completed"]
    # where it held is on the way it flew (no jump): each vehicle within 0.5 m of a recorded sample before resuming
    recorded = ex.mission.state[:, :, :3]
    gaps = [np.nanmin(np.linalg.norm(recorded[:, k] - held[k], axis=1)) for k in range(len(held))]
    assert max(gaps) < 0.5
