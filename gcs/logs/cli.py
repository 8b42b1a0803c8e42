"""`gcs logs LOG...`: what a flight log holds for learning a vehicle, before any learning is asked of it."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from gcs.logs import LogError, Streams, read_log
from gcs.logs.flight import MAX_GAP, Series

STEP = 0.01  # s: the streaming predictor's step


def summary(streams: Streams, step: float, max_gap: float) -> dict:
    """One vehicle's log in numbers: its offboard flying, the rates it was logged at, how far it flew from its
    setpoints (raises LogError naming what it lacks)."""
    segments = streams.segments(step, max_gap)
    distance = np.concatenate([np.linalg.norm(s.position - s.ref_position, axis=1) for s in segments] or [[np.nan]])
    speed = np.concatenate([np.linalg.norm(s.velocity, axis=1) for s in segments] or [[np.nan]])
    return {"log": streams.source, "sysid": streams.sysid, "airframe": streams.airframe, "damage": streams.damage,
            "offboard_s": round(sum(b - a for a, b in streams.offboard), 2),
            "segments": [round(s.duration, 2) for s in segments],
            "rates_hz": {q: _rate(getattr(streams, q)) for q in ("position", "attitude", "ref_position")},
            "distance_from_setpoint_m": {"p50": _round(np.nanmedian(distance)),
                                         "p95": _round(np.nanpercentile(distance, 95))},
            "max_speed_mps": _round(np.nanmax(speed))}


def _rate(series: Series) -> float:
    return round((len(series.t) - 1) / max(1e-9, series.t[-1] - series.t[0]), 1)


def _round(x: float) -> float | None:
    return None if np.isnan(x) else round(float(x), 3)


def logs_command(args) -> int:
    rows, failed = [], 0
    for path in args.logs:
        try:
            vehicles = read_log(path)
        except LogError as exc:
            print(f"error: {exc}", file=sys.stderr)
            failed += 1
            continue
        for streams in vehicles:
            streams.warn_if_damaged()
            try:
                rows.append(row := summary(streams, args.step, args.max_gap))
            except LogError as exc:
                print(f"error: {exc}", file=sys.stderr)
                failed += 1
                continue
            d = row["distance_from_setpoint_m"]
            print(f"{Path(row['log']).name}  vehicle {row['sysid']}  airframe {row['airframe']}  "
                  f"offboard {row['offboard_s']:.1f} s  {len(row['segments'])} segments "
                  f"({sum(row['segments']):.1f} s at {args.step * 1e3:g} ms)  logged at "
                  + ", ".join(f"{q} {r:g} Hz" for q, r in row["rates_hz"].items())
                  + f"  from its setpoints p50 {d['p50']} m, p95 {d['p95']} m  max speed {row['max_speed_mps']} m/s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
    return 2 if failed else 0


def add_commands(sub) -> None:
    p = sub.add_parser("logs", help="what flight logs (.ulg, .tlog) hold for learning a vehicle",
                       description="Read PX4 ULogs and MAVLink .tlogs (ours, QGroundControl's, MAVProxy's): per "
                       "vehicle, its offboard flying cut into segments on the predictor's grid, the rates each "
                       "quantity was logged at and how far the vehicle flew from its setpoints. A log lacking "
                       "what learning needs says what is missing (exit 2).")
    p.add_argument("logs", nargs="+", type=Path)
    p.add_argument("--step", type=float, default=STEP, help="grid step in s (default: %(default)s)")
    p.add_argument("--max-gap", type=float, default=MAX_GAP,
                   help="s of silence in any quantity that ends a segment (default: %(default)s)")
    p.add_argument("--json", type=Path, help="write the per-vehicle summaries here")
    p.set_defaults(func=logs_command)
