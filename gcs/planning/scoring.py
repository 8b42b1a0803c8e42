"""Which vehicles a cycle's candidates are scored on.

The swarm compares candidate leader paths by the formation's predicted response to each. Every candidate moves
every vehicle's points by the same leader path, so the vehicles of one type respond alike but for where each stands:
near an obstacle (where J3 differs between candidates) or far off its point (where J1 and J2 do). A fleet larger
than the planner's ``scoring_vehicles`` is scored on that many of them, each type by its share of the fleet: first
those nearest an obstacle, then those farthest off their points, each standing for itself in the costs J1 to J3
(sums over vehicles), then others spread evenly along the formation, each standing for its share of the rest of its
type: a stratified sample, whose weighted sums estimate the fleet's without favouring the vehicles at risk. A fleet
no larger is scored whole, which is the paper's method as it stands. The chosen candidate is then predicted for
every vehicle, and :mod:`gcs.planning.separation` keeps them apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sample:
    """The vehicles, (K,) indices in formation order, and how many vehicles each stands for in the costs' sums (K,)."""

    index: np.ndarray
    weights: np.ndarray
    fleet: int  # how many vehicles it is drawn from

    @property
    def whole(self) -> bool:
        """Every vehicle of the fleet is in it (a sample of vehicles at stake alone also weighs each as 1)."""
        return len(self.index) == self.fleet


def everyone(n: int) -> Sample:
    return Sample(np.arange(n), np.ones(n), n)


def quotas(type_names: list[str], limit: int) -> dict[str, int]:
    """How many of each type a sample of ``limit`` takes: one each, and the rest by the types' shares of the fleet
    (largest remainders; ties in the formation's order), never more than a type has."""
    names = list(dict.fromkeys(type_names))
    counts = np.array([type_names.count(t) for t in names])
    take = np.ones(len(names), dtype=int)
    rest = max(limit - len(names), 0)
    share = counts / counts.sum() * rest
    take += np.minimum(np.floor(share).astype(int), counts - 1)
    for k in np.argsort(-(share - np.floor(share)), kind="stable").tolist() * 2:
        if take.sum() >= max(limit, len(names)):
            break
        if take[k] < counts[k]:
            take[k] += 1
    return dict(zip(names, take.tolist(), strict=True))


def choose(type_names: list[str], clearance: np.ndarray, error: np.ndarray, limit: int, near: float = np.inf,
           off: float = 0.0) -> Sample:
    """The sample (module docstring) from each vehicle's type, its clearance to the nearest obstacle (N,) and how far
    it is off its point (N,), m; a vehicle is at stake nearer an obstacle than ``near`` or farther off than ``off``."""
    n = len(type_names)
    if n <= limit:
        return everyone(n)
    weight = np.zeros(n)
    names = np.array(type_names)
    for name, quota in quotas(type_names, limit).items():
        members = list(np.flatnonzero(names == name))
        picked: list[int] = []
        # at least one of the sample stands for the others of its type, however many are at stake
        at_stake = quota - 1 if len(members) > quota else quota
        for order in (np.argsort(clearance[members], kind="stable"), np.argsort(-error[members], kind="stable")):
            stake = (clearance[members] < near) | (error[members] > off)
            for k in [k for k in order if stake[k]][: -(-quota // 3)]:
                if members[k] not in picked and len(picked) < at_stake:
                    picked.append(members[k])
        weight[picked] = 1.0  # each stands for itself
        rest = [m for m in members if m not in picked]
        spread = [rest[k] for k in np.unique(np.linspace(0, len(rest) - 1, quota - len(picked)).round().astype(int))]
        if spread:
            weight[spread] = len(rest) / len(spread)  # and these for the rest of their type
    index = np.flatnonzero(weight)
    return Sample(index, weight[index], n)
