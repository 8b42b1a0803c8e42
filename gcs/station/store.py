"""Missions, their state transitions, results and recordings in SQLite (SQLAlchemy 2), and each vehicle's battery
use learned from the missions it flew.

A mission row is written when it is uploaded and on every transition, so a ground station
that stops at any moment leaves a truthful record: at start-up, every mission that was in
preflight or flight is marked interrupted, with the time it was found so. A mission's end
(completed, failed, aborted) is written with its result, in one transaction: a mission that
reads completed has its result. Every call blocks on SQLite: the mission manager makes them on
a thread of its own, never on the event loop.

The file is checked when it is opened: one that is not a sound SQLite database is refused with a
:class:`StoreError` that names it and what to do. A zero-byte file is taken as a new database, with
a warning: it holds nothing to lose, and SQLite reads it as an empty database anyway.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import uuid
from pathlib import Path

from sqlalchemy import JSON, DateTime, Float, ForeignKey, String, Text, create_engine, event, func, select, text
from sqlalchemy.exc import DatabaseError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship

LIVE_STATES = ("preflight", "flying", "paused")
SUMMARY = ("id", "name", "state", "created_at", "reason", "recording", "options")  # what a list shows of each
BATTERY_FLIGHTS = 10  # a vehicle's latest flights its battery use is the median of: an older pack is another pack
log = logging.getLogger(__name__)


class StoreError(RuntimeError):
    """The database file cannot be used; the message names it and what to do."""


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class Base(DeclarativeBase):
    pass


class MissionRow(Base):
    __tablename__ = "missions"
    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    state: Mapped[str] = mapped_column(String(20), index=True)
    document: Mapped[dict] = mapped_column(JSON)
    options: Mapped[dict] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=_now)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    result: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    recording: Mapped[str | None] = mapped_column(Text, nullable=True)
    recording_error: Mapped[str | None] = mapped_column(Text, nullable=True)  # why its recording stopped, if it did
    transitions: Mapped[list[TransitionRow]] = relationship(order_by="TransitionRow.id", lazy="selectin")


class TransitionRow(Base):
    __tablename__ = "transitions"
    id: Mapped[int] = mapped_column(primary_key=True, autoincrement=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id"), index=True)
    state: Mapped[str] = mapped_column(String(20))
    at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=_now)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)


class BatteryRow(Base):
    """One vehicle's battery use in one mission's log (gcs.logs.battery.BatteryFit)."""

    __tablename__ = "battery_use"
    id: Mapped[int] = mapped_column(primary_key=True, autoincrement=True)
    sysid: Mapped[int] = mapped_column(index=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id"))
    at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=_now)
    per_metre: Mapped[float] = mapped_column(Float)  # %/m
    per_second: Mapped[float] = mapped_column(Float)  # %/s
    metres: Mapped[float] = mapped_column(Float)
    seconds: Mapped[float] = mapped_column(Float)
    fall: Mapped[float] = mapped_column(Float)  # %


def _refused(path: Path, why: str) -> StoreError:
    return StoreError(f"database {path} {why}: move it aside to start with a new one, or restore a backup")


class Store:
    def __init__(self, path: str | Path):
        path = Path(path)
        self.path = str(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_file() and path.stat().st_size == 0:
            log.warning("database %s is an empty file (0 bytes): starting a new database in it", path)
        self.engine = create_engine(f"sqlite:///{path}")
        event.listen(self.engine, "connect", _wal)
        try:
            with self.engine.connect() as c:
                problems = [row[0] for row in c.execute(text("PRAGMA quick_check"))]
            if problems != ["ok"]:
                raise _refused(path, f"is damaged ({' '.join(problems[:3]).replace(chr(10), ' ')})")
            Base.metadata.create_all(self.engine)
            _add_missing_columns(self.engine)
        except DatabaseError as exc:
            raise _refused(path, f"is not a usable SQLite database ({exc.orig})") from None

    def recover(self) -> list[str]:
        """Mark missions left in preflight or flight by a stopped ground station as interrupted."""
        with Session(self.engine) as s:
            rows = s.scalars(select(MissionRow).where(MissionRow.state.in_(LIVE_STATES))).all()
            for row in rows:
                self._transition(s, row, "interrupted", f"the ground station stopped while the mission was "
                                 f"{row.state}")
            s.commit()
            return [r.id for r in rows]

    def add(self, name: str, document: dict, options: dict) -> str:
        mission_id = str(uuid.uuid4())
        with Session(self.engine) as s:
            row = MissionRow(id=mission_id, name=name, state="queued", document=document, options=options)
            s.add(row)
            s.flush()
            self._transition(s, row, "queued", None)
            s.commit()
        return mission_id

    @staticmethod
    def _transition(s: Session, row: MissionRow, state: str, reason: str | None) -> None:
        row.state, row.reason = state, reason
        s.add(TransitionRow(mission_id=row.id, state=state, reason=reason))

    def transition(self, mission_id: str, state: str, reason: str | None = None) -> None:
        with Session(self.engine) as s:
            row = s.get(MissionRow, mission_id)
            self._transition(s, row, state, reason)
            s.commit()

    def finish(self, mission_id: str, state: str, reason: str | None, result: dict | None,
               recording: str | None, recording_error: str | None = None) -> None:
        """The mission's end: its last transition, result, recording and why that stopped (if it did) in one
        transaction (never an end without its result)."""
        with Session(self.engine) as s:
            row = s.get(MissionRow, mission_id)
            row.result = json.loads(json.dumps(result)) if result is not None else None
            row.recording, row.recording_error = recording, recording_error
            self._transition(s, row, state, reason)
            s.commit()

    def get(self, mission_id: str) -> dict | None:
        with Session(self.engine) as s:
            row = s.get(MissionRow, mission_id)
            return None if row is None else self._dict(row)

    def summaries(self, limit: int, offset: int = 0) -> tuple[int, list[dict]]:
        """(how many missions there are, the page of ``limit`` from ``offset``, newest first) without documents."""
        columns = [getattr(MissionRow, c) for c in SUMMARY]
        with Session(self.engine) as s:
            total = s.scalar(select(func.count()).select_from(MissionRow))
            rows = s.execute(select(*columns).order_by(MissionRow.created_at.desc(), MissionRow.id)
                             .limit(limit).offset(offset)).all()
        return total, [dict(zip(SUMMARY, r, strict=True)) | {"created_at": r.created_at.isoformat()} for r in rows]

    def add_battery_use(self, mission_id: str, fits: list[dict]) -> None:
        """What a mission's log taught of its vehicles' battery use: dicts of BatteryRow's fields."""
        with Session(self.engine) as s:
            s.add_all(BatteryRow(mission_id=mission_id, **f) for f in fits)
            s.commit()

    def battery_use(self, sysids: list[int]) -> dict[int, tuple[float, float, int]]:
        """Per sysid with logged flights: the median %/m and %/s of its latest BATTERY_FLIGHTS, and how many."""
        out = {}
        with Session(self.engine) as s:
            for sysid in sysids:
                rows = s.execute(select(BatteryRow.per_metre, BatteryRow.per_second).where(BatteryRow.sysid == sysid)
                                 .order_by(BatteryRow.id.desc()).limit(BATTERY_FLIGHTS)).all()
                if rows:
                    out[sysid] = (_median([r[0] for r in rows]), _median([r[1] for r in rows]), len(rows))
        return out

    @staticmethod
    def _dict(r: MissionRow) -> dict:
        return {"id": r.id, "name": r.name, "state": r.state, "created_at": r.created_at.isoformat(),
                "document": r.document, "reason": r.reason, "result": r.result, "recording": r.recording,
                "recording_error": r.recording_error, "options": r.options,
                "transitions": [{"state": t.state, "at": t.at.isoformat(), "reason": t.reason}
                                for t in r.transitions]}


def _add_missing_columns(engine) -> None:
    """Columns of the model that a database made by an older station lacks (all nullable), added."""
    with engine.begin() as c:
        for table in Base.metadata.sorted_tables:
            have = {row[1] for row in c.execute(text(f"PRAGMA table_info({table.name})"))}
            for column in table.columns:
                if column.name not in have:
                    c.execute(text(f"ALTER TABLE {table.name} ADD COLUMN {column.name} "
                                   f"{column.type.compile(engine.dialect)}"))


def _median(values: list[float]) -> float:
    values = sorted(values)
    mid = len(values) // 2
    return values[mid] if len(values) % 2 else 0.5 * (values[mid - 1] + values[mid])


def _wal(connection, _record) -> None:
    """Write-ahead log: readers never wait for a writer, and a commit costs no fsync (a power cut may lose the
    last transitions, never corrupt the file)."""
    connection.execute("PRAGMA journal_mode=WAL")
    connection.execute("PRAGMA synchronous=NORMAL")
