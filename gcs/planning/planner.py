"""The receding-horizon planner (paper Algorithm 2): one pure function per 100 ms cycle.

Each cycle MOPSO chooses (Delta_r, k_rep) by rolling every candidate's APF leader path,
the formation targets it implies and each vehicle's predicted response out over the
horizon, and scoring the four costs; the chosen parameters then give the 100 target points
the formation flies. No sockets, no clock: the offline runner and the live ground station
call the same function with the latest states.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import torch

from gcs.core.methods import METHODS, predictor_of
from gcs.core.metrics import FORMATION_TOLERANCE
from gcs.core.scenario import ApfSettings, Scenario
from gcs.core.vehicle_types import VehicleType
from gcs.planning import reshaping, scoring, separation
from gcs.planning.apf import Envelope, LeaderPaths, leader_paths
from gcs.planning.clearance import keep_clear
from gcs.planning.costs import costs
from gcs.planning.gridmap import GridMap, build_map
from gcs.planning.guide import LOOKAHEAD, Guide, build_guide
from gcs.planning.mopso import Archive, final_pick, mopso
from gcs.planning.reshaping import BUFFER, Shape, column_points
from gcs.planning.wind import WindEstimate, budget, headroom
from gcs.prediction.predictors import Predictor, load_predictor
from gcs.vehicle.dynamics import DT

HORIZON = 100  # 1 ms steps per cycle: 100 ms (docs/frames.md)
# s: J4 measures the way to go from where the leader would be this long after the horizon at its final velocity.
# Within one acceleration-limited horizon the candidates' end points differ by centimetres, their speeds by up to
# 0.8 m/s: looking one second on makes the speed a candidate commits to count, as the paper's instant Delta_r did.
PROGRESS_LOOKAHEAD = 1.0
TURN_SHARE = 0.8  # of the acceleration limit, what the vehicles of a column turn the leader's bends with
COLUMN_LOOKAHEAD = 4.0  # m: the carrot of a column's leader, half the guide's, so that it enters a door square on
# untimed cycles before the first that counts: they let TorchScript specialise the networks to a cycle's batch sizes
# (it optimises a graph after its second run), and load the compiled kernels, as a ground station does before takeoff
WARM_UP_CYCLES = 3


def single_threaded() -> None:
    """Run torch on one thread for the whole process.

    A cycle's networks see small batches (about fifty rows), where torch's intra-op threads
    cost more in spin-waiting for each other and for the station's other busy threads than
    they save. The numba kernels are compiled single-threaded (:mod:`gcs.core.jit`).
    """
    torch.set_num_threads(1)


@dataclass
class Problem:
    """What stays fixed over a mission: map, guide, formation, vehicle types, predictor, settings."""

    scenario: Scenario
    gridmap: GridMap
    guide: Guide
    types: list[VehicleType]
    predictor: Predictor

    @classmethod
    def build(cls, scenario: Scenario, types: list[VehicleType], predictor: Predictor) -> Problem:
        """Precompute the map's fields and the guide to the target (once per mission)."""
        gridmap = build_map(scenario)
        margin = cls.margin_of(scenario)
        guide = build_guide(gridmap, scenario.target, margin, cls.inset_of(scenario))
        return cls(scenario, gridmap, guide, types, predictor)

    @staticmethod
    def margin_of(scenario: Scenario) -> float:
        """How far the leader keeps from obstacles: the formation's radius plus the safety distance."""
        return float(np.linalg.norm(scenario.formation.offsets, axis=1).max()) + scenario.safety_distance

    @staticmethod
    def inset_of(scenario: Scenario) -> np.ndarray:
        """How far (m, per axis) the leader keeps inside the map: the formation's extent along each axis and the
        safety distance, so that every vehicle keeps it from the map's faces as from an obstacle's, and a flat
        formation, however wide, may fly low over the map's floor."""
        return np.abs(scenario.formation.offsets).max(axis=0) + scenario.safety_distance

    def stop_margin(self, share: float) -> float:
        """How far the leader keeps from obstacles it closes on: the formation's margin, and where the formation
        is a column (``share`` 1) only the safety distance and the reshaping buffer: the column flies its path."""
        s = self.scenario
        return s.safety_distance + (1.0 - share) * (self.margin_of(s) - s.safety_distance) + share * BUFFER

    @cached_property
    def envelope(self) -> Envelope:
        return Envelope.of(self.types)

    @property
    def offsets(self) -> np.ndarray:
        return self.scenario.formation.offsets

    @property
    def target(self) -> np.ndarray:
        return np.asarray(self.scenario.target, dtype=np.float64)

    def paths(self, leader_start, params: np.ndarray, memory: Memory, reshaped: Reshaping | None = None) -> LeaderPaths:
        """APF leader paths over the horizon for (Delta_r, k_rep) pairs (C, 2), continuing the last cycle's flight,
        as a column's leader flies them where the formation is ``reshaped``."""
        s = self.scenario
        velocity = np.zeros(3) if memory.velocity is None else memory.velocity
        column = reshaped.leader if reshaped is not None else ColumnLeader(s.planner.apf, self.stop_margin(0.0))
        return leader_paths(self.gridmap, leader_start, self.target, params[:, 0], params[:, 1], column.apf,
                            HORIZON, escaping=memory.escaping, velocity=velocity,
                            max_acceleration=s.planner.max_acceleration, stop_margin=column.stop_margin,
                            guide=self.guide, inset=self.inset_of(s),
                            envelope=self.envelope if memory.envelope is None else memory.envelope,
                            lookahead=column.carrot, max_speed=min(column.max_speed, memory.max_speed))

    @cached_property
    def drag(self) -> np.ndarray:
        """Each vehicle's drag per m/s (N, 3)."""
        return np.array([t.drag for t in self.types])

    @cached_property
    def budgets(self) -> np.ndarray:
        """Each vehicle's horizontal acceleration budget (N, 2) beside the wind (gcs.planning.wind.budget), less what
        a reshaping may ask of it on top of the leader's plan (a lone vehicle never reshapes)."""
        reserve = reshaping.RESHAPE_ACCELERATION if len(self.types) > 1 else 0.0
        return np.array([budget(t) for t in self.types]) - reserve

    @cached_property
    def sizes(self) -> np.ndarray:
        """Each vehicle's size (N,), m: what its separation minimum is made of (gcs.planning.separation)."""
        return separation.sizes(self.types)

    def sample(self, now: np.ndarray, targets: np.ndarray) -> scoring.Sample:
        """The vehicles this cycle's candidates are scored on (gcs.planning.scoring), from their states (N, 12) and
        their last target points (N, 3)."""
        s = self.scenario
        limit = s.planner.scoring_vehicles
        if len(self.types) <= limit:
            return scoring.everyone(len(self.types))
        # at stake: within the obstacles' risk distance of one (J3) after a horizon at speed, or off its point by more
        # than the formation's tolerance (J1, J2)
        near = s.safety_distance + HORIZON * DT * float(np.linalg.norm(now[:, 3:6], axis=1).max())
        return scoring.choose([t.name for t in self.types], s.clearance(now[:, :3]),
                              np.linalg.norm(now[:, :3] - targets, axis=-1), limit, near, FORMATION_TOLERANCE)

    @cached_property
    def spacing(self) -> float:
        """The column's spacing: the nominal formation's least distance between two vehicles."""
        return reshaping.spacing(self.offsets)

    def envelope_in(self, wind: WindEstimate) -> Envelope:
        """The envelope with what the wind each vehicle meets now leaves it (gcs.planning.wind)."""
        return replace(self.envelope, **headroom(self.budgets, wind, self.scenario.planner.max_acceleration))

    def column_leader(self, shape: Shape) -> ColumnLeader:
        """How the leader flies at the column's share of the cycle's start: it keeps only the column's margin and
        repels only from what lies within it (the jambs of a door it fits through would otherwise hold it in front
        of the door: a local minimum, 15 s on a 6 m door), follows the guide closely (a carrot far ahead cuts the
        door's corner) and flies no faster than the column's bends behind it can be turned."""
        s, share = self.scenario, shape.share
        apf = s.planner.apf
        if share == 0.0:  # a column only starts to form this cycle
            return ColumnLeader(apf, self.stop_margin(0.0))
        reach = apf.influence_distance - share * max(apf.influence_distance - self.stop_margin(1.0), 0.0)
        return ColumnLeader(apf.model_copy(update={"influence_distance": reach}), self.stop_margin(share),
                            LOOKAHEAD - share * (LOOKAHEAD - COLUMN_LOOKAHEAD),
                            reshaping.bend_speed(shape, shape.length, TURN_SHARE * s.planner.max_acceleration))

    def remaining(self, paths: LeaderPaths) -> np.ndarray:
        """Each vehicle's way still to go (C, N) after the horizon and ``PROGRESS_LOOKAHEAD``, along the guide.

        A look-ahead point inside an obstacle or off the guide counts the way from the end
        point plus the look-ahead's length: heading at an obstacle is no progress.
        """
        end, velocity = paths.position[:, -1], paths.velocity[:, -1]
        ahead = end + PROGRESS_LOOKAHEAD * velocity
        along = self.guide.distance_at(ahead)
        from_end = self.guide.distance_at(end)
        from_end = np.where(np.isfinite(from_end), from_end, np.linalg.norm(end - self.target, axis=-1))
        way = np.where(np.isfinite(along), along, from_end + PROGRESS_LOOKAHEAD * np.linalg.norm(velocity, axis=-1))
        return np.repeat(way[:, None], len(self.offsets), axis=1)


def build_problem(scenario: Scenario, types: list[VehicleType]) -> Problem:
    """The mission's problem, with the predictor its planner method flies with."""
    s = scenario.planner
    return Problem.build(scenario, types, load_predictor(predictor_of(s.method, s.predictor), types))


def warm_up(problem: Problem, leader, history: np.ndarray) -> None:
    """Run the untimed warm-up cycles (their plans are thrown away)."""
    memory = None
    for _ in range(WARM_UP_CYCLES):
        rng = np.random.default_rng(problem.scenario.planner.mopso.seed)
        memory = plan_cycle(problem, leader, history, rng, memory).memory


@dataclass
class Memory:
    """What one cycle hands to the next: the MOPSO archive (warm start), the escape mode, the leader's velocity,
    the formation's shape and the vehicles' last target points and velocities (where a reshaped plan goes on)."""

    archive: Archive | None = None
    escaping: bool = False
    velocity: np.ndarray | None = None  # (3,) m/s at the end of the cycle; None at rest
    shape: Shape | None = None
    targets: np.ndarray | None = None  # (N, 3)
    target_velocity: np.ndarray | None = None  # (N, 3)
    wind: WindEstimate | None = None  # the vehicles' states of the last cycles, for the wind they meet
    envelope: Envelope | None = None  # this cycle's, with the headroom that wind leaves (the problem's: calm)
    max_speed: float = np.inf  # m/s: this cycle's leader flies no faster (0: it brakes along its path and stays)

    def kept(self, keep: list[int | None], moved: np.ndarray) -> Memory:
        """This memory for the vehicles ``keep`` (indices, in their new order; None: one that joins) only, each
        one's last target point ``moved`` (M, 3) on to its new slot; a newcomer has no last target, its row of
        ``moved`` is its new slot's point. The next cycle goes on from where each vehicle's plan is, in the formation
        as it is now (the vehicles' way between the slots is the executor's to blend in)."""
        rows = np.array([-1 if k is None else k for k in keep])
        old = rows >= 0
        if not old.all():  # a newcomer has no states of the last cycles: the wind estimate starts again
            wind = None
        else:
            wind = self.wind and replace(self.wind, states=self.wind.states[:, rows], drag=self.wind.drag[rows],
                                         seen=self.wind.seen[:, rows])
        # the column's places as they were: one left empty where a vehicle left, so that none behind it jumps ahead;
        # a newcomer at the back
        shape = self.shape and replace(self.shape, places=np.where(
            old, self.shape.places[rows], self.shape.places.max(initial=-1.0) + 1 + np.cumsum(~old) - 1))

        def taken(a: np.ndarray) -> np.ndarray:
            return np.where(old[:, None], a[rows], 0.0)

        return replace(self, shape=shape, wind=wind, envelope=None,
                       targets=None if self.targets is None else taken(self.targets) + moved,
                       target_velocity=None if self.target_velocity is None else taken(self.target_velocity))


@dataclass
class ColumnLeader:
    """The leader's settings for one cycle: its APF constants, stop margin, carrot (m) and top speed (m/s)."""

    apf: ApfSettings
    stop_margin: float
    carrot: float = LOOKAHEAD
    max_speed: float = np.inf


@dataclass
class Reshaping:
    """One cycle's reshaping: the column's share at each step (H,), its pace at the end, and each vehicle's distance
    (N,) behind the leader in the column."""

    shares: np.ndarray
    pace: float
    distances: np.ndarray
    max_acceleration: float  # m/s^2: the leader's limit, which bounds the column's feed-forward too
    leader: ColumnLeader


def plan_shape(problem: Problem, leader_start: np.ndarray, memory: Memory) -> tuple[Shape, Reshaping | None]:
    """The formation's shape as this cycle finds it, and how it changes over the cycle (None: it stays nominal)."""
    offsets = problem.offsets
    if memory.shape is None:
        ahead = problem.guide.path_from(leader_start, 1.0, 1.0)[-1] - leader_start
        direction = ahead if np.linalg.norm(ahead) > 1e-9 else problem.target - leader_start
        shape = reshaping.start_shape(leader_start, direction / max(np.linalg.norm(direction), 1e-9), offsets)
    else:
        shape = memory.shape.moved_to(leader_start)
    scenario = problem.scenario
    velocity = np.zeros(3) if memory.velocity is None else memory.velocity
    here = np.stack([leader_start + t * velocity for t in reshaping.NEAR_TERM])  # where the leader flies now
    # the final points are the nominal formation's (a mission is refused where they are nearer an obstacle than
    # the safety distance): the formation restores as it arrives
    arriving = np.linalg.norm(problem.target - leader_start) < shape.length
    fits = (reshaping.fits(scenario, here, offsets).all()
            and reshaping.fits_ahead(scenario, problem.guide, leader_start, offsets)
            and (shape.nominal or reshaping.fits_behind(scenario, shape, offsets)))
    narrow = not arriving and not fits
    hold = memory.max_speed <= 0.0  # paused: the shape stays as it stands
    if shape.nominal and (not narrow or hold):
        return shape, None
    if shape.nominal:  # forming a column: places by the offsets along the way the leader flies now
        heading = shape.trail[-1] - shape.trail[-2] if memory.velocity is None else memory.velocity
        shape.places = reshaping.places(offsets, heading / max(np.linalg.norm(heading), 1e-9))
    distances = problem.spacing * shape.places
    if shape.nominal:  # and how far the vehicle that moves most moves, which sets the share's pace
        column = column_points(shape, leader_start[None, None], distances)[0, 0]
        shape.displacement = max(float(np.linalg.norm(column - (leader_start + offsets), axis=1).max()), 1e-6)
    return shape, Reshaping(*reshaping.shares_over(shape, narrow, HORIZON, hold), distances,
                            scenario.planner.max_acceleration, problem.column_leader(shape))


@dataclass
class Cycle:
    """One cycle's plan: what to fly and why."""

    leader: np.ndarray  # (HORIZON, 3) virtual-leader points, one per ms
    targets: np.ndarray  # (HORIZON, N, 3) each vehicle's target points
    velocity: np.ndarray  # (HORIZON, N, 3) their feed-forward velocities
    acceleration: np.ndarray  # (HORIZON, N, 3) and accelerations
    step: float  # chosen Delta_r
    rp: float  # chosen k_rep
    costs: np.ndarray  # (4,) J1..J4 of the chosen candidate, as predicted
    memory: Memory  # for the next cycle
    cut_short: bool  # a deadline stopped the swarm before the iterations its settings ask for


def formation_targets(paths: LeaderPaths, offsets: np.ndarray, memory: Memory, reshaped: Reshaping | None = None):
    """Target points (C, H, N, 3) and feed-forward velocities and accelerations from leader paths.

    In the nominal formation the leader's velocity is the feed-forward velocity of every
    vehicle (a translating formation); its acceleration, the change of that velocity per step
    from the last cycle's final one on, is bounded by the leader's acceleration limit.
    Reshaping, each point blends the nominal one with the column's, and velocities and
    accelerations are the points' own changes per step, from the last cycle's on, the accelerations
    no larger than the leader's limit.
    """
    if reshaped is not None:
        share = reshaped.shares[:, None, None]
        targets = ((1 - share) * (paths.position[..., :, None, :] + offsets)
                   + share * column_points(memory.shape, paths.position, reshaped.distances))
        return (targets, *feed_forward(targets, memory, reshaped.max_acceleration))
    targets = paths.position[..., :, None, :] + offsets
    previous_velocity = memory.velocity
    start = np.zeros(3) if previous_velocity is None else previous_velocity
    start = np.broadcast_to(start, paths.velocity[..., :1, :].shape)
    acceleration = np.diff(paths.velocity, axis=-2, prepend=start) / DT
    shape = targets.shape
    return (targets, np.broadcast_to(paths.velocity[..., :, None, :], shape).copy(),
            np.broadcast_to(acceleration[..., :, None, :], shape).copy())


def feed_forward(targets: np.ndarray, memory: Memory, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Feed-forward velocities and accelerations of target points (C, H, N, 3): their own changes per step from the
    last cycle's on, the accelerations no larger than ``limit`` (m/s^2). Where the leader stopped and turned back
    its path has a cusp, which a vehicle behind it in a column passes at the leader's speed of now: a feed-forward
    no vehicle flies (1,000 m/s^2 in a forest), left to feedback."""
    before = np.broadcast_to(memory.targets, targets[:, :1].shape)
    velocity = np.diff(targets, axis=1, prepend=before) / DT
    acceleration = np.diff(velocity, axis=1, prepend=np.broadcast_to(memory.target_velocity, before.shape)) / DT
    norm = np.linalg.norm(acceleration, axis=-1, keepdims=True)
    return velocity, acceleration * np.minimum(1.0, limit / np.maximum(norm, 1e-12))


@dataclass
class Scored:
    """A candidate the swarm scored: its leader path and its sample's predicted positions (S, K, 3)."""

    paths: LeaderPaths
    predicted: np.ndarray


def evaluate(problem: Problem, leader_start, history: np.ndarray, params: np.ndarray, memory: Memory,
             reshaped: Reshaping | None = None, sample: scoring.Sample | None = None,
             scored: dict[bytes, Scored] | None = None) -> np.ndarray:
    """Costs (C, 4) of C candidate (Delta_r, k_rep) pairs from the vehicles' histories (N, L, 12), the formation's
    costs predicted on ``sample``'s vehicles (all of them by default) and scaled to the fleet; each candidate's path
    and prediction go into ``scored`` where given, by its parameters' bytes."""
    c = len(params)
    sample = sample or scoring.everyone(len(problem.types))
    index = sample.index
    n = len(index)
    paths = problem.paths(leader_start, params, memory, reshaped)
    offsets = problem.offsets[index]
    part = replace(memory, targets=None if memory.targets is None else memory.targets[index],
                   target_velocity=None if memory.target_velocity is None else memory.target_velocity[index])
    shaped = None if reshaped is None else replace(reshaped, distances=reshaped.distances[index])
    targets, velocity, acceleration = formation_targets(paths, offsets, part, shaped)  # (C, H, K, 3)

    def per_vehicle(a):
        return a.transpose(0, 2, 1, 3).reshape(c * n, HORIZON, 3)

    types = [problem.types[k] for k in index]
    predicted = problem.predictor.rollout(np.tile(history[index], (c, 1, 1)), types * c, per_vehicle(targets),
                                          per_vehicle(velocity), ref_acc=per_vehicle(acceleration))
    samples = predicted.shape[1]
    positions = predicted[..., :3].reshape(c, n, samples, 3).transpose(0, 2, 1, 3)
    if scored is not None:
        for k in range(c):
            scored[params[k].tobytes()] = Scored(paths.take(k), positions[k])
    stride = HORIZON // samples
    sampled_targets = targets[:, stride - 1::stride]
    return costs(positions, sampled_targets, problem.remaining(paths), offsets, problem.gridmap, stride * DT * 1e3,
                 shaped=reshaped is not None, weights=None if sample.whole else sample.weights)


def predict(problem: Problem, history: np.ndarray, targets: np.ndarray, velocity: np.ndarray,
            acceleration: np.ndarray) -> np.ndarray:
    """Every vehicle's predicted positions (S, N, 3) flying one plan's points (H, N, 3)."""
    predicted = problem.predictor.rollout(history, problem.types, targets.swapaxes(0, 1), velocity.swapaxes(0, 1),
                                          ref_acc=acceleration.swapaxes(0, 1))
    return predicted[..., :3].swapaxes(0, 1)


def plan_cycle(problem: Problem, leader_start, history: np.ndarray, rng: np.random.Generator,
               memory: Memory | None = None, deadline: float | None = None, max_speed: float = np.inf) -> Cycle:
    """Plan one cycle from the leader's current point and the vehicles' state histories (N, L, 12).

    ``memory`` comes from the previous cycle (None at the start): the leader continues its
    flight, the archive seeds the swarm. ``deadline`` (:func:`time.perf_counter`'s clock)
    cuts the swarm's search short where the machine cannot run all of it in a cycle. ``max_speed`` (m/s) caps the
    leader's speed this cycle: 0 brakes it along its path at the acceleration limit, with the stop margins its
    flight already keeps, and holds it there (a paused mission).
    """
    memory = replace(memory or Memory(), max_speed=max_speed)
    s = problem.scenario.planner
    leader_start = np.asarray(leader_start, dtype=np.float64)
    now = history[:, -1]
    wind = WindEstimate.start(now, problem.drag) if memory.wind is None else memory.wind.updated(now, HORIZON * DT)
    memory = replace(memory, wind=wind, envelope=problem.envelope_in(wind))
    shape, reshaped = plan_shape(problem, leader_start, memory)
    if memory.targets is None:
        memory = replace(memory, targets=leader_start + problem.offsets, target_velocity=np.zeros_like(problem.offsets))
    memory = replace(memory, shape=shape)
    sample = problem.sample(now, memory.targets)
    scored: dict[bytes, Scored] = {}

    def objectives(params):
        return evaluate(problem, leader_start, history, params, memory, reshaped, sample, scored)

    archive = None
    if METHODS[s.method].picks == "fixed":
        chosen = np.array([s.fixed_step, s.fixed_rp])
        chosen_costs = objectives(chosen[None])[0]
    else:
        archive = mopso(objectives, [s.step_range.low, s.rp_range.low], [s.step_range.high, s.rp_range.high],
                        s.mopso, rng, memory.archive, deadline)
        current = history[:, -1]
        speed = float(np.linalg.norm(current[:, 3:6], axis=1).mean())
        deviation = float(np.linalg.norm(current[:, :3] - (leader_start + problem.offsets),
                                         axis=1).mean())
        k = final_pick(archive, speed, deviation)
        chosen, chosen_costs = archive.x[k], archive.f[k]
    found = scored.get(np.asarray(chosen, dtype=np.float64).tobytes())
    paths = found.paths if found is not None else problem.paths(leader_start, chosen[None], memory, reshaped)
    targets, velocity, acceleration = (a[0] for a in formation_targets(paths, problem.offsets, memory, reshaped))
    predicted = (found.predicted if found is not None and sample.whole
                 else predict(problem, history, targets, velocity, acceleration))
    targets = keep_clear(problem.scenario, separation.keep_separated(
        targets, predicted, problem.sizes, problem.scenario.separation_margin, problem.offsets,
        problem.spacing))[None]
    # the feed-forward as the points move, moved or not (in the nominal formation: the leader's velocity and its
    # change, to rounding)
    velocity, acceleration = feed_forward(targets, memory, s.max_acceleration)
    share, pace = (0.0, 0.0) if reshaped is None else (float(reshaped.shares[-1]), reshaped.pace)
    shape = shape.advanced(paths.position[0], share, pace)
    after = Memory(archive, bool(paths.end_escaping[0]), paths.velocity[0, -1], shape, targets[0, -1],
                   velocity[0, -1], memory.wind)
    return Cycle(paths.position[0], targets[0], velocity[0], acceleration[0], float(chosen[0]),
                 float(chosen[1]), np.asarray(chosen_costs), after,
                 archive is not None and archive.iterations < s.mopso.iterations)
