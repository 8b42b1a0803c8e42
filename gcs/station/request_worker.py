"""The request worker: the process in which the API's CPU work runs (parsing, validating and storing uploads,
a stored mission's scene), below the priority of the setpoint streams and the planner.

It imports only what that work needs (not torch and the planner, which the mission manager's
module brings and which take seconds to import), and it opens the database before lowering its
priority: so a fresh station answers its first upload at once, even on a machine busy enough that
a niced process gets a tenth of a core.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

from gcs.core.processes import die_with_parent
from gcs.core.scenario import parse_scenario
from gcs.station.api.documents import parse_document
from gcs.station.live import scene
from gcs.station.store import Store

NICE = 10  # on a busy machine the streams and the planner get the CPU first

_stores: dict[str, Store] = {}  # the worker's connections to the station's database, one per file


def start_request_worker(database: str) -> ProcessPoolExecutor:
    """One worker (spawned: no inherited threads or sockets), started now; requests queue for it."""
    worker = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_start,
                                 initargs=(os.getpid(), database))
    worker.submit(os.getpid)  # a pool starts its process at the first task
    return worker


def _start(parent: int, database: str) -> None:
    """Gone with its ground station, even one SIGKILLed; the store's first use made at full priority."""
    die_with_parent(parent)
    _store(database).summaries(1, 0)
    os.nice(NICE)


def _store(database: str) -> Store:
    return _stores.get(database) or _stores.setdefault(database, Store(database))


def validate_and_store(database: str, document: dict | bytes, content_type: str | None,
                       options: dict) -> tuple[str, str, int]:
    """An upload: parsed (a request body), validated and stored; its id, name and vehicle count."""
    if isinstance(document, bytes):
        document = parse_document(document, content_type)
    scenario = parse_scenario(document)
    return _store(database).add(scenario.name, document, options), scenario.name, len(scenario.formation.vehicles)


def document_scene(document: dict, lift: float) -> dict:
    """What GET /missions/{id}/scene answers: the stored document validated again, as the live view draws it."""
    return scene(parse_scenario(document), lift)
