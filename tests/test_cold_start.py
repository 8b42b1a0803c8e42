"""The kernels compile once, visibly, into one cache: the first process that needs them compiles while the others
wait for it, and a later process flies a scenario, predictors and a fleet that ``gcs warmup`` never flew without
compiling anything."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.core.processes import SERVING, sim_bridge_command
from gcs.core.settings import PAPER_FLEET

from .conftest import free_port_block

pytestmark = pytest.mark.subprocess

BIN = Path(sys.executable).parent
FLIGHT = r"""
import json, sys
import numpy as np
import numba
from gcs.cli import main
from gcs.core.settings import CONFIGS
from gcs.core.vehicle_types import load_vehicle_types
from gcs.vehicle.disturbance import Disturbances
from gcs.vehicle.simulation import Fleet

light = str(CONFIGS / "wind" / "light.yaml")
for predictor in ("cnn_lstm_stream", "physics", "mass_point"):
    main(["plan", "pocket", "--predictor", predictor, "--time-limit", "4", "--wind", light])
types = load_vehicle_types()
fleet_types = [types["px4_sih_quadx"], types["px4_sih_heavy"], types["quad_b"]]
starts = np.array([[0.0, 0.0, 3.0], [4.0, 1.0, 3.0], [8.0, 2.0, 3.0]])
Fleet(fleet_types, Fleet.hovering_at(starts), Disturbances.load(light)).run(np.repeat(starts[None] + 1.0, 50, axis=0))
kernels = {f"{m.__name__}.{name}": d for m in list(sys.modules.values()) if m and m.__name__.startswith("gcs.")
           for name, d in vars(m).items() if isinstance(d, numba.core.registry.CPUDispatcher)}
print(json.dumps({"misses": {k: sum(d.stats.cache_misses.values()) for k, d in kernels.items()},
                  "hits": {k: sum(d.stats.cache_hits.values()) for k, d in kernels.items()},
                  "signatures": {k: len(d.signatures) for k, d in kernels.items()}}))
"""


def test_three_processes_compile_once_and_a_new_flight_compiles_nothing(tmp_path):
    """Two `gcs warmup` and a `sim-bridge run` start together on an empty cache: each kernel group is compiled by
    one of them, the others wait for it, and the fleet says it serves only after its kernels are ready."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    fleet = [*sim_bridge_command(), "run", str(PAPER_FLEET), "--base-port", str(free_port_block(4)),
             "--duration", "0.5"]
    processes = [subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for command in ([BIN / "gcs", "warmup"], [BIN / "gcs", "warmup"], fleet)]
    outputs = [p.communicate(timeout=900) for p in processes]
    assert [p.returncode for p in processes] == [0, 0, 0], outputs
    said = "".join(err for _, err in outputs)
    # each group compiled by one process (the vehicle's maybe in a second process of a `gcs warmup`), which says so
    # with its estimate and then how long it took
    for group in ("vehicle", "planner"):
        assert said.count(f"compiled the {group} kernels in ") == 1, said
        assert f"compiling the {group} kernels (first run only, about " in said, said
    assert "another process is compiling the kernels" in said, said
    assert "\r" not in said  # a pipe gets whole lines
    served = outputs[2][0]
    assert served.count(SERVING) == 1 and "sim-bridge: stopped at t=0.50 s" in served, served

    again = subprocess.run([BIN / "gcs", "warmup"], env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "the kernels are compiled" in again.stdout and "compiling" not in again.stderr

    flown = subprocess.run([sys.executable, "-c", FLIGHT], env=env, capture_output=True, text=True, timeout=600)
    assert flown.returncode == 0, flown.stderr
    stats = json.loads(flown.stdout.splitlines()[-1])
    assert {k: n for k, n in stats["misses"].items() if n} == {}
    assert {k: n for k, n in stats["signatures"].items() if n > 1} == {}  # one compile per kernel, no second type
    loaded = {k for k, n in stats["hits"].items() if n}
    for kernel in ("gcs.planning.apf._paths", "gcs.vehicle.simulation._run_chunk", "gcs.vehicle.controller.control",
                   "gcs.prediction.predictors._mass_points", "gcs.planning.guide._dijkstra"):
        assert kernel in loaded, sorted(loaded)
