"""A campaign's results: one SQLite table, a row a task, written the moment each result arrives.

``results.sqlite`` in the campaign's folder, table ``results``: the task's parameters, its
outcome (``status``, ``reason``, ``passed``), every scalar of its metrics as a column of its own
(a distribution such as ``planning_cycle_ms`` as ``planning_cycle_ms_p50``/``_p95``/``_max``), and
where it ran. Each row is committed alone, so a campaign stopped anywhere keeps everything that
finished; a rerun skips every key with a final row (all but ``lost``). Read it with pandas:
``pandas.read_sql_table("results", "sqlite:///out/campaigns/NAME/results.sqlite")``.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from gcs.campaign.document import Task
from gcs.campaign.tasks import FLIGHT_TIMING

TABLE = "results"
RETRY = ("lost",)  # statuses a rerun runs again: the worker died, not the task
RUN_INFO = ("seconds", "host", "node", "stored_at", "recording", "traceback")  # where, when and how long a task ran
PARAMETERS = ("class", "map_name", "map_seed", "formation", "types", "wind", "method", "predictor", "seed", "flight",
              "vehicle_type", "network", "settings")


def flat(prefix: str, value, into: dict) -> None:
    """``value`` as columns: dicts one level down as ``prefix_key``, lists as JSON text."""
    if isinstance(value, dict):
        for k, v in value.items():
            flat(f"{prefix}_{k}", v, into)
    elif isinstance(value, list | tuple):
        into[prefix] = json.dumps(value)
    else:
        into[prefix] = value


def parameters(params: dict) -> dict:
    """The task's parameters as the table's columns (the map by name and seed, not as its document)."""
    return {k: json.dumps(params[k]) if isinstance(params[k], list | dict) else params[k]
            for k in PARAMETERS if k in params}


def flight_columns(row: dict) -> dict:
    """The columns of a mission's row that its flight decides, not the machine that flew it: what must repeat bit
    for bit on any number of workers (the flights are on virtual time)."""
    return {k: v for k, v in row.items()
            if k not in RUN_INFO and not any(k == t or k.startswith(f"{t}_") for t in FLIGHT_TIMING)}


class Results:
    """The campaign's table at ``path`` (created on first use); columns are added as new metrics appear."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.db = sqlite3.connect(path)
        self.db.execute(f'CREATE TABLE IF NOT EXISTS {TABLE} ("key" TEXT PRIMARY KEY, "status" TEXT, "reason" TEXT, '
                        '"passed" INTEGER, "params" TEXT, "recording" TEXT)')
        self.columns = {r[1] for r in self.db.execute(f"PRAGMA table_info({TABLE})")}

    def finished(self) -> set[str]:
        """Keys of the tasks a rerun need not run again."""
        marks = ",".join("?" * len(RETRY))
        return {k for (k,) in self.db.execute(f'SELECT "key" FROM {TABLE} WHERE status NOT IN ({marks})', RETRY)}

    def add(self, task: Task, result: dict, recording: str | None = None) -> dict:
        """Store one task's result (replacing a lost one); the row as stored."""
        row = {"key": task.key, "status": result["status"], "reason": result["reason"],
               "passed": int(bool(result["passed"])), "params": json.dumps(task.params, sort_keys=True),
               "recording": recording, "seconds": result["seconds"], "host": result["host"], "node": result["node"],
               "stored_at": time.time(), "traceback": result.get("traceback")}
        row |= parameters(task.params)
        for key, value in result["metrics"].items():
            flat(key, value, row)
        for column in row.keys() - self.columns:
            self.db.execute(f'ALTER TABLE {TABLE} ADD COLUMN "{column}"')
            self.columns.add(column)
        names = ", ".join(f'"{c}"' for c in row)
        self.db.execute(f"INSERT OR REPLACE INTO {TABLE} ({names}) VALUES ({', '.join('?' * len(row))})",
                        [v if v is None or isinstance(v, int | float | str) else str(v) for v in row.values()])
        self.db.commit()
        return row

    def rows(self, keys: list[str] | None = None) -> list[dict]:
        """Every row (of these keys only, in their order, where given) as a mapping of column to value."""
        cursor = self.db.execute(f"SELECT * FROM {TABLE}")
        names = [d[0] for d in cursor.description]
        found = {r[0]: dict(zip(names, r, strict=True)) for r in cursor}
        return list(found.values()) if keys is None else [found[k] for k in keys if k in found]

    def close(self) -> None:
        self.db.close()
