"""A campaign's report: what passed where, Table 6 with confidence intervals, distributions and the worst tasks.

Written into the campaign's folder: ``index.html`` (open it in a browser), the plots it shows
(``pass_rates.png``, ``distributions.png``, ``worst/*.png``), ``results.csv`` (and
``results.parquet`` where pandas and pyarrow are installed) with every task's row, and
``report.json`` with the figures of the page. A pass rate's interval is Wilson's score interval; a
mean's is Student's t interval; both at 95 %.
"""

from __future__ import annotations

import csv
import html
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats

from gcs.campaign.results import PARAMETERS

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
# the statistics of mission campaigns: Table 6 and ours (gcs.mission.cli.TABLE6), and the planner's cycle
MISSION_STATISTICS = ("min_obstacle_clearance_m", "min_vehicle_distance_m", "total_distance_m", "flight_time_s",
                      "mean_speed_mps", "tracking_error_m", "formation_stability", "compute_time_s",
                      "planning_cycle_ms_p95", "planning_cycle_cpu_ms_p95")
TRAINING_STATISTICS = ("rollout_mae_m", "rollout_final_error_m", "rollout_max_error_m", "best_validation_loss",
                       "epochs_run", "training_s")
DISTRIBUTIONS = {"missions": ("min_obstacle_clearance_m", "min_vehicle_distance_m", "tracking_error_m",
                              "mean_speed_mps", "formation_stability", "planning_cycle_cpu_ms_p95"),
                 "training": ("rollout_mae_m", "rollout_final_error_m", "best_validation_loss", "training_s")}


def wilson(passes: int, n: int) -> tuple[float, float]:
    """Wilson's 95 % score interval of a pass rate: sound at 0 and n passes, unlike the normal one."""
    if n == 0:
        return math.nan, math.nan
    p, z2 = passes / n, Z95**2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # the interval holds the rate, although round-off can put 1.0 a hair above a bound of 1 (10 of 10 passes)
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def mean_interval(values) -> dict:
    """n, mean, standard deviation, the mean's 95 % t interval, median, min and max of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return {"n": 0}
    half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan
    mean = float(v.mean())
    return {"n": len(v), "mean": mean, "std": float(v.std(ddof=1)) if len(v) > 1 else math.nan,
            "ci_low": mean - half, "ci_high": mean + half, "median": float(np.median(v)), "min": float(v.min()),
            "max": float(v.max())}


def groups(kind: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(the rows of the pass-rate table, the columns a pass rate is also split by)."""
    return (("class", "method"), ("wind",)) if kind == "missions" else (("vehicle_type", "network"), ("settings",))


def pass_rates(rows: list[dict], by: tuple[str, ...]) -> list[dict]:
    counts = defaultdict(lambda: [0, 0])
    for r in rows:
        c = counts[tuple(r.get(k) for k in by)]
        c[0] += bool(r["passed"])
        c[1] += 1
    out = []
    for key, (passes, n) in counts.items():
        low, high = wilson(passes, n)
        out.append(dict(zip(by, key, strict=True)) | {"passed": passes, "n": n, "rate": passes / n, "ci_low": low,
                                                      "ci_high": high})
    return out


def worst_order(kind: str, row: dict) -> tuple:
    """Sort key, worst first: failures, then (missions) the least clearance to an obstacle and between vehicles,
    (trainings) the largest rollout error."""
    def value(k, sign=1.0):
        x = row.get(k)
        return sign * x if isinstance(x, int | float) and math.isfinite(x) else -math.inf
    if kind == "missions":
        return bool(row["passed"]), value("min_obstacle_clearance_m"), value("min_vehicle_distance_m")
    return bool(row["passed"]), value("rollout_mae_m", -1.0)


def write_csv(rows: list[dict], path: Path) -> list[str]:
    columns = list(dict.fromkeys(["key", *PARAMETERS, "status", "reason", "passed",
                                  *(c for r in rows for c in r if c != "params")]))
    columns = [c for c in columns if any(c in r for r in rows)]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    return columns


def write_parquet(csv_path: Path) -> Path | None:
    """The CSV as Parquet, where pandas and pyarrow are installed."""
    try:
        import pandas as pd

        out = csv_path.with_suffix(".parquet")
        pd.read_csv(csv_path).to_parquet(out)
        return out
    except ImportError:
        return None


def plot_pass_rates(rates: list[dict], by: tuple[str, ...], path: Path) -> None:
    import matplotlib.pyplot as plt

    classes = sorted({r[by[0]] for r in rates}, key=str)
    series = sorted({r[by[1]] for r in rates}, key=str)
    width = 0.8 / max(1, len(series))
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(classes) * max(1, len(series)) ** 0.5), 4.5),
                           constrained_layout=True)
    for j, s in enumerate(series):
        found = {r[by[0]]: r for r in rates if r[by[1]] == s}
        x = np.array([i for i, c in enumerate(classes) if c in found]) + (j - (len(series) - 1) / 2) * width
        r = [found[c] for c in classes if c in found]
        rate = np.array([q["rate"] for q in r])
        err = np.array([[q["rate"] - q["ci_low"] for q in r], [q["ci_high"] - q["rate"] for q in r]])
        ax.bar(x, 100 * rate, width, yerr=100 * err, capsize=3, label=str(s))
    ax.set_xticks(range(len(classes)), [str(c) for c in classes], rotation=30, ha="right")
    ax.set(ylabel="passed (%)", ylim=(0, 105), title=f"pass rate by {by[0]} and {by[1]} (95 % Wilson intervals)")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_distributions(rows: list[dict], metrics: tuple[str, ...], by: str, path: Path) -> None:
    import matplotlib.pyplot as plt

    names = sorted({r.get(by) for r in rows}, key=str)
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 4), constrained_layout=True)
    for ax, metric in zip(np.atleast_1d(axes), metrics, strict=True):
        data = [[r[metric] for r in rows if r.get(by) == n and isinstance(r.get(metric), int | float)
                 and math.isfinite(r[metric])] for n in names]
        ax.boxplot([d or [math.nan] for d in data], tick_labels=[str(n) for n in names])
        ax.set_title(metric, fontsize=9)
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    fig.suptitle(f"distributions by {by}: every task that measured them")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def why_not(row: dict) -> str:
    """Why a task did not pass, in words ('' where it passed)."""
    if row["passed"]:
        return ""
    if row.get("reached_target") is None:  # it never flew, or a training
        return row["reason"] or row["status"]
    found = []  # a collision is with an obstacle or between two vehicles (gcs.core.metrics)
    if row.get("collision") and row["min_obstacle_clearance_m"] <= 0.0:
        found.append("hit an obstacle")
    if row.get("vehicle_contact"):
        found.append(f"two vehicles touched ({row['min_vehicle_distance_m']:.2f} m apart)")
    fence = row.get("min_geofence_margin_m", np.inf)  # the nearer of the two is what came inside the distance
    if row.get("left_geofence"):
        found.append(f"left the geofence ({-fence:.2f} m beyond it)")
    elif row.get("under_safety_distance") and fence < row["min_obstacle_clearance_m"]:
        found.append(f"{fence:.2f} m inside the geofence, inside the safety distance")
    elif row.get("under_safety_distance") and row["min_obstacle_clearance_m"] > 0.0:
        found.append(f"{row['min_obstacle_clearance_m']:.2f} m from an obstacle, inside the safety distance")
    if not row.get("reached_target") and not row.get("collision"):
        found.append(f"did not reach its target ({row['status']}" + (f": {row['reason']}" if row["reason"] else "")
                     + ")")
    return "; ".join(found)


def plot_worst(row: dict, folder: Path, path: Path) -> None:
    from gcs.core.plots import plot_paths
    from gcs.mission.recordings import load_recording

    rec = load_recording(folder)
    sysids = [v.sysid for v in rec.scenario.formation.vehicles]
    plot_paths(rec.time, rec.positions.astype(float), rec.targets.astype(float), sysids, path, rec.scenario,
               title=f"{row['map_name']}, {row['method']}, {row['wind']}, seed {row['seed']}: "
               + (f"not passed: {why_not(row)}" if not row["passed"] else "passed"))


def _table(rows: list[dict], columns: list[str], fmt: dict | None = None) -> str:
    fmt = fmt or {}

    def cell(c, v):
        if isinstance(v, float):
            return fmt.get(c, "{:.3g}").format(v) if math.isfinite(v) else "-"
        return html.escape("" if v is None else str(v))
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{cell(c, r.get(c))}</td>" for c in columns) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def write_report(kind: str, name: str, rows: list[dict], out: Path, worst: list[dict], total: int) -> dict:
    """Every file of the report into ``out``; the figures as a mapping (also ``report.json``)."""
    by, split = groups(kind)
    rates = pass_rates(rows, by)
    split_rates = pass_rates(rows, (*by, *split))
    overall = pass_rates(rows, (by[1],)) + pass_rates(rows, (by[1], *split))
    statistics = {}
    for keys in ((by[1],), (by[1], *split)):  # by method, then by method and wind (or network, and setting)
        for group in sorted({tuple(r.get(k) for k in keys) for r in rows}, key=str):
            mine = [r for r in rows if tuple(r.get(k) for k in keys) == group]
            statistics[", ".join(map(str, group))] = {
                m: mean_interval(r.get(m) for r in mine)
                for m in (MISSION_STATISTICS if kind == "missions" else TRAINING_STATISTICS)}
    csv_path = out / "results.csv"
    write_csv(rows, csv_path)
    parquet = write_parquet(csv_path)
    if rows:
        plot_pass_rates(rates, by, out / "pass_rates.png")
        plot_distributions(rows, DISTRIBUTIONS[kind], by[1], out / "distributions.png")
    failures = [{k: r.get(k) for k in ("key", *by, *split, "map_name", "seed", "status")} | {"why": why_not(r)}
                for r in rows if not r["passed"]]
    summary = {"name": name, "kind": kind, "tasks": total, "done": len(rows),
               "passed": sum(bool(r["passed"]) for r in rows), "pass_rates": rates, "pass_rates_split": split_rates,
               "pass_rates_overall": overall,
               "statistics": statistics, "worst": worst, "failures": failures,
               "files": {"csv": csv_path.name, "parquet": parquet and parquet.name}}
    (out / "report.json").write_text(json.dumps(summary, indent=1, default=str))
    (out / "index.html").write_text(_html(summary, by, split))
    return summary


def _html(s: dict, by: tuple[str, ...], split: tuple[str, ...]) -> str:
    stat_rows = [{"group": g, "metric": m} | v for g, ms in s["statistics"].items() for m, v in ms.items()]
    worst = "".join(
        f"<h3>{i + 1}. {html.escape(str(w.get('title')))}</h3><p><code>{html.escape(w['command'])}</code></p>"
        + (f'<img src="{html.escape(w["plot"])}" width="900">' if w.get("plot") else "")
        for i, w in enumerate(s["worst"]))
    pct = {"rate": "{:.1%}", "ci_low": "{:.1%}", "ci_high": "{:.1%}"}
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>campaign {html.escape(s['name'])}</title>
<style>body{{font-family:sans-serif;margin:2em}} table{{border-collapse:collapse;margin:1em 0}}
td,th{{border:1px solid #bbb;padding:2px 8px;text-align:right}} th{{background:#eee}}</style></head><body>
<h1>Campaign {html.escape(s['name'])}</h1>
<p>{s['done']} of {s['tasks']} tasks done, {s['passed']} passed. Every task's row: <a href="{s['files']['csv']}">
{s['files']['csv']}</a>{f' (<a href="{s["files"]["parquet"]}">Parquet</a>)' if s['files']['parquet'] else ''}.
Intervals are 95 %: Wilson's for pass rates, Student's t for means.</p>
<h2>Pass rates by {by[1]}, and by {by[1]} and {' and '.join(split)}</h2>{_table(s['pass_rates_overall'],
                                                                      [by[1], *split, 'passed', 'n', 'rate', 'ci_low',
                                                                       'ci_high'], pct)}
<h2>Pass rates by {' and '.join(by)}</h2>{_table(s['pass_rates'], [*by, 'passed', 'n', 'rate', 'ci_low', 'ci_high'],
                                                 pct)}
<img src="pass_rates.png">
<h2>Pass rates by {' and '.join((*by, *split))}</h2>{_table(s['pass_rates_split'], [*by, *split, 'passed', 'n', 'rate',
                                                                                    'ci_low', 'ci_high'], pct)}
<h2>Statistics by {by[1]}, and by {by[1]} and {' and '.join(split)} (every task that measured them)</h2>
{_table(stat_rows, ['group', 'metric', 'n', 'mean', 'ci_low', 'ci_high', 'std', 'median', 'min', 'max'])}
<img src="distributions.png">
<h2>The worst tasks</h2>{worst or '<p>none</p>'}
<h2>Every task that did not pass</h2>{_table(s['failures'], ['key', *by, *split, 'map_name', 'seed', 'status',
                                                              'why'])}
</body></html>
"""
