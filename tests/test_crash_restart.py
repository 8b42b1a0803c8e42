"""A station stopped in the middle of a mission and started again: the store's record of it, and what resume
refuses. The bar itself (a real `gcs serve` SIGKILLed 20 s into the paper mission over UDP, restarted and resumed)
is tests/test_mission_e2e.py's.

The refusals run the whole station (in-memory MAVLink, mission manager, SQLite store, the REST API over ASGI)
against a ``sim_bridge`` fleet of simulated PX4 vehicles on virtual time (testbed.virtual.VirtualRig).
"""

from __future__ import annotations

import asyncio
import sqlite3

import httpx
import numpy as np
import pytest

from gcs.core import clock, px4
from gcs.core.scenario import Scenario, load_scenario, parse_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.mission.snapshot import State
from gcs.station.api.app import create_app
from gcs.station.manager import MissionManager
from gcs.station.store import Store
from testbed.virtual import VirtualRig

STOPPED = "the ground station stopped while the mission was flying"
RESUMED = "resumed after the station restarted"


def test_a_restarted_store_marks_the_mission_interrupted_and_keeps_its_resumed_run(tmp_path):
    path = tmp_path / "gcs.sqlite"
    store = Store(path)
    mission = store.add("paper", {"name": "paper"}, {})
    other = store.add("queued", {"name": "queued"}, {})
    for state in ("preflight", "flying"):
        store.transition(mission, state)
    store.engine.dispose()  # the station gone: its connections with it
    again = Store(path)
    assert again.recover() == [mission]  # a queued mission is left as it is
    row = again.get(mission)
    assert (row["state"], row["reason"]) == ("interrupted", STOPPED)
    assert again.get(other)["state"] == "queued"
    again.transition(mission, "preflight", RESUMED)
    again.transition(mission, "flying")
    again.finish(mission, "completed", None, {"reached_target": True}, "runs/x/resumed-1/flight.tlog")
    assert again.recover() == []  # a finished mission stays finished at the next start
    row = again.get(mission)
    assert [(t["state"], t["reason"]) for t in row["transitions"]] == [
        ("queued", None), ("preflight", None), ("flying", None), ("interrupted", STOPPED), ("preflight", RESUMED),
        ("flying", None), ("completed", None)]
    assert row["state"] == "completed" and row["result"] == {"reached_target": True}
    times = [t["at"] for t in row["transitions"]]
    assert times == sorted(times)
    with sqlite3.connect(path) as c:  # write-ahead log: a kill mid-write loses at most the last transaction
        assert c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        # every row's state is its last transition's: each transition and its row written in one transaction
        assert c.execute("SELECT count(*) FROM missions m WHERE m.state != (SELECT state FROM transitions t "
                         "WHERE t.mission_id = m.id ORDER BY t.id DESC LIMIT 1)").fetchone()[0] == 0


def _paper() -> tuple[dict, Scenario]:
    """The paper's mission with the point-mass predictor: what is tested is the station, not the prediction."""
    document = load_scenario(PAPER_SCENARIO).model_dump(mode="json")
    document["planner"]["method"] = "mass-point"
    return document, parse_scenario(document)


async def _interrupted(rig: VirtualRig, document: dict) -> str:
    """A mission of ``document`` as a restarted station finds one it flew."""
    mission = await rig.manager.upload(document)
    for state in ("preflight", "flying"):
        rig.manager.store.transition(mission, state)
    assert rig.manager.store.recover() == [mission]
    return mission


@pytest.mark.slow
def test_resume_refuses_what_it_cannot_take_up_and_names_why(tmp_path):
    """409 with the vehicle and why: one never heard, one disarmed 12 m from its start, one in the air while the
    others stand on the ground; the landed fleet at its starts is resumable, and its detail says where each is."""
    document, scenario = _paper()
    spawns = scenario.starts()
    moved = [{"sysid": v.sysid, "type": v.type, "spawn": [float(spawns[k, 0]) + (12.0 if v.sysid == 2 else 0.0),
                                                          float(spawns[k, 1]), 0.0]}
             for k, v in enumerate(scenario.formation.vehicles)]
    pair = document | {"formation": document["formation"] | {
        "vehicles": [v for v in document["formation"]["vehicles"] if v["sysid"] in (3, 4)]}}
    stranger = document | {"formation": document["formation"] | {
        "vehicles": [*document["formation"]["vehicles"], {"sysid": 9, "type": "quad_a", "offset": [0.0, 4.0, 0.0]}]}}

    async def main():
        async with VirtualRig(scenario, tmp_path, fleet={"vehicles": moved}, plots=False) as rig:
            await rig.introduced()
            api = rig.api()
            async with api:
                away = await _interrupted(rig, document)
                answers = {"away": await api.post(f"/api/v1/missions/{away}/resume")}
                unknown = await _interrupted(rig, stranger)
                answers["unknown"] = await api.post(f"/api/v1/missions/{unknown}/resume")
                answers["detail"] = await api.get(f"/api/v1/missions/{unknown}")
                landed = await _interrupted(rig, pair)  # vehicles 3 and 4, landed at their starts
                answers["landed"] = await api.post(f"/api/v1/missions/{landed}/resume")
                await rig.manager.abort(landed)  # before it arms: the vehicles stay for what follows
                answers["landed_row"] = (await api.get(f"/api/v1/missions/{landed}")).json()
                v1 = rig.station.vehicles[1]
                await v1.arm()
                await v1.takeoff(scenario.origin.altitude + 5.0)
                while v1.state.world_state(v1.state.frame(scenario.origin), clock.now())[2] < 4.0:
                    await asyncio.sleep(0.1)
                answers["mixed"] = await api.post(f"/api/v1/missions/{away}/resume")
                answers["queued"] = await api.post(f"/api/v1/missions/{await rig.manager.upload(document)}/resume")
                answers["state"] = (await api.get(f"/api/v1/missions/{away}")).json()["state"]
            return answers

    a = clock.run_virtual(main)
    assert a["away"].status_code == 409
    assert "vehicle 2 is 12.0 m from its formation start" in a["away"].json()["detail"]
    assert a["unknown"].status_code == 409
    assert "vehicle 9 is not connected: never heard" in a["unknown"].json()["detail"]
    where = {v["sysid"]: v for v in a["detail"].json()["vehicles"]}
    assert where[9] == {"sysid": 9, "heard": False, "lost": "never heard"}
    assert where[1]["heard"] and not where[1]["armed"] and not where[1]["in_air"] and where[1]["lost"] is None
    assert abs(where[1]["pos"][0] - spawns[0, 0]) < 0.5 and abs(where[1]["height_m"]) < 0.3
    assert where[2]["pos"][0] - spawns[1, 0] == pytest.approx(12.0, abs=0.5)
    assert a["landed"].status_code == 202, a["landed"].text
    assert [(t["state"], t["reason"]) for t in a["landed_row"]["transitions"]][-3:] == [
        ("interrupted", STOPPED), ("preflight", RESUMED), ("aborted", "aborted by the operator")]
    assert a["mixed"].status_code == 409
    detail = a["mixed"].json()["detail"]
    assert "vehicle 2 is disarmed, on the ground while vehicles 1 are in the air" in detail, detail
    assert a["queued"].status_code == 409 and "only a live mission can resume" in a["queued"].json()["detail"]
    assert a["state"] == "interrupted"  # nothing refused changed it


HOLD = 5  # COM_OBL_RC_ACT: hold on offboard loss
CUT_AT = 10.0  # s into the flight: under way


@pytest.mark.slow
def test_a_mission_resumed_in_the_air_takes_offboard_back_and_flies_on_to_its_target(tmp_path):
    """The station's death as its vehicles see it (the streams stop, no command follows) 10 s into the flight; a
    second station on a copy of the database taken then finds the mission interrupted, its vehicles holding where
    their failsafe left them, and resumes it: no take-off, the first setpoints where each holds, the target
    reached with the formation kept."""
    document, scenario = _paper()

    async def main():
        async with VirtualRig(scenario, tmp_path, fleet={"params": {"COM_OBL_RC_ACT": HOLD}}, plots=False,
                              charge=lambda _: 0.04) as rig:
            await rig.introduced()
            mission = await rig.manager.upload(document)
            await rig.manager.start(mission)
            first = rig.manager.live[mission]
            while first.state != State.FLYING:
                await asyncio.sleep(0.05)
            await asyncio.sleep(CUT_AT)
            with sqlite3.connect(tmp_path / "gcs.sqlite") as db, sqlite3.connect(tmp_path / "restarted.sqlite") as to:
                db.backup(to)  # the database as the station left it, flying
            cut = clock.now()
            await first.abort(handed_to="the station's death")  # its streams stop; nothing is sent to the vehicles
            while not all(v.state.mode == px4.HOLD for v in first.vehicles):
                await asyncio.sleep(0.05)
            held_after = clock.now() - cut
            await asyncio.sleep(3.0)
            again = MissionManager(rig.station, Store(tmp_path / "restarted.sqlite"), rig.settings,
                                   tmp_path / "runs-again", planner=rig.planner, plots=False, inline=True)
            try:
                api = httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(again, None)),
                                        base_url="http://127.0.0.1")
                async with api:
                    found = (await api.get(f"/api/v1/missions/{mission}")).json()
                    resumed = await api.post(f"/api/v1/missions/{mission}/resume")
                    ex = again.live[mission]
                    held = np.array([v.state.world_state(f, clock.now())[:3]
                                     for v, f in zip(ex.vehicles, first.frames, strict=True)])
                    await ex.start()
                    while again.store.get(mission)["state"] != "completed":
                        await asyncio.sleep(0.1)
                    row = (await api.get(f"/api/v1/missions/{mission}")).json()
            finally:
                await again.shutdown()
            return found, resumed, held_after, held, ex, row

    found, resumed, held_after, held, ex, row = clock.run_virtual(main)
    assert found["state"] == "interrupted" and found["reason"] == STOPPED
    assert [v["mode"] for v in found["vehicles"]] == ["Hold"] * 4
    assert all(v["in_air"] and v["lost"] is None and v["height_m"] > 3.0 for v in found["vehicles"])
    # COM_OF_LOSS_T (1 s) after the last setpoint, seen in the next heartbeat (the fleet's 1 Hz, and 0.05 s of poll)
    assert 1.0 <= held_after <= 2.1, held_after
    assert resumed.status_code == 202, resumed.text
    assert ex.state == State.COMPLETED, ex.reason
    assert ex.result["reached_target"] and not ex.result["collision"]
    assert ex.result["min_separation_excess_m"] >= 0.0
    assert ex.result["formation_stability"] >= 0.95  # the paper's band, from a formation that held as it braked
    # no jump at the take-back: the first recorded setpoints within 0.3 m of where each vehicle held
    assert np.linalg.norm(ex.mission.targets[0] - held, axis=1).max() < 0.3
    states = [(t["state"], t["reason"]) for t in row["transitions"]]
    assert states[-4:] == [("interrupted", STOPPED), ("preflight", RESUMED), ("flying", None), ("completed", None)]
    assert row["recording"].endswith(f"{row['id']}/resumed-1/flight.tlog")
    print(f"Hold {held_after:.2f} s after the streams stopped; first setpoints at most "
          f"{np.linalg.norm(ex.mission.targets[0] - held, axis=1).max():.3f} m from where each held; stability "
          f"{ex.result['formation_stability']:.3f}, least separation excess "
          f"{ex.result['min_separation_excess_m']:.2f} m")
