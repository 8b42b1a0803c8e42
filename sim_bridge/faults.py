"""Link faults of one vehicle: datagram loss, added latency and jitter, link cuts, a vehicle that hangs.

Set from the fleet file (per fleet, overridden per vehicle) and changed at run time through
the ``SIM_*`` parameters or :meth:`LinkFaults.apply`. Times are simulated seconds; the random
draws come from a generator seeded per vehicle, so a run's losses are reproducible.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

NonNegative = Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)]


class Interval(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    start: NonNegative  # s of simulated time
    duration: NonNegative  # s


class FaultConfig(BaseModel):
    """Faults from a fleet file; every field optional."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    loss: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0  # share of datagrams lost, each way
    latency_ms: NonNegative = 0.0  # added one-way delay
    jitter_ms: NonNegative = 0.0  # uniform extra delay in [0, jitter]
    cuts: Annotated[list[Interval], Field(max_length=100)] = []  # link down, both ways
    hang: Interval | None = None  # the vehicle stops responding: it neither sends nor reads


class LinkFaults:
    """The live fault state of one vehicle's link."""

    def __init__(self, config: FaultConfig, seed: int):
        self.loss = config.loss
        self.latency = config.latency_ms / 1e3
        self.jitter = config.jitter_ms / 1e3
        self.cuts = [(c.start, c.start + c.duration) for c in config.cuts]
        self.hangs = [(config.hang.start, config.hang.start + config.hang.duration)] if config.hang else []
        self.rng = np.random.default_rng(seed)

    def apply(self, name: str, value: float, now: float) -> bool:
        """Run-time change through a SIM_* parameter; False for a name that is not a fault."""
        if name == "SIM_LOSS_PCT":
            self.loss = min(max(value, 0.0), 100.0) / 100.0
        elif name == "SIM_LAT_MS":
            self.latency = max(value, 0.0) / 1e3
        elif name == "SIM_JITTER_MS":
            self.jitter = max(value, 0.0) / 1e3
        elif name == "SIM_CUT_S":
            self.cuts.append((now, now + max(value, 0.0)))
        elif name == "SIM_HANG_S":
            self.hangs.append((now, now + max(value, 0.0)))
        else:
            return False
        return True

    @property
    def active(self) -> bool:
        """Whether anything can happen to a datagram (the fast path skips the queue otherwise)."""
        return bool(self.loss or self.latency or self.jitter or self.cuts or self.hangs)

    def hung(self, now: float) -> bool:
        return any(a <= now < b for a, b in self.hangs)

    def cut(self, now: float) -> bool:
        return any(a <= now < b for a, b in self.cuts)

    def lost(self, now: float) -> bool:
        """Whether a datagram crossing the link at ``now`` is lost (cut, hung or drawn lost)."""
        if self.cut(now) or self.hung(now):
            return True
        return bool(self.loss) and self.rng.random() < self.loss

    def delay(self) -> float:
        return self.latency + (self.rng.uniform(0.0, self.jitter) if self.jitter else 0.0)
