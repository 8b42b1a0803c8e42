"""Figures people would rather look at than numbers: flown paths and errors."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from gcs.core.metrics import pair_indices, pairwise_distance_error

LEGEND_VEHICLES = 8  # a larger fleet is labelled and coloured by type: 64 entries would hide the plot


def vehicle_styles(sysids, types) -> list[dict]:
    """Each vehicle's line label and colour: by vehicle for a small fleet, by type for a large one (one label each)."""
    if len(sysids) <= LEGEND_VEHICLES:
        return [{"label": f"{sid} ({vtype})"} for sid, vtype in zip(sysids, types, strict=True)]
    names = list(dict.fromkeys(types))
    seen: set[str] = set()
    styles = []
    for vtype in types:
        first = vtype not in seen
        seen.add(vtype)
        styles.append({"color": f"C{names.index(vtype)}",
                       "label": f"{vtype} ({list(types).count(vtype)} vehicles)" if first else "_nolegend_"})
    return styles


def plot_formation_flight(flight, path: str | Path, title: str = "") -> None:
    """3-D paths (leader dashed, targets thin), per-axis tracking errors, pair distance errors."""
    t, pos, target = flight.time, flight.position, flight.target
    fig = plt.figure(figsize=(14, 9), constrained_layout=True)
    grid = fig.add_gridspec(4, 2, width_ratios=[1.2, 1])
    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    ax3.plot(*flight.leader.T, "k--", lw=1, label="virtual leader")
    for k, style in enumerate(vehicle_styles(flight.sysids, flight.types)):
        line, = ax3.plot(*pos[:, k].T, lw=1.5, **style)
        ax3.plot(*target[:, k].T, color=line.get_color(), lw=0.5, alpha=0.6)
    ax3.set_xlabel("x east (m)")
    ax3.set_ylabel("y north (m)")
    ax3.set_zlabel("z up (m)")
    ax3.legend(loc="upper left", fontsize=8)
    ax3.set_title(title or "Formation flight")
    for row, axis in enumerate("xyz"):
        ax = fig.add_subplot(grid[row, 1])
        for k, sid in enumerate(flight.sysids):
            ax.plot(t, pos[:, k, row] - target[:, k, row], lw=0.8, label=str(sid))
        ax.set_ylabel(f"{axis} error (m)")
        ax.grid(alpha=0.3)
        if row == 0 and len(flight.sysids) <= LEGEND_VEHICLES:
            ax.legend(fontsize=7, ncol=len(flight.sysids), title="sysid", title_fontsize=7)
    ax = fig.add_subplot(grid[3, 1])
    if len(flight.sysids) > 1:
        err = pairwise_distance_error(pos, flight.offsets)
        i, j = pair_indices(len(flight.sysids))
        for p in range(err.shape[1]):
            ax.plot(t, err[:, p], lw=0.8, label=f"{flight.sysids[i[p]]}-{flight.sysids[j[p]]}")
        ax.axhline(0.5, color="r", ls=":", lw=1, label="0.5 m band")
        ax.legend(fontsize=6, ncol=4)
    ax.set_ylabel("|pair distance error| (m)")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fence_rings(scenario) -> list[np.ndarray]:
    """The geofence's walls from above as closed rings (K, 2): the inclusion polygon and every exclusion."""
    if scenario is None or scenario.fence is None:
        return []
    fence = scenario.fence
    polygons = ([] if fence.inclusion is None else [fence.inclusion]) + fence.polygons
    a = np.linspace(0, 2 * np.pi, 60)
    circles = [c + r * np.column_stack([np.cos(a), np.sin(a)]) for c, r in fence.circles]
    return [np.vstack([p, p[:1]]) for p in polygons] + circles


def plot_mission(scenario, mission, path: str | Path) -> None:
    """Paper Figures 8-9 style: 3-D paths among the obstacles, x/y/z against time, J1-J4 and cycle time per cycle."""
    from gcs.core.scenario import Box

    pos, t = mission.state[:, :, :3], mission.time
    fig = plt.figure(figsize=(15, 9), constrained_layout=True)
    grid = fig.add_gridspec(3, 3, width_ratios=[1.4, 1, 1])
    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    for ob in scenario.obstacles:
        if isinstance(ob, Box):
            x0, y0, z0 = ob.min
            x1, y1, z1 = ob.max
            for z in (z0, z1):
                ax3.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], [z] * 5, color="0.5", lw=0.6)
        else:
            a = np.linspace(0, 2 * np.pi, 40)
            x, y = ob.center[0] + ob.radius * np.cos(a), ob.center[1] + ob.radius * np.sin(a)
            for z in (ob.bottom, min(ob.top, scenario.map.max[2])):
                ax3.plot(x, y, np.full_like(x, z), color="0.5", lw=0.6)
            for k in range(0, 40, 5):
                ax3.plot([x[k]] * 2, [y[k]] * 2, [ob.bottom, min(ob.top, scenario.map.max[2])], color="0.7", lw=0.4)
    for ring in fence_rings(scenario):
        ax3.plot(ring[:, 0], ring[:, 1], np.zeros(len(ring)), color="tab:red", ls="--", lw=0.8)
    ax3.plot(*mission.leader.T, "k--", lw=1, label="virtual leader")
    vehicles = scenario.formation.vehicles
    for k, style in enumerate(vehicle_styles([v.sysid for v in vehicles], [v.type for v in vehicles])):
        ax3.plot(*pos[:, k].T, lw=1.3, **style)
    ax3.scatter(*scenario.target, color="r", marker="*", s=80, label="target")
    ax3.set_xlabel("x east (m)")
    ax3.set_ylabel("y north (m)")
    ax3.set_zlabel("z up (m)")
    ax3.legend(loc="upper left", fontsize=8)
    m = mission.metrics
    clearance = m["min_obstacle_clearance_m"]  # None without obstacles
    ax3.set_title(f"{scenario.name} ({scenario.planner.method}): {m['flight_time_s']:.1f} s, "
                  f"{m['mean_speed_mps']:.1f} m/s" + ("" if clearance is None else f", clearance {clearance:.1f} m"))
    for row, axis in enumerate("xyz"):
        ax = fig.add_subplot(grid[row, 1])
        for k, v in enumerate(scenario.formation.vehicles):
            ax.plot(t, pos[:, k, row], lw=0.9, label=str(v.sysid))
        ax.set_ylabel(f"{axis} (m)")
        ax.grid(alpha=0.3)
    ax.set_xlabel("time (s)")
    cycle_t = np.arange(len(mission.cycle_costs)) * 0.1
    ax = fig.add_subplot(grid[0:2, 2])
    for j in range(4):
        ax.semilogy(cycle_t, np.maximum(mission.cycle_costs[:, j], 1e-3), lw=0.9, label=f"J{j + 1}")
    ax.set_ylabel("predicted cost of the chosen plan")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax = fig.add_subplot(grid[2, 2])
    ax.plot(cycle_t, 1e3 * mission.cycle_seconds, lw=0.8)
    ax.axhline(100, color="r", lw=0.8, ls="--", label="100 ms cycle")
    ax.set_ylim(0, max(150, 1.1 * np.percentile(1e3 * mission.cycle_seconds, 99)))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("planning cycle (ms)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_regression(recording, mission, path: str | Path, title: str = "") -> None:
    """Recorded (thick, light) against re-flown (thin) paths from above and in height, per vehicle."""
    fig, (top, side) = plt.subplots(1, 2, figsize=(14, 6), constrained_layout=True)
    flown = mission.state[:, :, :3]
    for k, vehicle in enumerate(recording.scenario.formation.vehicles):
        line, = top.plot(recording.positions[:, k, 0], recording.positions[:, k, 1], lw=4, alpha=0.3)
        top.plot(flown[:, k, 0], flown[:, k, 1], lw=1, color=line.get_color(), label=f"sysid {vehicle.sysid}")
        side.plot(recording.time, recording.positions[:, k, 2], lw=4, alpha=0.3, color=line.get_color())
        side.plot(mission.time, flown[:, k, 2], lw=1, color=line.get_color())
    top.set(xlabel="x (m)", ylabel="y (m)", title="from above: recorded (thick) and re-flown (thin)", aspect="equal")
    side.set(xlabel="t (s)", ylabel="z (m)", title="height")
    top.legend()
    fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_paths(t, positions, targets, sysids, path: str | Path, scenario=None, title: str = "") -> None:
    """Flown paths from above (obstacles as outlines when a scenario is given) and heights against time."""
    from gcs.core.scenario import Box

    fig, (top, side) = plt.subplots(1, 2, figsize=(14, 6), constrained_layout=True)
    for ob in (scenario.obstacles if scenario is not None else []):
        if isinstance(ob, Box):
            (x0, y0, _), (x1, y1, _) = ob.min, ob.max
            top.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="0.5", lw=0.8)
        else:
            a = np.linspace(0, 2 * np.pi, 40)
            top.plot(ob.center[0] + ob.radius * np.cos(a), ob.center[1] + ob.radius * np.sin(a), color="0.5", lw=0.8)
    for ring in fence_rings(scenario):
        top.plot(ring[:, 0], ring[:, 1], color="tab:red", ls="--", lw=0.8)
    for k, sysid in enumerate(sysids):
        line, = top.plot(positions[:, k, 0], positions[:, k, 1], lw=1.3, label=f"sysid {sysid}")
        side.plot(t, positions[:, k, 2], lw=1.3, color=line.get_color())
        if targets is not None:
            top.plot(targets[:, k, 0], targets[:, k, 1], lw=0.6, ls=":", color=line.get_color())
            side.plot(t, targets[:, k, 2], lw=0.6, ls=":", color=line.get_color())
    if scenario is not None:
        top.scatter(*scenario.target[:2], color="r", marker="*", s=80, label="target")
    top.set(xlabel="x east (m)", ylabel="y north (m)", title="from above: flown (solid), setpoints (dotted)",
            aspect="equal")
    side.set(xlabel="t (s)", ylabel="z up (m)", title="height")
    top.legend(fontsize=8)
    fig.suptitle(title)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
