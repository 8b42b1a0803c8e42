"""`sim-bridge run` as a process: where each vehicle talks, PX4's port convention, clean shutdown on
SIGINT/SIGTERM; fleet files with mistakes fail with the field named."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys

import pytest
import yaml

from sim_bridge.cli import main

from .conftest import GroundStation, free_port_block


@pytest.mark.realtime
@pytest.mark.subprocess
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_run_serves_the_paper_fleet_on_px4_ports_and_stops_cleanly(sig):
    base = free_port_block(4)
    stations = [GroundStation(base + i) for i in range(4)]  # vehicle i sends to base + i, as PX4 SITL does
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "run", "configs/fleets/paper4.yaml",
                             "--base-port", str(base), "--speed", "2", "--duration", "600"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=os.environ | {"PYTHONUNBUFFERED": "1"})
    try:
        for i, gs in enumerate(stations):
            hb = gs.wait("HEARTBEAT", i + 1, timeout=60)
            assert (hb.autopilot, hb.type) == (12, 2)
            assert gs.every("HEARTBEAT", None) == gs.every("HEARTBEAT", i + 1)  # only its own vehicle
        assert stations[1].command(2, 400, 1.0).result == 1  # it answers (pre-arm takes 5 s in paper4.yaml)
    finally:
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=20)
        for gs in stations:
            gs.close()
    assert proc.returncode == 0, out
    lines = out.splitlines()
    assert lines[0] == "sim-bridge: fleet 'paper4', 4 vehicles, speed 2x"
    assert lines[1].startswith("sim-bridge: ports per_vehicle: each vehicle on its own socket")
    for i in range(4):
        assert f"127.0.0.1:{base + i}" in lines[3 + i] and lines[3 + i].split()[0] == str(i + 1)
    assert lines[-1].startswith("sim-bridge: stopped at t=")
    for i in range(4):  # every socket was released
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", base + i))


@pytest.mark.parametrize(("doc", "field"), [
    ({"name": "x", "vehicles": [], "bogus": 1}, "bogus: Extra inputs are not permitted"),
    ({"name": "x", "vehicles": [{"sysid": 0, "type": "quad_a", "spawn": [0, 0, 0]}]}, "vehicles.0.sysid"),
    ({"name": "x", "vehicles": [{"sysid": 1, "type": "quad_a", "spawn": [0, 0, 0]},
                                {"sysid": 1, "type": "quad_b", "spawn": [3, 0, 0]}]}, "vehicles.1.sysid"),
    ({"name": "x", "vehicles": [{"sysid": 1, "type": "quad_z", "spawn": [0, 0, 0]}]}, "vehicles.0.type"),
    ({"name": "x", "telemetry": {"ATTITUDES": 5}, "vehicles": []}, "telemetry.ATTITUDES"),
    ({"name": "x", "params": {"COM_OF_LOSS": 5}, "vehicles": []}, "params.COM_OF_LOSS"),
    ({"name": "x", "faults": {"loss": 2}, "vehicles": []}, "faults.loss"),
    ({"name": "x"}, "vehicles: needed when no scenario gives the formation"),
    ({"name": "x", "ports": "one", "vehicles": []}, "ports: Input should be 'per_vehicle' or 'shared'"),
    ({"name": "x", "listen_port": 80, "vehicles": []}, "listen_port: Input should be greater than or equal to 1024"),
    ({"name": "x", "base_port": 65534, "vehicles": [{"sysid": k + 1, "type": "quad_a", "spawn": [3 * k, 0, 0]}
                                                     for k in range(4)]}, "base_port: 65534 + 4 vehicles passes"),
])
def test_bad_fleet_files_name_the_field(tmp_path, doc, field):
    path = tmp_path / "fleet.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(SystemExit) as exc:
        main(["run", str(path)])
    # what the fleet itself checks (the types, the ports its vehicles take) names the field, not the file
    assert str(path) in str(exc.value) or field.startswith(("vehicles.0.type", "base_port"))
    assert field in str(exc.value)


def test_battery_charges_from_the_command_line_set_the_fleet_or_one_vehicle_and_refuse_what_is_not_one():
    import argparse

    from sim_bridge.cli import charge, with_charges
    from sim_bridge.fleet import FleetConfig, FleetConfigError

    config = FleetConfig.model_validate({"name": "x", "vehicles": [
        {"sysid": 1, "type": "quad_a", "spawn": [0, 0, 0]}, {"sysid": 2, "type": "quad_b", "spawn": [3, 0, 0]}]})
    both = with_charges(config, [charge("60"), charge("2=25")])
    assert both.battery == 60.0 and [v.battery for v in both.vehicles] == [None, 25.0]
    with pytest.raises(FleetConfigError, match="the fleet has no vehicle 7 \\(its sysids: 1, 2\\)"):
        with_charges(config, [charge("7=20")])
    for bad, words in (("0", "above 0 and at most 100"), ("101", "above 0 and at most 100"),
                       ("a=3", "expected PCT or SYSID=PCT")):
        with pytest.raises(argparse.ArgumentTypeError, match=words):
            charge(bad)
