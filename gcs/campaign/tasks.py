"""One campaign task, run where a worker is: a mission flown through the mission loop, or a predictor trained.

:func:`run_task` never raises for what the task itself does wrong (an invalid combination, a
mission that never flew, a training that diverged): that is a result, kept with its reason. What
it returns travels back to the campaign's driver, so it holds the files it made as bytes (a
recording, a model): a cluster's nodes need no folder in common with the driver.
"""

from __future__ import annotations

import math
import socket
import tempfile
import time
import traceback
from pathlib import Path

import yaml

FLIGHT_TIMING = ("compute_time_s", "realtime_ratio", "planning_cycle_ms", "planning_cycle_cpu_ms", "planner_ready_s",
                 "late_cycles")  # measurements of the machine a mission ran on, not of the flight


def passed(m: dict) -> bool:
    """A mission passes when it reached its target (which a collision never does) and no vehicle came nearer an
    obstacle than the safety distance."""
    return bool(m.get("reached_target") and not m.get("collision") and not m.get("under_safety_distance"))


def mission_scenario(params: dict):
    """The scenario a mission task flies: its map, with the task's formation, types, method, predictor and seed."""
    from gcs.core.scenario import parse_scenario
    from gcs.planning.map_suite import suite_map
    from gcs.planning.random_fields import random_field

    source = params["map"]
    if "map_class" in source:
        base = suite_map(source["map_class"], source["seed"])
    elif "random_field" in source:
        base = random_field(source["random_field"], source["size"], source["cylinders"])
    else:
        base = parse_scenario(source["scenario"])
    doc = base.model_dump(mode="json")
    vehicles = doc["formation"]["vehicles"]
    for what, values in (("offset", params["offsets"]), ("type", params["types"])):
        if values is not None:
            if len(values) != len(vehicles):
                raise ValueError(f"{len(values)} {what}s for the {len(vehicles)} vehicles of {base.name}")
            for vehicle, value in zip(vehicles, values, strict=True):
                vehicle[what] = value
    planner = doc["planner"] | {"method": params["method"]}
    planner["mopso"] = planner["mopso"] | {"seed": planner["mopso"]["seed"] + params["seed"]}
    if params["predictor"] is not None:
        planner["predictor"] = params["predictor"]
    if params["time_limit"] is not None:
        planner["time_limit"] = params["time_limit"]
    return parse_scenario(doc | {"planner": planner}, source=f"{base.name} as the campaign flies it")


def _single_threaded() -> None:
    """One core per task: the same result whatever the number of workers, and no task slowing its neighbours."""
    import torch

    torch.set_num_threads(1)


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def fly_mission(params: dict) -> dict:
    """Fly one mission task; its Table 6 metrics, outcome and (where the task asks) its recording's files."""
    from gcs.mission import recordings

    scenario = mission_scenario(params)
    with tempfile.TemporaryDirectory(prefix="gcs-campaign-") as scratch:
        scratch = Path(scratch)
        options = {"path": params["flight"]}
        if params["disturbances"] is not None:
            wind = scratch / "wind.yaml"
            wind.write_text(yaml.safe_dump(params["disturbances"]))
            options["wind"] = str(wind)
        work = scratch / "work" if params["flight"] == "mavlink" else None
        flown = recordings.fly(scenario, options, work)
        m = flown.mission.metrics
        out = {"status": m["state"], "reason": m["reason"], "passed": passed(m), "metrics": m, "files": {}}
        if params["record"] == "all" or (params["record"] == "failed" and not out["passed"]):
            folder = scratch / "recording"
            if "wind" in options:  # kept beside it, so that the recording re-flies in the same wind
                folder.mkdir()
                Path(options["wind"]).rename(folder / "wind.yaml")
                options["wind"] = "wind.yaml"
            recordings.write_recording(flown, scenario, folder, options, work=work)
            out["files"] = _files(scratch / "recording")
        return out


def train_predictor(params: dict) -> dict:
    """Fly a type's training data, train one network on it and evaluate it on held-out flights."""
    from gcs.core.methods import model_file
    from gcs.core.vehicle_types import load_vehicle_types
    from gcs.prediction.cli import TEST_SEED
    from gcs.prediction.datagen import generate
    from gcs.prediction.evaluation import evaluate
    from gcs.prediction.predictors import load_predictor
    from gcs.prediction.training import TrainingSettings, train
    from gcs.vehicle.disturbance import Disturbances

    vehicle_type = load_vehicle_types()[params["vehicle_type"]]
    d = params["data"]
    wind = Disturbances.model_validate(d["disturbances"]) if d["disturbances"] else Disturbances()
    levels = tuple(d["wind_levels"])
    data = generate(vehicle_type, d["trajectories"], d["duration"], params["seed"], wind, levels, progress=False)
    model = train(params["network"], data, vehicle_type, TrainingSettings(**params["settings"], seed=params["seed"]),
                  progress=False, log=lambda *_: None)
    held_out = generate(vehicle_type, max(4, d["trajectories"] // 4), d["duration"], TEST_SEED + params["seed"],
                        wind, levels, dither=0.0, progress=False)
    with tempfile.TemporaryDirectory(prefix="gcs-campaign-") as scratch:
        path = model.save(Path(scratch) / model_file(params["network"], vehicle_type.name))
        predictor = load_predictor(params["network"], [vehicle_type], Path(scratch))
        table = evaluate({params["network"]: predictor}, vehicle_type, held_out, seed=params["seed"],
                         progress=False)[params["network"]]
        files = {path.name: path.read_bytes()}
    loop = table["closed_loop"]
    t = model.training
    metrics = {"parameters": t["parameters"], "epochs_run": t["epochs_run"], "training_s": t["seconds"],
               "best_validation_loss": t["best_validation_loss"], "rollout_mae_m": loop["mae_m"],
               "rollout_final_error_m": loop["final_error_mean_m"], "rollout_max_error_m": loop["max_error_m"],
               "rollouts_diverged": loop["diverged"]}
    ok = loop["diverged"] == 0 and math.isfinite(loop["mae_m"])
    return {"status": "trained", "reason": None if ok else f"{loop['diverged']} of {loop['rollouts']} rollouts "
            "diverged", "passed": ok, "metrics": metrics, "files": files}


def run_task(params: dict) -> dict:
    """Run one task; whatever it gives (or the error that stopped it) and where and how long it ran."""
    _single_threaded()
    began = time.perf_counter()
    try:
        out = (fly_mission if params["kind"] == "mission" else train_predictor)(params)
    except Exception as exc:  # the task's own failure is its result: kept with its reason, never lost
        out = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}", "passed": False, "metrics": {},
               "files": {}, "traceback": traceback.format_exc(limit=-3)}
    return out | {"seconds": time.perf_counter() - began, "host": socket.gethostname(), "node": _node()}


def _node() -> str:
    """The Ray node that ran the task ('' outside Ray)."""
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""
    except ImportError:
        return ""
