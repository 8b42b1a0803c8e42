"""The record a mission keeps of its flight: every vehicle's state and planned point every predictor step, and
every planning cycle's plan, costs and compute time. The metrics (:class:`gcs.core.metrics.Mission`) are made of
it at the end, and the snapshots of its new part after every cycle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gcs.core.metrics import Mission
from gcs.mission.snapshot import Cycles, MissionSnapshot, Samples, frozen


@dataclass
class Recorder:
    """What the metrics need: telemetry states and the streamed targets, every predictor step."""

    time: list = field(default_factory=list)
    state: list = field(default_factory=list)
    targets: list = field(default_factory=list)
    leader: list = field(default_factory=list)
    costs: list = field(default_factory=list)  # per cycle: J1..J4 as predicted
    params: list = field(default_factory=list)  # per cycle: chosen (Delta_r, k_rep)
    cycle_seconds: list = field(default_factory=list)  # per cycle: the planner's compute time, as its process measured
    cycle_cpu_seconds: list = field(default_factory=list)  # and the processor time it took
    step: float = 0.01  # s between samples: the predictor's stride

    def since(self, snapshot: MissionSnapshot, n: int) -> tuple[Samples, Cycles]:
        """What was recorded after ``snapshot``'s samples and cycles, for ``n`` vehicles, read-only."""
        a, b = snapshot.samples.first + len(snapshot.samples.time), len(self.time)
        c, d = snapshot.cycles.first + len(snapshot.cycles.costs), min(len(self.costs), len(self.leader))
        return (Samples(a, frozen(self.time[a:b]), frozen([s[:, :3] for s in self.state[a:b]]).reshape(-1, n, 3),
                        frozen(self.targets[a:b]).reshape(-1, n, 3)),
                Cycles(c, frozen(self.costs[c:d]).reshape(-1, 4), frozen(self.cycle_seconds[c:d]),
                       frozen([seg[-1] for seg in self.leader[c:d]]).reshape(-1, 3)))

    def widen(self, n: int) -> None:
        """Room for vehicles that joined: ``n`` in every sample, NaN for one before it joined."""
        def wide(a: np.ndarray) -> np.ndarray:
            return np.concatenate([a, np.full((n - len(a),) + a.shape[1:], np.nan)])
        self.state[:] = map(wide, self.state)
        self.targets[:] = map(wide, self.targets)

    def mission(self) -> Mission | None:
        """The flown mission from its first sample (None before a cycle was planned and a sample taken)."""
        if not self.state or not self.cycle_seconds:
            return None
        t = np.array(self.time)
        return Mission(t - t[0], np.array(self.state), np.array(self.targets), np.concatenate(self.leader),
                       np.array(self.costs), np.array(self.params), np.array(self.cycle_seconds), {}, self.step,
                       np.array(self.cycle_cpu_seconds))


def planner_history(samples: list, length: int, ahead_s: float, step: float) -> np.ndarray:
    """(N, length, 12): the planner's input, the latest ``(time, states)`` samples (one every ``step``) carried on
    at constant velocity ``ahead_s`` to the boundary its segment will start at, the oldest repeated if too few."""
    rows = [s for _, s in samples[-length:]]
    last = rows[-1]
    for j in range(1, round(max(0.0, ahead_s) / step) + 1):
        future = last.copy()
        future[:, :3] += last[:, 3:6] * j * step
        rows.append(future)
    rows = rows[-length:]
    rows = [rows[0]] * (length - len(rows)) + rows
    return np.stack(rows, axis=1)
