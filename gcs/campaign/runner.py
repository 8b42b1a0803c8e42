"""Running a campaign: skip what its folder already holds, spread the rest, store each result as it lands, report.

The campaign's folder (default ``out/campaigns/NAME``) holds the document as last run
(``campaign.yaml``), the results table (``results.sqlite``), each kept recording
(``recordings/KEY/``) or trained model (``models/KEY/``), and the report. Run the same command
again, after a Ctrl-C or a crash, and only the tasks without a result run.
"""

from __future__ import annotations

import math
import shutil
import sys
from collections import Counter
from pathlib import Path

from gcs.campaign.document import Task, find_campaign, load_campaign
from gcs.campaign.engine import engine as make_engine
from gcs.campaign.report import plot_worst, why_not, worst_order, write_report
from gcs.campaign.results import Results
from gcs.core.progress import progress_bar

OUT = Path("out/campaigns")


def keep_files(out: Path, task: Task, result: dict) -> str | None:
    """A task's files into its folder of the campaign (recordings/KEY or models/KEY); that folder, relative."""
    if not result["files"]:
        return None
    folder = Path("recordings" if task.params["kind"] == "mission" else "models") / task.key
    shutil.rmtree(out / folder, ignore_errors=True)
    (out / folder).mkdir(parents=True)
    for name, data in result["files"].items():
        (out / folder / Path(name).name).write_bytes(data)
    return str(folder)


def run_tasks(tasks: list[Task], results: Results, out: Path, engine, name: str, progress: bool = True) -> None:
    """Run ``tasks`` on ``engine``, storing each result as it arrives, counting the outcomes on the progress bar."""
    seen = Counter()
    with progress_bar(sys.stdout, total=len(tasks), desc=name, unit="task", disable=not progress,
                      smoothing=0.1) as bar:
        for task, result in engine.run(tasks):
            results.add(task, result, keep_files(out, task, result))
            seen["passed" if result["passed"] else result["status"] if result["status"] in ("failed", "lost")
                 else "not passed"] += 1
            bar.update()
            bar.set_postfix_str(", ".join(f"{k} {v}" for k, v in sorted(seen.items())), refresh=False)


def worst_rows(campaign, rows: list[dict]) -> list[dict]:
    """The campaign's ``worst`` tasks of its ``rows``, worst first."""
    done = [r for r in rows if r["status"] != "lost"]
    return sorted(done, key=lambda r: worst_order(campaign.kind, r))[:campaign.worst]


def _number(value) -> float:
    return math.nan if value is None else float(value)


def worst_entries(campaign, rows: list[dict], out: Path) -> list[dict]:
    """What the report says of each worst task: a title, the command that replays it, its plot."""
    found = []
    for rank, row in enumerate(rows, 1):
        entry = {"key": row["key"], "passed": bool(row["passed"]), "status": row["status"], "reason": row["reason"]}
        folder = row["recording"] and out / row["recording"]
        if campaign.kind == "training":
            entry |= {"title": f"{row['vehicle_type']} {row['network']} seed {row['seed']}: rollout error "
                      f"{_number(row.get('rollout_mae_m')):.3f} m", "command": f"model in {folder}"
                      if folder else f"failed: {row['reason']}"}
        elif folder:
            entry |= {"title": f"{row['map_name']}, {row['method']}, {row['wind']}, seed {row['seed']}: "
                      + (f"not passed: {why_not(row)}" if not row["passed"] else "passed")
                      + f"; clearance {_number(row.get('min_obstacle_clearance_m')):.2f} m, vehicles "
                      f"{_number(row.get('min_vehicle_distance_m')):.2f} m apart",
                      "recording": str(folder), "command": f"gcs replay {folder} --plot {folder / 'replay.png'}",
                      "plot": f"worst/{rank}-{row['key']}.png"}
            plot_worst(row, folder, out / entry["plot"])
        else:
            entry |= {"title": f"{row['map_name']}, {row['method']}, {row['wind']}, seed {row['seed']}",
                      "command": f"failed before it flew: {row['reason']}"}
        found.append(entry)
    return found


def run_campaign(document: Path, out: Path | None = None, address: str | None = None, workers: int | None = None,
                 engine: str | None = None, progress: bool = True) -> dict:
    """Run the campaign ``document`` to its end and write its report; the report's figures."""
    campaign, tasks = load_campaign(document)
    out = out or OUT / campaign.name
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "campaign.yaml").exists() or not (out / "campaign.yaml").samefile(find_campaign(document)):
        shutil.copyfile(find_campaign(document), out / "campaign.yaml")
    results = Results(out / "results.sqlite")
    runner = None
    try:
        finished = results.finished()
        todo = [t for t in tasks if t.key not in finished]
        noun = "missions" if campaign.kind == "missions" else "trainings"
        print(f"campaign {campaign.name}: {len(tasks)} {noun}, {len(tasks) - len(todo)} already done in "
              f"{out}, {len(todo)} to run", flush=True)
        if todo:
            runner = _start(engine, address, workers)
            run_tasks(todo, results, out, runner, campaign.name, progress)
        keys = [t.key for t in tasks]
        rows = results.rows(keys)
        worst = worst_rows(campaign, rows)
        by_key = {t.key: t for t in tasks}
        unrecorded = [Task(r["key"], by_key[r["key"]].params | {"record": "all"}) for r in worst
                      if campaign.kind == "missions" and r["recording"] is None and r["status"] != "failed"]
        if unrecorded:  # flown again as their workers flew them, now keeping their recordings
            runner = runner or _start(engine, address, workers)
            run_tasks(unrecorded, results, out, runner, "recording the worst", progress)
            rows = results.rows(keys)
            worst = worst_rows(campaign, rows)
        return write_report(campaign.kind, campaign.name, rows, out, worst_entries(campaign, worst, out), len(tasks))
    finally:
        if runner is not None:
            runner.close()
        results.close()


def _start(engine: str | None, address: str | None, workers: int | None):
    runner = make_engine(engine, address, workers)
    where = (f"the Ray cluster at {address}" if address else "a local Ray instance") if runner.name == "ray" \
        else "this machine's processes"
    nodes = runner.nodes()
    print(f"on {where}: {runner.slots()} workers" + (f" on {len(nodes)} node{'s' * (len(nodes) > 1)}" if nodes else ""),
          flush=True)
    return runner
