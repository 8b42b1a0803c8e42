"""Planner pieces: scenario validation, the map's fields, APF forces, the costs, MOPSO."""

import copy
import math

import numpy as np
import pytest
import yaml

from gcs.core.scenario import ApfSettings, MopsoSettings, ScenarioError, load_scenario, parse_scenario
from gcs.core.settings import PAPER_SCENARIO
from gcs.planning.apf import Envelope, leader_paths
from gcs.planning.costs import costs, nominal_distances
from gcs.planning.gridmap import build_map
from gcs.planning.guide import build_guide
from gcs.planning.mopso import Archive, crowding_distance, dominates, final_pick, mopso, non_dominated

PAPER = yaml.safe_load(PAPER_SCENARIO.read_text())


def _small(**changes):
    """A 60 x 40 x 20 m map with one cylinder at (30, 20) and a two-vehicle formation."""
    doc = {
        "name": "small", "map": {"min": [0, 0, 0], "max": [60, 40, 20], "resolution": 1.0},
        "obstacles": [{"kind": "cylinder", "center": [30, 20], "radius": 3, "top": 20}],
        "formation": {"leader_start": [5, 20, 5], "vehicles": [
            {"sysid": 1, "type": "quad_a", "offset": [0, 1, 0]}, {"sysid": 2, "type": "quad_b", "offset": [0, -1, 0]}]},
        "target": [55, 20, 5],
    }
    doc.update(changes)
    return doc


def test_paper_scenario_blocks_the_straight_line_several_times():
    s = load_scenario(PAPER_SCENARIO)
    line = np.linspace(0, 1, 2000)[:, None] * np.asarray(s.target)
    blocked = s.clearance(line) == 0
    assert np.count_nonzero(np.diff(blocked.astype(int)) == 1) >= 3


@pytest.mark.parametrize(("change", "path", "words"), [
    ({"target": [30, 20, 5]}, "target", "inside obstacles.0"),
    ({"target": [34.5, 20, 5]}, "target", "1.50 m from obstacles.0"),
    ({"target": [75, 20, 5]}, "target", "outside the map"),
    ({"formation": {"vehicles": []}}, "formation.vehicles", "at least 1"),
    ({"formation": {"leader_start": [5, 20, 5], "vehicles": [
        {"sysid": 1, "type": "quad_x", "offset": [0, 0, 0]}]}}, "formation.vehicles.0.type", "unknown vehicle type"),
    ({"formation": {"vehicles": [{"sysid": 1, "type": "quad_a", "offset": [0, 0, 0]},
                                 {"sysid": 1, "type": "quad_a", "offset": [3, 0, 0]}]}}, "formation", "already used"),
    ({"target": [55, float("nan"), 5]}, "target.1", "finite"),
    ({"map": {"min": [0, 0, 0], "max": [5000, 5000, 500], "resolution": 0.5}}, "map.resolution", "grid cells"),
    ({"map": {"min": [0, 0, 0], "max": [-1, 40, 20]}}, "map", "must exceed"),
    ({"obstacles": [{"kind": "cone", "center": [1, 1]}]}, "obstacles.0", "does not match"),
])
def test_invalid_scenarios_name_the_field(change, path, words):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(_small(**change))
    assert any(loc.startswith(path) and words in msg for loc, msg in err.value.errors), err.value.errors


def test_map_fields_are_exact_where_hand_computable():
    s = parse_scenario(_small())
    m = build_map(s)
    assert m.occupied[30, 20, 5] and not m.occupied[34, 20, 5]
    # nearest obstacle cell to (40, 20, 5): the cylinder's edge cell at x = 33 (radius 3)
    assert m.clearance(np.array([[40.0, 20.0, 5.0]]))[0] == pytest.approx(7.0)
    # J3 risk: zero beyond d_0 = 2 m of every occupied cell, positive within it
    assert m.risk_at(np.array([[36.0, 20.0, 5.0]]))[0] == 0.0
    assert m.risk_at(np.array([[34.0, 20.0, 5.0]]))[0] > 0.5


def test_apf_attraction_only_far_from_obstacles_moves_delta_r_per_ms():
    s = parse_scenario(_small(obstacles=[]))
    m = build_map(s)
    paths = leader_paths(m, [5, 20, 5], s.target, [0.01, 0.005], [20, 20], ApfSettings(), 100)
    assert np.allclose(paths.position[:, -1], [[6.0, 20, 5], [5.5, 20, 5]])  # straight at 10 and 5 m/s
    assert np.allclose(paths.velocity[:, -1], [[10.0, 0, 0], [5.0, 0, 0]])
    assert paths.escaped.tolist() == [0, 0]


def test_apf_repulsion_matches_the_formula():
    s = parse_scenario(_small())
    m = build_map(s)
    settings = ApfSettings(influence_distance=6.0, exponent=2)
    q = np.array([27.0, 15.0, 5.0])  # below the cylinder's lower edge: nearest cell (27 + ..)?
    path = leader_paths(m, q, s.target, [1e-6], [50.0], settings, 1, escape=False).position
    direction = (path[0, 0] - q) / 1e-6
    # hand computation with the nearest obstacle cell the map reports
    flat = m.nearest[27, 15, 5]
    ob = m.cell_centres(np.array([flat]))[0]
    rho_ob, to_t = np.linalg.norm(q - ob), np.asarray(s.target) - q
    rho_t = np.linalg.norm(to_t)
    inv = 1 / rho_ob - 1 / 6.0
    force = (rho_t * to_t / rho_t + 50 * inv * rho_t ** 2 / rho_ob ** 2 * (q - ob) / rho_ob
             + 50 * inv ** 2 * rho_t * to_t / rho_t)
    assert np.allclose(direction, force / np.linalg.norm(force), atol=1e-6)


POCKET = [{"kind": "box", "min": [30, 8, 0], "max": [32, 32, 20]},  # a U of walls opening towards the start
          {"kind": "box", "min": [18, 8, 0], "max": [32, 10, 20]},
          {"kind": "box", "min": [18, 30, 0], "max": [32, 32, 20]}]


def _fly(s, escape, guide=None, cycles=300, max_acceleration=np.inf):
    """The leader alone for ``cycles`` 100 ms cycles at 10 m/s: its final distance to the target, its clearance."""
    m = build_map(s)
    q, v, escaping, clearance = np.asarray(s.formation.leader_start, dtype=float), np.zeros(3), False, np.inf
    for _ in range(cycles):
        paths = leader_paths(m, q, s.target, [0.01], [20.0], s.planner.apf, 100, escape, escaping, velocity=v,
                             max_acceleration=max_acceleration, stop_margin=3.0, guide=guide)
        q, v, escaping = paths.position[0, -1], paths.velocity[0, -1], paths.end_escaping[0]
        clearance = min(clearance, s.clearance(paths.position[0]).min())
    return np.linalg.norm(q - s.target), clearance


def test_improved_apf_escapes_a_wall_that_traps_plain_apf():
    wall = [{"kind": "box", "min": [28, 10, 0], "max": [31, 30, 20]}]  # 20 m wide, full height, facing the target
    s = parse_scenario(_small(obstacles=wall))
    stalled, _ = _fly(s, escape=False)  # 30 s at 10 m/s: several times the 50 m straight line
    escaped, clearance = _fly(s, escape=True)
    assert stalled > 20.0  # plain APF sits in front of the wall
    assert escaped < 1.0 and clearance > 0.0


def test_the_guide_leads_out_of_a_pocket_where_the_escape_force_does_not():
    s = parse_scenario(_small(obstacles=POCKET))
    guide = build_guide(build_map(s), s.target, 3.0)
    # the escape force alone slides along the back wall into a corner of the U, and stays or breaks through
    trapped, trapped_clearance = _fly(s, escape=True, max_acceleration=4.0)
    assert trapped > 1.0 or trapped_clearance == 0.0
    arrived, clearance = _fly(s, escape=True, guide=guide, max_acceleration=4.0)
    assert arrived < 1.0
    assert clearance > 3.0 - 0.5  # the stop margin, less what the leader may creep into it (0.5 m/s)


def test_guide_lengths_are_shortest_paths():
    s = parse_scenario(_small(obstacles=[]))
    guide = build_guide(build_map(s), s.target, 3.0)
    rng = np.random.default_rng(0)
    points = rng.uniform([1, 1, 1], [59, 39, 19], (200, 3))
    ratio = guide.distance_at(points) / np.linalg.norm(points - s.target, axis=1)
    # 26-neighbour moves measure a straight line (a >= b >= c) as c sqrt(3) + (b - c) sqrt(2) + a - b: at most
    # 12.8 % long (numerically, near direction (1, 0.6, 0.3)); never shorter, but for the interpolation near the target
    far = np.linalg.norm(points - s.target, axis=1) > 5.0
    assert ratio[far].min() >= 0.97 and ratio[far].max() <= 1.13
    # with the pocket in the way, the way round is longer than the straight line
    pocket = parse_scenario(_small(obstacles=POCKET))
    around = build_guide(build_map(pocket), pocket.target, 3.0)
    start = np.asarray(pocket.formation.leader_start, dtype=float)
    assert around.distance_at(start[None])[0] > np.linalg.norm(start - pocket.target) + 10.0


def test_leader_accelerates_within_its_limit_and_stops_short_of_a_wall():
    wall = [{"kind": "box", "min": [28, 0, 0], "max": [31, 40, 20]}]  # the whole width: no way round
    s = parse_scenario(_small(obstacles=wall, target=[55, 20, 5]))
    m = build_map(s)
    q, v, positions, velocities = np.array([5.0, 20, 5]), np.zeros(3), [], []
    for _ in range(60):  # 6 s: enough to reach the wall at 10 m/s
        paths = leader_paths(m, q, s.target, [0.01], [20.0], s.planner.apf, 100, escape=False, velocity=v,
                             max_acceleration=4.0, stop_margin=3.0)
        q, v = paths.position[0, -1], paths.velocity[0, -1]
        positions.append(paths.position[0])
        velocities.append(paths.velocity[0])
    velocity = np.concatenate(velocities)
    assert np.linalg.norm(np.diff(velocity, axis=0), axis=1).max() <= 4.0 * 1e-3 + 1e-9  # m/s per ms
    assert np.linalg.norm(velocity, axis=1).max() > 5.0  # it did get going
    assert s.clearance(np.concatenate(positions)).min() > 3.0 - 0.5  # stop margin less the creep into it


def test_the_leader_stops_on_the_target_without_overshooting_it():
    """Arriving at 8 m/s with a sideways and upward drift, as the paper mission's leader does: braking only the speed
    towards the target would leave the rest to the turn, and it would fly 1.7 m past the target and back (the paper
    mission)."""
    s = parse_scenario(_small(obstacles=[], target=[55, 20, 5]))
    m = build_map(s)
    q, v, positions = np.array([20.0, 17.0, 3.0]), np.array([8.0, 2.0, 1.0]), []
    for _ in range(80):
        paths = leader_paths(m, q, s.target, [0.01], [20.0], s.planner.apf, 100, velocity=v, max_acceleration=3.5)
        q, v = paths.position[0, -1], paths.velocity[0, -1]
        positions.append(paths.position[0])
    along = (np.concatenate(positions) - s.target) @ [1.0, 0.0, 0.0]
    assert along.max() <= 0.05  # never past the target along the way in
    assert np.linalg.norm(q - s.target) < 0.05 and np.linalg.norm(v) < 0.05


def test_the_leader_brakes_with_what_the_wind_leaves_the_vehicles():
    """A 3 m/s^2 wind behind the leader as it closes on a wall: each vehicle's per-axis budget (4.75 m/s^2) leaves
    1.75 to brake with, and the planned accelerations keep every vehicle within its budget beside the wind."""
    wall = [{"kind": "box", "min": [28, 0, 0], "max": [31, 40, 20]}]
    s = parse_scenario(_small(obstacles=wall, target=[55, 20, 5]))
    m = build_map(s)
    wind = np.array([[3.0, 0.0], [3.0, 0.0]])
    budgets = np.array([[7.8, 4.75], [7.8, 4.75]])
    envelope = Envelope(wind=wind, budget=budgets)
    q, v, positions, velocities = np.array([5.0, 20, 5]), np.zeros(3), [], []
    for _ in range(60):
        paths = leader_paths(m, q, s.target, [0.01], [20.0], s.planner.apf, 100, escape=False, velocity=v,
                             max_acceleration=4.0, stop_margin=3.0, envelope=envelope)
        q, v = paths.position[0, -1], paths.velocity[0, -1]
        positions.append(paths.position[0])
        velocities.append(paths.velocity[0])
    acceleration = np.diff(np.concatenate(velocities), axis=0) * 1e3  # m/s^2
    thrust = acceleration[:, :2] - wind[0]  # what each vehicle's controller is asked for
    assert np.abs(thrust).max() <= 4.75 + 1e-6
    assert acceleration[:, 0].min() < -1.5  # it did brake, with what the wind left
    assert s.clearance(np.concatenate(positions)).min() > 3.0 - 0.5


def _closing_on_a_wall_as_a_gust_arrives(gusts: np.ndarray) -> float:
    """The least clearance of the leader flying at a wall (stop margin 3 m) with 0.5 m/s^2 of wind behind it that
    becomes 3 m/s^2 as it starts to brake, planned with ``gusts`` (M, 2, 2) as the recent disturbances."""
    wall = [{"kind": "box", "min": [28, 0, 0], "max": [31, 40, 20]}]
    s = parse_scenario(_small(obstacles=wall, target=[55, 20, 5]))
    m = build_map(s)
    budgets = np.array([[7.8, 4.75], [7.8, 4.75]])
    q, v, positions = np.array([5.0, 20, 5]), np.zeros(3), []
    for _ in range(80):
        wind = np.full((2, 2), [3.0, 0.0] if q[0] > 12.0 else [0.5, 0.0])
        envelope = Envelope(wind=wind, budget=budgets, gusts=np.concatenate([gusts, wind[None]]))
        paths = leader_paths(m, q, s.target, [0.01], [20.0], s.planner.apf, 100, escape=False, velocity=v,
                             max_acceleration=4.0, stop_margin=3.0, envelope=envelope)
        q, v = paths.position[0, -1], paths.velocity[0, -1]
        positions.append(paths.position[0])
    return float(s.clearance(np.concatenate(positions)).min())


def test_the_leader_plans_its_stops_with_what_the_strongest_recent_gust_leaves():
    """The same stop, with and without a 3 m/s^2 gust among the last cycles' disturbances. Planned with the wind of
    the moment (0.5: 4.0 m/s^2 to brake with) the leader is too fast for the 1.75 the next gust leaves and flies
    into the wall (measured: clearance 0); planned with the gust it met before, it stops at its margin (3.0 m; the
    CREEP of 0.5 m/s inside the margin is what the leader may still close with)."""
    assert _closing_on_a_wall_as_a_gust_arrives(np.zeros((0, 2, 2))) < 3.0 - 0.5
    assert _closing_on_a_wall_as_a_gust_arrives(np.full((1, 2, 2), [3.0, 0.0])) > 3.0 - 0.5


def test_costs_on_a_hand_computed_flight():
    offsets = np.array([[0.0, 0, 0], [3.0, 0, 0], [0.0, 4, 0]])
    assert nominal_distances(offsets).tolist() == [3.0, 5.0, 4.0]
    s = parse_scenario(_small(obstacles=[]))
    m = build_map(s)
    targets = np.zeros((1, 2, 3, 3)) + offsets  # 2 samples
    predicted = targets.copy()
    predicted[0, :, 1, 0] += 1.0  # vehicle 1 flies 1 m off in x: pair distances 4 and sqrt(32)
    remaining = np.array([[5.0, 6.0, 7.0]])  # each vehicle's way to go after the horizon
    j = costs(predicted, targets, remaining, offsets, m, ms_per_sample=10)[0]
    pair_error = abs(4 - 3) + abs(np.sqrt(32) - 5) + 0
    assert j[0] == pytest.approx(2 * pair_error * 10)
    assert j[1] == pytest.approx(2 * 1.0 * 10)
    assert j[2] == 0.0
    assert j[3] == pytest.approx(18.0)


def test_dominance_archive_and_crowding_on_a_known_front():
    f = np.array([[1, 5], [2, 3], [3, 2], [5, 1], [4, 4], [2, 3]], dtype=float)
    assert dominates(f[1], f[4]) and not dominates(f[1], f[2]) and not dominates(f[1], f[5])
    assert non_dominated(f).tolist() == [True, True, True, True, False, True]
    cd = crowding_distance(f[:4])
    assert math.isinf(cd[0]) and math.isinf(cd[3])
    assert cd[1] == pytest.approx((3 - 1) / 4 + (5 - 2) / 4)


def test_mopso_finds_the_schaffer_front_and_is_deterministic():
    """Schaffer N.1: f = (x^2, (x - 2)^2), Pareto set x in [0, 2]."""
    def schaffer(x):
        return np.stack([x[:, 0] ** 2, (x[:, 0] - 2) ** 2], axis=1)

    settings = MopsoSettings(particles=30, iterations=40, archive=30, seed=1)
    a = mopso(schaffer, [-5.0], [5.0], settings, np.random.default_rng(1))
    b = mopso(schaffer, [-5.0], [5.0], settings, np.random.default_rng(1))
    assert np.array_equal(a.x, b.x)
    assert a.x.min() > -0.05 and a.x.max() < 2.05  # on the Pareto set
    assert a.x.max() - a.x.min() > 1.5 and len(a.x) >= 15  # and spread along it


def test_mopso_with_a_deadline_stops_before_an_iteration_that_would_end_past_it(monkeypatch):
    """Each evaluation takes 10 ms on a clock of the test's: a deadline 35 ms out leaves time for two iterations
    after the swarm's first evaluation (at 30 ms the next would end at 40), one already past for none."""
    now = [0.0]
    monkeypatch.setattr("gcs.planning.mopso.time.perf_counter", lambda: now[0])

    def schaffer(x):
        now[0] += 0.010
        return np.stack([x[:, 0] ** 2, (x[:, 0] - 2) ** 2], axis=1)

    settings = MopsoSettings(particles=10, iterations=5, seed=1)
    full = mopso(schaffer, [-5.0], [5.0], settings, np.random.default_rng(1))
    assert full.iterations == 5 and now[0] == pytest.approx(0.060)
    for deadline, iterations in ((0.035, 2), (0.0, 0)):
        now[0] = 0.0
        cut = mopso(schaffer, [-5.0], [5.0], settings, np.random.default_rng(1), deadline=deadline)
        assert cut.iterations == iterations and now[0] == pytest.approx(0.010 * (iterations + 1))
        assert len(cut.x) and non_dominated(cut.f).all()  # the front found so far, usable as it is


def test_final_pick_follows_eq_28():
    archive = Archive(np.zeros((3, 2)), np.array([[0, 9, 0, 0], [0, 0, 0, 9], [5, 5, 5, 5]], dtype=float))
    assert final_pick(archive, speed=3.0, deviation=2.0) == 0  # slow: J1 + J3 + J4, ignores tracking
    assert final_pick(archive, speed=8.0, deviation=2.0) == 1  # fast and off track: J1 + J2 + J3


def test_scenario_documents_round_trip_through_json():
    doc = copy.deepcopy(PAPER)
    s = parse_scenario(yaml.safe_load(__import__("json").dumps(doc)))
    assert s.name == "paper" and len(s.obstacles) == 9
