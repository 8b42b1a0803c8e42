"""A runs folder that fails under a mission: a disk that fills in flight, and a folder that is read-only. The flight
goes on and completes; the recording stops with its error in the operational log and in the mission's JSON; what
was written reads to its end.

Each flight runs the whole station (in-memory MAVLink hub, mission manager, SQLite store outside the runs folder)
against a ``sim_bridge`` fleet of 4 vehicles on virtual time (testbed.virtual.VirtualRig). The runs folder is a real
tmpfs of its own (a mount: these tests need root, and are skipped without it). Linux refuses to remount a file system
read-only while a file on it is open for writing (EBUSY), so the read-only folder is read-only from the start: no
file of the mission can be made at all.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import subprocess
from pathlib import Path

import pytest

from gcs.core import clock
from gcs.core.scenario import parse_scenario
from gcs.logs.tlog import parse_tlog, read_tlog
from gcs.mission.flight_paths import run_mission
from gcs.mission.snapshot import State
from testbed.virtual import VirtualRig

CYCLE = 0.04  # s of planner compute charged per cycle, as tests/test_battery_mission.py charges
DOCUMENT = {"name": "open4", "map": {"min": [0, 0, 0], "max": [240, 50, 40], "resolution": 1.0}, "obstacles": [],
            "formation": {"leader_start": [10, 25, 5],
                          "shape": {"kind": "grid", "spacing": 3.0, "types": {"quad_a": 2, "quad_b": 2}}},
            "target": [210, 25, 5], "planner": {"method": "mass-point"}}
OPEN4 = parse_scenario(DOCUMENT)
FILL_AFTER = 5.0  # s of flight recorded before the disk fills
LEFT = 4096  # bytes left free when it fills: less than one write of the recorder's buffer (8 KiB)


@contextlib.contextmanager
def tmpfs(folder: Path, options: str):
    folder.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {mounted.stderr.decode().strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=True)


class Lines(logging.Handler):
    """Records at ERROR, as stderr gets them."""

    def __init__(self):
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@contextlib.contextmanager
def errors_logged():
    """The ERROR records of the ``gcs`` tree, at the level `gcs serve` logs by default (info: the mission's log gets
    its transitions)."""
    lines, tree = Lines(), logging.getLogger("gcs")
    level = tree.level
    tree.addHandler(lines)
    tree.setLevel(logging.INFO)
    try:
        yield lines.records
    finally:
        tree.removeHandler(lines)
        tree.setLevel(level)


def fill(folder: Path, left: int) -> None:
    """All but ``left`` bytes of the file system of ``folder`` taken by one file."""
    free = os.statvfs(folder)
    with open(folder / "filler", "wb") as f:
        f.write(b"\0" * (free.f_bavail * free.f_frsize - left))


async def fly(rig: VirtualRig, during) -> tuple[str, dict, dict, list]:
    """The mission flown to its stored end, ``during(rig, mission)`` awaited once it flies: (id, what GET showed
    after ``during``, the stored end, the API's answer for its flight.tlog: status and bytes)."""
    await rig.introduced()
    mission = await rig.manager.upload(DOCUMENT)
    await rig.manager.start(mission)
    ex = rig.manager.live[mission]
    flight = asyncio.get_running_loop().create_task(run_mission(ex, False))
    while ex.state != State.FLYING:
        await asyncio.sleep(0.05)
    seen = await during(rig, mission)
    await asyncio.wait_for(flight, 600)
    while rig.manager.store.get(mission)["state"] != "completed":  # its end stored after its recording closed
        await asyncio.sleep(0.1)
    async with rig.api() as api:
        r = await api.get(f"/api/v1/missions/{mission}/files/flight.tlog")
        shown = (await api.get(f"/api/v1/missions/{mission}")).json()
    return mission, seen, shown, [r.status_code, r.content]


def test_a_disk_that_fills_in_flight_stops_the_recording_and_the_flight_completes(tmp_path):
    async def during(rig, mission):
        await asyncio.sleep(FILL_AFTER)
        fill(rig.work / "runs", LEFT)
        for _ in range(100):  # a few buffers of records: within a second of flight
            shown = await rig.manager.get(mission)
            if shown["recording_error"]:
                return shown
            await asyncio.sleep(0.05)
        return shown

    async def main():
        async with VirtualRig(OPEN4, tmp_path, charge=lambda _: CYCLE, plots=False) as rig:
            return await fly(rig, during)

    with tmpfs(tmp_path / "runs", "size=4m"), errors_logged() as errors:
        mission, seen, shown, (status, served) = clock.run_virtual(main)
        tlog = read_tlog(tmp_path / "runs" / mission / "flight.tlog")
    # the flight went on to its target
    assert shown["state"] == "completed" and shown["result"]["reached_target"]
    # the recording stopped within a second of the fill, said in flight and stored with the mission's end
    assert "recording stopped after" in seen["recording_error"] and "No space left on device" in seen[
        "recording_error"]
    assert shown["recording_error"].startswith(seen["recording_error"])
    said = [r for r in errors if "No space left on device" in r.getMessage()]
    assert said and said[0].mission == mission and "flies on unrecorded" in said[0].getMessage()
    # what was written reads to its end: whole records, FILL_AFTER s of flight and more
    assert tlog.damage is None
    span = tlog.records[-1][0] - tlog.records[0][0]
    assert span > FILL_AFTER, span
    assert status == 200 and parse_tlog(served).damage is None and len(parse_tlog(served).records) == len(tlog.records)


def test_a_read_only_runs_folder_flies_the_mission_unrecorded_and_says_why(tmp_path):
    async def during(rig, mission):
        return await rig.manager.get(mission)

    async def main():
        async with VirtualRig(OPEN4, tmp_path, charge=lambda _: CYCLE, plots=False) as rig:
            return await fly(rig, during)

    with tmpfs(tmp_path / "runs", "size=1m,ro"), errors_logged() as errors:
        mission, seen, shown, (status, served) = clock.run_virtual(main)
        assert not (tmp_path / "runs" / mission).exists()
    assert shown["state"] == "completed" and shown["result"]["reached_target"]
    assert "cannot be written: Read-only file system" in seen["recording_error"]
    assert shown["recording"] is None and "Read-only file system" in shown["recording_error"]
    # said once for the .tlog, once for the mission's log (its folder could not be made: "No such file")
    said = sorted(r.getMessage().split(":")[0] for r in errors if r.mission == mission)
    assert said == [f"mission {mission}", "mission log stopped"], said
    assert status == 404 and b"Read-only file system" in served
