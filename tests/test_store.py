"""The SQLite store's file: a damaged one refused in one line that names it, an empty one taken as new (and said so),
and a mission's end stored only with its result."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcs.core.settings import PAPER_SCENARIO
from gcs.station.store import Store, StoreError
from tests.test_executor_mavlink import _fly

TERMINAL = ("completed", "failed", "aborted", "interrupted")
WHAT_TO_DO = "move it aside to start with a new one, or restore a backup"


def _filled(path: Path, missions: int = 40) -> Path:
    store = Store(path)
    doc = yaml.safe_load(PAPER_SCENARIO.read_text())
    for _ in range(missions):
        store.add("paper", doc, {})
    store.engine.dispose()
    return path


@pytest.mark.parametrize("damage", ["random bytes", "a b-tree page overwritten"])
def test_a_corrupt_database_is_refused_naming_the_file_and_what_to_do(tmp_path, damage):
    path = tmp_path / "gcs.sqlite"
    if damage == "random bytes":
        path.write_bytes(bytes(range(256)) * 20)
    else:
        with _filled(path).open("r+b") as f:  # 40 missions: 26 pages of 4096 bytes
            f.seek(4096 * 2)  # page 3, a b-tree page here, as the check below shows it found
            f.write(b"\xff" * 64)
    with pytest.raises(StoreError) as refused:
        Store(path)
    message = str(refused.value)
    assert message.startswith(f"database {path} is ") and message.endswith(WHAT_TO_DO) and "\n" not in message


@pytest.mark.subprocess
def test_gcs_serve_on_a_corrupt_database_says_so_in_one_line(tmp_path):
    database = tmp_path / "gcs.sqlite"
    database.write_bytes(b"not sqlite" * 500)
    (tmp_path / "gcs.yaml").write_text(yaml.safe_dump({"database": str(database), "runs": str(tmp_path / "runs"),
                                                       "api": {"port": 0}}))
    out = subprocess.run([str(Path(sys.executable).with_name("gcs")), "serve", "--config", str(tmp_path / "gcs.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert out.stderr.splitlines() == [f"gcs serve: database {database} is not a usable SQLite database (file is not "
                                       f"a database): {WHAT_TO_DO}"]


def test_a_zero_byte_database_is_a_new_one_and_the_log_says_so(tmp_path, caplog):
    path = tmp_path / "gcs.sqlite"
    path.touch()
    with caplog.at_level(logging.WARNING, logger="gcs.station.store"):
        store = Store(path)
    assert [r.getMessage() for r in caplog.records] == [
        f"database {path} is an empty file (0 bytes): starting a new database in it"]
    mission = store.add("paper", {"name": "paper"}, {})
    assert store.get(mission)["state"] == "queued"
    assert path.stat().st_size > 0  # the tables were written into it


@pytest.mark.slow
def test_a_mission_reads_completed_only_once_its_result_is_stored(tmp_path, monkeypatch):
    seen = []  # (state, result stored, recording stored) after every write of a transition

    def watched(write):
        def wrapper(self, mission_id, *args):
            write(self, mission_id, *args)
            row = self.get(mission_id)
            seen.append((row["state"], row["result"] is not None, row["recording"] is not None))
        return wrapper
    monkeypatch.setattr(Store, "transition", watched(Store.transition))
    monkeypatch.setattr(Store, "finish", watched(Store.finish))
    _, _, _, row = _fly(tmp_path)
    assert row["state"] == "completed"
    assert [s for s, *_ in seen] == ["preflight", "flying", "completed"]
    assert all(result and recording for state, result, recording in seen if state in TERMINAL), seen
