"""Campaigns flown for real (gcs.campaign): the same results on 1 and 2 workers, with Ray and without; results
that survive a Ctrl-C, a killed worker process and a stopped Ray node; the report a user opens.

Every mission here is MOPSO over mass points on a door map (3-5 s of flight on virtual time each), so that a
test flies a handful of whole missions in well under a minute of processor time.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time

import pandas as pd
import pytest
import yaml

from gcs.campaign.document import load_campaign
from gcs.campaign.engine import ProcessEngine, RayEngine
from gcs.campaign.results import flight_columns
from gcs.campaign.runner import run_campaign
from gcs.cli import main

pytestmark = pytest.mark.subprocess
DOORS = {"name": "doors", "scenarios": [{"map_class": "door", "seeds": 2}], "winds": ["calm", "gusty"],
         "methods": ["mass-point"], "worst": 2}


def document(tmp_path, **fields):
    path = tmp_path / f"{fields.get('name', 'doors')}.yaml"
    path.write_text(yaml.safe_dump(DOORS | fields))
    return path


def table(folder) -> dict[str, dict]:
    db = sqlite3.connect(folder / "results.sqlite")
    cursor = db.execute("SELECT * FROM results")
    names = [d[0] for d in cursor.description]
    rows = {r[0]: dict(zip(names, r, strict=True)) for r in cursor}
    db.close()
    return rows


def test_one_worker_two_workers_and_the_fallback_without_ray_fly_every_mission_the_same(tmp_path):
    doc = document(tmp_path)
    runs = {}
    for name, engine, workers in (("ray-1", "ray", 1), ("ray-2", "ray", 2), ("processes-2", "processes", 2)):
        summary = run_campaign(doc, tmp_path / name, workers=workers, engine=engine, progress=False)
        assert summary["done"] == summary["tasks"] == 4
        runs[name] = {k: flight_columns(r) for k, r in table(tmp_path / name).items()}
    first = runs["ray-1"]
    assert len(first) == 4 and all(r["status"] == "completed" for r in first.values())
    assert all(isinstance(r["min_obstacle_clearance_m"], float) for r in first.values())
    for name in ("ray-2", "processes-2"):
        assert runs[name] == first, name  # bit for bit: every column a flight decides
    assert len({r["node"] for r in table(tmp_path / "ray-2").values()}) == 1  # one local node, two workers on it


def test_the_report_opens_as_html_csv_and_plots_and_its_worst_missions_replay(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["campaign", str(document(tmp_path)), "--out", str(out), "--engine", "processes", "--workers",
                 "2", "--quiet"]) == 0
    rows = table(out)
    frame = pd.read_csv(out / "results.csv")
    assert len(frame) == 4 and set(frame["key"]) == set(rows)
    assert frame["min_obstacle_clearance_m"].tolist() == pytest.approx(
        [rows[k]["min_obstacle_clearance_m"] for k in frame["key"]], abs=1e-12)
    assert len(pd.read_sql_table("results", f"sqlite:///{out / 'results.sqlite'}")) == 4
    page = (out / "index.html").read_text()
    assert "Pass rates by class and method" in page and "door" in page and "Student" in page
    for plot in ("pass_rates.png", "distributions.png"):
        assert (out / plot).stat().st_size > 10_000
    report = yaml.safe_load((out / "report.json").read_text())
    assert report["pass_rates"][0]["n"] == 4 and len(report["worst"]) == 2
    worst = report["worst"][0]
    assert (out / worst["plot"]).is_file()
    assert worst["key"] == min(rows.values(), key=lambda r: (r["passed"], r["min_obstacle_clearance_m"]))["key"]
    capsys.readouterr()
    assert main(["replay", worst["recording"]]) == 0
    replayed = capsys.readouterr().out
    clearance = float(replayed.split("min_obstacle_clearance_m")[1].split()[0])
    # the recording keeps 20 Hz of the 100 Hz flight: at 4-8 m/s a sample is 0.2-0.4 m of path, and the least
    # clearance between samples is missed by at most about a centimetre where the path runs along a wall
    assert clearance == pytest.approx(rows[worst["key"]]["min_obstacle_clearance_m"], abs=0.05)


def _stored(folder) -> int:
    try:
        return len(table(folder))
    except sqlite3.OperationalError:  # the table does not exist yet
        return 0


def test_ctrl_c_and_the_same_command_again_finish_the_campaign_without_repeating_a_finished_mission(tmp_path):
    doc, out = document(tmp_path, scenarios=[{"map_class": "door", "seeds": 3}]), tmp_path / "out"
    command = [sys.executable, "-m", "gcs", "campaign", str(doc), "--out", str(out), "--workers", "1", "--quiet"]
    first = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)
    deadline = time.monotonic() + 240
    while _stored(out) < 2 and time.monotonic() < deadline and first.poll() is None:
        time.sleep(0.5)
    assert first.poll() is None, first.communicate()[0]
    os.killpg(first.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole foreground group
    log = first.communicate(timeout=120)[0]
    assert first.returncode == 130, log
    assert "the same command again runs the rest" in log
    before = table(out)
    assert 2 <= len(before) < 6
    again = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"6 missions, {len(before)} already done" in again.stdout
    after = table(out)
    assert len(after) == 6
    for key, row in before.items():  # not flown again: the row stored before the Ctrl-C is the row now
        assert after[key]["stored_at"] == row["stored_at"] and after[key]["seconds"] == row["seconds"]


def test_a_worker_process_killed_mid_campaign_loses_no_mission(tmp_path):
    _, tasks = load_campaign(document(tmp_path))
    engine, results = ProcessEngine(2), []
    for task, result in engine.run(tasks):
        if not results:  # the pool's other worker is still flying: kill every worker process of the pool
            for child in multiprocessing.active_children():
                os.kill(child.pid, signal.SIGKILL)
        results.append((task.key, result))
    assert sorted(k for k, _ in results) == sorted(t.key for t in tasks)
    assert all(r["status"] == "completed" for _, r in results)


def test_a_ray_node_stopped_mid_campaign_loses_no_mission_and_its_tasks_run_on_the_other(tmp_path):
    from ray.cluster_utils import Cluster

    _, tasks = load_campaign(document(tmp_path, scenarios=[{"map_class": "door", "seeds": 3}]))
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    second = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    engine = RayEngine(address=cluster.address)
    try:
        assert engine.slots() == 2 and len(engine.nodes()) == 2
        results, stopped = [], threading.Event()
        for task, result in engine.run(tasks):
            results.append((task.key, result))
            if not stopped.is_set():
                cluster.remove_node(second)  # its raylet and workers die: what ran there is run again
                stopped.set()
        nodes = {r["node"] for _, r in results}
        assert sorted(k for k, _ in results) == sorted(t.key for t in tasks)
        assert all(r["status"] == "completed" for _, r in results), [r["reason"] for _, r in results]
        assert len(engine.nodes()) == 1 and engine.nodes()[0] in nodes  # the rest ran on the head
    finally:
        engine.close()
        cluster.shutdown()


@pytest.mark.slow
def test_a_training_campaign_trains_and_evaluates_a_model_per_type_and_keeps_it(tmp_path):
    doc = tmp_path / "train.yaml"
    doc.write_text(yaml.safe_dump({
        "name": "train", "kind": "training", "vehicle_types": ["quad_a", "quad_b"], "networks": ["fc"],
        "data": {"trajectories": 4, "duration": 11.0, "wind_levels": [0.0, 1.0]},
        "settings": [{"epochs": 1, "samples_per_epoch": 2000}]}))
    summary = run_campaign(doc, tmp_path / "out", workers=2, engine="processes", progress=False)
    rows = table(tmp_path / "out")
    assert summary["done"] == 2 and {r["vehicle_type"] for r in rows.values()} == {"quad_a", "quad_b"}
    from gcs.core.vehicle_types import load_vehicle_types
    from gcs.prediction.modelfile import load_model

    for row in rows.values():
        assert row["status"] == "trained" and row["epochs_run"] == 1 and row["rollout_mae_m"] > 0
        model, = (tmp_path / "out" / row["recording"]).iterdir()
        assert model.name == f"{row['vehicle_type']}_fc.pt"
        assert load_model(model, load_vehicle_types()[row["vehicle_type"]]).architecture == "fc"


def test_a_campaign_flies_the_whole_station_over_mavlink_and_keeps_a_failure_with_its_reason(tmp_path, capsys):
    from gcs.planning.random_fields import PAPER_OFFSETS

    doc = document(tmp_path, scenarios=[{"map_class": "door", "seeds": 1}], winds=["calm"], flight="mavlink",
                   formations=[{"name": "paper", "offsets": PAPER_OFFSETS},
                               {"name": "three", "offsets": PAPER_OFFSETS[:3]}])
    out = tmp_path / "out"
    summary = run_campaign(doc, out, workers=2, engine="processes", progress=False)
    rows = {r["formation"]: r for r in table(out).values()}
    assert summary["done"] == 2 and summary["passed"] == 1
    assert rows["paper"]["status"] == "completed" and rows["paper"]["flight"] == "mavlink"
    assert rows["three"]["status"] == "failed"
    assert "3 offsets for the 4 vehicles of door-0" in rows["three"]["reason"]
    assert "3 offsets for the 4 vehicles" in (out / "index.html").read_text()  # the report lists it, and why
    failure, = yaml.safe_load((out / "report.json").read_text())["failures"]
    assert failure["status"] == "failed" and "3 offsets" in failure["why"]
    folder = out / rows["paper"]["recording"]
    assert (folder / "flight.tlog.gz").is_file()  # the station's own .tlog, cut down as gcs record keeps it
    capsys.readouterr()
    assert main(["replay", str(folder)]) == 0
    assert "offboard flight of" in capsys.readouterr().out
    run_campaign(doc, out, engine="processes", progress=False)  # a failure is a result: not flown again
    assert "2 missions, 2 already done" in capsys.readouterr().out
