"""The console's replay in real headless Chromium against a real served station (gcs.station.serve.Server, as
`gcs serve` runs it).

The station holds a recorded mission: tests/recordings/paper_mavlink_abort, the paper mission flown over MAVLink
through the station's links and aborted 12 s in, stored as a finished mission (tests/test_replay_timeline.py). The
page opens its replay from the mission list, is scrubbed to several times, and the positions its table shows at the
cursor are compared with the .tlog's own LOCAL_POSITION_NED read by pymavlink; playing at 4x, jumping to an event
and replaying a .tlog from elsewhere (two simulated vehicles flown and logged by pymavlink alone) are checked too.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as ma

from gcs.core.scenario import load_scenario
from gcs.station.config import ServeConfig
from gcs.station.serve import Server
from sim_bridge.fleet import FleetConfig, SimFleet
from sim_bridge.run import Runner
from tests.conftest import free_port_block
from tests.console_rig import Console, needs_chromium
from tests.test_replay_timeline import RECORDING, recorded_mission, world_positions

pytestmark = [pytest.mark.browser, pytest.mark.realtime, pytest.mark.subprocess, needs_chromium]
# m between the position the page shows at the cursor and the .tlog's reports interpolated at that time: the page
# interpolates between 10 Hz samples (under 1 cm at the paper mission's 2 m/s^2), each sample extrapolated from the
# last report, 60 ms apart in this decimated log, at its velocity (a few cm while the formation turns), and rounded
# to 1 cm; the 0.3 m the last sample may be off as the vehicles brake after the abort is kept out of the times scrubbed
TOLERANCE = 0.1


def shown(c: Console) -> dict[int, np.ndarray]:
    """Each vehicle's position at the cursor, as the page's table holds it (its cell's unrounded value)."""
    return {int(s): np.array(json.loads(v)) for s, v in c.page.evaluate(
        "[...document.querySelectorAll('#rp-table tbody tr')].map((tr) =>"
        " [tr.dataset.sysid, tr.querySelector('[data-field=pos]').dataset.value])")}


def seek(c: Console, t: float) -> None:
    """The slider set to ``t`` s, as a drag leaves it: its value, then its input event."""
    c.page.eval_on_selector("#rp-slider", "(el, t) => { el.value = String(t); el.dispatchEvent(new Event('input')); }",
                            t)
    c.page.wait_for_function("(t) => document.getElementById('rp-time').textContent.startsWith(t.toFixed(1))", arg=t)


def cursor(c: Console) -> float:
    return float(c.page.input_value("#rp-slider"))


def foreign_tlog(path: Path, seconds: float = 10.0) -> None:
    """Two simulated vehicles taken off, flown up and landed by pymavlink as QGroundControl would (system 254), each
    message they send written as mavutil's logfile writes a record (its UDP reader itself logs nothing)."""
    port = free_port_block(1)
    fleet = SimFleet(FleetConfig.model_validate({"name": "foreign", "prearm_delay": 0.0, "vehicles": [
        {"sysid": 1, "type": "quad_a", "spawn": [0.0, 0.0, 0.0], "gcs_port": port},
        {"sysid": 2, "type": "quad_b", "spawn": [4.0, 0.0, 0.0], "gcs_port": port}]}))
    link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254,
                                      source_component=ma.MAV_COMP_ID_MISSIONPLANNER)
    out = path.open("wb")
    runner = Runner(fleet).start()
    try:
        def command(sysid: int, cmd: int, *params: float) -> None:
            link.mav.command_long_send(sysid, 1, cmd, 0, *params, *[0.0] * (7 - len(params)))

        deadline = time.monotonic() + 20.0
        heard: set[int] = set()
        while heard != {1, 2}:
            assert time.monotonic() < deadline, f"heard only {heard}"
            m = link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None:
                heard.add(m.get_srcSystem())
        start = time.monotonic()
        steps = [(0.5, [(ma.MAV_CMD_REQUEST_MESSAGE, ma.MAVLINK_MSG_ID_HOME_POSITION)]),
                 (1.0, [(ma.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))]),
                 (1.2, [(ma.MAV_CMD_COMPONENT_ARM_DISARM, 1)]),
                 (seconds - 3.0, [(ma.MAV_CMD_NAV_LAND,)])]
        while (now := time.monotonic() - start) < seconds:
            while steps and now >= steps[0][0]:
                for sysid in (1, 2):
                    for cmd, *params in steps[0][1]:
                        command(sysid, cmd, *params)
                steps.pop(0)
            if int(now * 10) % 10 == 0:
                link.mav.heartbeat_send(ma.MAV_TYPE_GCS, ma.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if (m := link.recv_match(blocking=True, timeout=0.05)) is not None:
                out.write(struct.pack(">Q", int(time.time() * 1e6) & ~3) + m.get_msgbuf())
    finally:
        runner.stop()
        fleet.close()
        link.close()
        out.close()


@pytest.fixture
def station(tmp_path):
    mission, tlog = recorded_mission(tmp_path)
    server = Server(ServeConfig(api={"host": "127.0.0.1", "port": free_port_block(1)}, database=tmp_path / "gcs.sqlite",
                                runs=tmp_path / "runs"), token="").start_thread()
    try:
        yield server, mission, tlog
    finally:
        server.stop_thread()


def test_the_replay_scrubs_a_recorded_mission_its_positions_the_tlogs(browser, station, tmp_path):
    server, mission, tlog = station
    c = Console(browser, server.url.removesuffix("/api/v1") + "/")
    try:
        c.page.wait_for_selector(f'#mission-table tr[data-id="{mission}"]', timeout=15_000)
        c.page.click(f'#mission-table tr[data-id="{mission}"] button')
        c.page.wait_for_selector("#replay-open:not([hidden])", timeout=10_000)
        c.page.click("#replay-open")
        c.page.wait_for_selector("#replay:not([hidden]) #rp-table tbody tr", timeout=30_000)
        assert c.page.locator("#rp-table tbody tr").count() == 4
        duration = float(c.page.get_attribute("#rp-slider", "max"))
        assert 13.0 < duration < 15.0
        start = float(c.page.get_attribute("#replay", "data-start-wall"))
        o = load_scenario(RECORDING / "scenario.yaml").origin
        log = world_positions(tlog, (o.latitude, o.longitude, o.altitude))
        worst = 0.0
        for t in (0.0, 1.2, 3.0, 4.6, 7.0, 9.9, 12.0):  # on the slider's steps, one per sample
            seek(c, t)
            assert cursor(c) == pytest.approx(t, abs=1e-9)
            for sysid, pos in shown(c).items():
                times, enu = log[sysid]
                expected = np.array([np.interp(start + t, times, enu[:, i]) for i in range(3)])
                worst = max(worst, float(np.abs(pos - expected).max()))
        print(f"the replay's positions at 7 cursor times, 4 vehicles: at most {worst:.3f} m from the .tlog's")
        assert worst <= TOLERANCE
        # the table shows what the cell holds, to 1 cm, with the vehicle's mode at the cursor
        seek(c, 7.0)
        row = c.page.locator('#rp-table tr[data-sysid="1"]')
        assert row.locator("[data-field=pos]").inner_text() == ", ".join(f"{x:.2f}" for x in shown(c)[1])
        assert row.locator("[data-field=mode]").inner_text() == "Offboard"
        assert row.locator("[data-field=state]").inner_text() == "armed, active"
        assert 5.0 < float(row.locator("[data-field=speed]").inner_text()) < 9.0
        c.shot("20-replay.png", full=True)

        # play at 4x: the cursor runs at four times the clock's pace
        seek(c, 1.0)
        c.page.select_option("#rp-speed", "4")
        c.page.click("#rp-play")
        t0 = time.monotonic()
        c.page.wait_for_timeout(1500)
        c.page.click("#rp-play")  # pause
        elapsed = time.monotonic() - t0
        moved = cursor(c) - 1.0
        print(f"played at 4x for {elapsed:.2f} s: the cursor moved {moved:.2f} s")
        # the page plays from a click's arrival to the next's, which Playwright's round trips put up to a quarter of a
        # second either side of the clock here (a busy machine); the slider holds the cursor to its 0.1 s step
        assert 4.0 * (elapsed - 0.25) - 0.05 <= moved <= 4.0 * (elapsed + 0.25) + 0.05
        paused = cursor(c)
        c.page.wait_for_timeout(500)
        assert cursor(c) == paused

        # an event's button moves the cursor to it: the station's abort, from its mission.log
        button = c.page.locator("#rp-events button[data-kind=mission]").last
        assert "mission aborted" in button.inner_text()
        button.focus()
        c.page.keyboard.press("Enter")
        target = float(button.get_attribute("data-t"))
        assert abs(target - min(13.5 - (start - _first_record(tlog)), duration)) < 0.02
        c.page.wait_for_function("(t) => Math.abs(Number(document.getElementById('rp-slider').value) - t) < 0.06",
                                 arg=target)  # the slider's own step is the samples' 0.1 s
        # the keyboard: the slider steps by one sample per arrow key
        c.page.focus("#rp-slider")
        seek(c, 5.0)
        c.page.keyboard.press("ArrowRight")
        assert cursor(c) == pytest.approx(5.1, abs=1e-6)
        assert c.errors == []
    finally:
        c.close()


def _first_record(tlog: Path) -> float:
    from gcs.logs.tlog import read_tlog

    return read_tlog(tlog).records[0][0]


def test_a_tlog_from_elsewhere_replays_from_the_file_picker(browser, station, tmp_path):
    server, _, _ = station
    path = tmp_path / "qgc.tlog"
    foreign_tlog(path)
    c = Console(browser, server.url.removesuffix("/api/v1") + "/")
    try:
        c.page.wait_for_selector("#link-status.ok", timeout=15_000)
        bad = tmp_path / "notes.tlog"
        bad.write_text("not a log\n" * 20)
        c.page.set_input_files("#tlog-file", str(bad))
        c.page.wait_for_selector("#rp-error:not([hidden])", timeout=15_000)
        assert c.page.inner_text("#rp-error").startswith("cannot replay notes.tlog: not a .tlog")
        c.page.set_input_files("#tlog-file", str(path))
        c.page.wait_for_selector("#replay:not([hidden]) #rp-table tbody tr", timeout=30_000)
        assert c.page.inner_text("#rp-title") == "qgc.tlog" and c.page.is_hidden("#rp-error")
        assert c.page.locator("#rp-table tbody tr").count() == 2
        kinds = c.page.eval_on_selector_all("#rp-events button", "(bs) => bs.map((b) => b.dataset.kind)")
        assert kinds.count("takeoff") == 2 and kinds.count("landing") == 2 and kinds.count("arming") >= 2, kinds
        start = float(c.page.get_attribute("#replay", "data-start-wall"))
        log = world_positions(path)  # the first home's local origin: the replay's frame for a log from elsewhere
        duration = float(c.page.get_attribute("#rp-slider", "max"))
        worst, climbed = 0.0, 0.0
        for t in np.linspace(0.5, duration - 0.5, 6):
            seek(c, round(float(t), 1))
            for sysid, pos in shown(c).items():
                times, enu = log[sysid]
                expected = np.array([np.interp(start + cursor(c), times, enu[:, i]) for i in range(3)])
                worst = max(worst, float(np.abs(pos - expected).max()))
                climbed = max(climbed, float(pos[2]))
        print(f"a .tlog from elsewhere: at most {worst:.3f} m from its own reports, {climbed:.1f} m up at most")
        assert worst <= TOLERANCE and climbed > 1.0  # it flew
        c.shot("21-replay-foreign.png", full=True)
        assert all("422" in e for e in c.errors) and len(c.errors) == 1, c.errors  # the bad file's refusal alone
    finally:
        c.close()
