"""Figures people would rather look at than numbers: flown paths and errors."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from gcs.metrics import pair_indices, pairwise_distance_error


def plot_formation_flight(flight, path: str | Path, title: str = "") -> None:
    """3-D paths (leader dashed, targets thin), per-axis tracking errors, pair distance errors."""
    t, pos, target = flight.time, flight.position, flight.target
    fig = plt.figure(figsize=(14, 9), constrained_layout=True)
    grid = fig.add_gridspec(4, 2, width_ratios=[1.2, 1])
    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    ax3.plot(*flight.leader.T, "k--", lw=1, label="virtual leader")
    for k, (sid, vtype) in enumerate(zip(flight.sysids, flight.types, strict=True)):
        line, = ax3.plot(*pos[:, k].T, lw=1.5, label=f"{sid} ({vtype})")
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
        if row == 0:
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
