"""What a mission publishes of itself: its state and progress, and after every planning cycle an immutable
:class:`MissionSnapshot` of what it knows.

The station's API and console read snapshots only, never the executor: what they show is what the loop chose to
say, and the loop is free to change how it keeps its own record. A snapshot carries the latest plan segment whole
and, of the growing series (the flown trail, the per-cycle costs), only what is new since the previous snapshot,
so that publishing costs the same at the first cycle and the thousandth. Every array in it is read-only.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from gcs.core.frames import VehicleFrame
from gcs.core.scenario import Scenario


class State(StrEnum):
    QUEUED = "queued"
    PREFLIGHT = "preflight"
    FLYING = "flying"
    PAUSED = "paused"  # every vehicle holding its place in the formation, until resumed
    COMPLETED = "completed"
    FAILED = "failed"
    ABORTED = "aborted"
    INTERRUPTED = "interrupted"  # the ground station stopped while it flew


TERMINAL = {State.COMPLETED, State.FAILED, State.ABORTED, State.INTERRUPTED}


@dataclass
class Progress:
    phase: str = "queued"
    cycles: int = 0
    to_go_m: float | None = None
    fraction: float = 0.0
    elapsed_s: float = 0.0
    late_cycles: int = 0  # cycles planned for a later start because the planner could not keep up
    short_searches: int = 0  # cycles whose swarm search stopped at the budget (a machine too slow for all of it)
    planner_ready_s: float | None = None  # wall seconds from preflight's checks to a planner ready for the first cycle
    # the vehicles that left the formation in flight, in order: {"sysid", "at_s" (s into the flight), "why"}; a tuple
    # replaced at every departure, so that a snapshot's copy never changes
    departed: tuple[dict, ...] = ()
    # every vehicle asked to join it, in order: {"sysid", "type", "asked_s", "phase" (taking off, waiting for the
    # formation, running up, joined or failed), "at_s" (joined), "why" (failed)}, replaced likewise at every change
    joins: tuple[dict, ...] = ()
    # the formation's vehicles unheard for longer than watch.FRESH now (not judged until heard again, lost after
    # lost_timeout): {"sysid", "since_s"}; and each silence that ended before the vehicle was lost, in order:
    # {"sysid", "at_s" (heard again, s into the flight), "silent_s"}; both replaced at every change
    silent: tuple[dict, ...] = ()
    recovered: tuple[dict, ...] = ()

    def as_dict(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def frozen(a) -> np.ndarray:
    """A read-only float64 copy of ``a``."""
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Segment:
    """The latest planned segment: the leader's points and every vehicle's, one per millisecond from ``start``."""

    start: float  # s, the loop's clock
    step: float  # s between points
    leader: np.ndarray  # (P, 3) world ENU
    vehicles: np.ndarray  # (P, N, 3)

    def at(self, now: float) -> np.ndarray:
        """(N, 3): every vehicle's planned point at ``now``, held at the segment's ends."""
        k = int(np.clip(round((now - self.start) / self.step), 0, len(self.vehicles) - 1))
        return self.vehicles[k]


@dataclass(frozen=True)
class Samples:
    """Flown samples, every predictor step: numbered from the flight's first (``first``)."""

    first: int
    time: np.ndarray  # (K,) s, the loop's clock
    positions: np.ndarray  # (K, N, 3) world ENU, as reported
    targets: np.ndarray  # (K, N, 3) where the plan had each vehicle then


@dataclass(frozen=True)
class Cycles:
    """Planning cycles, numbered from the flight's first (``first``)."""

    first: int
    costs: np.ndarray  # (C, 4): J1..J4 as predicted
    seconds: np.ndarray  # (C,) the planner's compute time
    leader_ends: np.ndarray  # (C, 3): where each cycle's leader segment ends


def _nothing(n: int) -> tuple[Samples, Cycles]:
    empty = frozen(np.zeros((0, n, 3)))
    return (Samples(0, frozen(np.zeros(0)), empty, empty),
            Cycles(0, frozen(np.zeros((0, 4))), frozen(np.zeros(0)), frozen(np.zeros((0, 3)))))


@dataclass(frozen=True)
class MissionSnapshot:
    """One mission as its loop last published it."""

    sequence: int  # 0, 1, 2, ...: a reader that missed one knows (the series would have a hole)
    scenario: Scenario
    state: State
    reason: str | None
    progress: Progress  # a copy, never changed
    samples: Samples  # new since the previous snapshot
    cycles: Cycles  # new since the previous snapshot
    lift: float = 0.0  # m the whole plan is raised by: the take-off height over the scenario's start
    frames: tuple[VehicleFrame, ...] | None = None  # each vehicle's local frame, once preflight has read them
    segment: Segment | None = None

    @classmethod
    def first(cls, scenario: Scenario) -> MissionSnapshot:
        samples, cycles = _nothing(len(scenario.formation.vehicles))
        return cls(0, scenario, State.QUEUED, None, Progress(), samples, cycles)

    def next(self, samples: Samples, cycles: Cycles, **changes) -> MissionSnapshot:
        """The following snapshot: what was flown since this one (``samples``, ``cycles``), ``changes`` on top."""
        return dataclasses.replace(self, samples=samples, cycles=cycles, sequence=self.sequence + 1, **changes)
