"""Cut one vehicle's flight logs down to what gcs.logs reads, small enough to keep in tests/logs/.

    .venv/bin/python tests/tools/trim_flight_logs.py --ulog RUN/px4/i1/log/*/*.ulg --tlog RUN/runs/*/flight.tlog \
        --sysid 2 --out tests/logs/px4_sih_paper

A ULog keeps its four topics (gcs.logs.ulog.TOPICS) from 3 s before OFFBOARD to 3 s after, position and
attitude at most 50 Hz; a .tlog keeps the one vehicle's messages that gcs.logs.tlog_vehicles reads and the
setpoints sent to it, gzipped. PX4 SITL's 25 MB ULog and 9 MB four-vehicle .tlog of the paper
mission become about 0.5 MB and 0.3 MB.
"""

from __future__ import annotations

import argparse
import gzip
import sys
from pathlib import Path

import numpy as np
from pyulog import ULog

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from gcs.logs.tlog import read_tlog  # noqa: E402
from gcs.logs.tlog_vehicles import VEHICLE_MESSAGES  # noqa: E402
from gcs.logs.ulog import NAV_STATE_OFFBOARD, TOPICS  # noqa: E402

MARGIN = 3.0  # s kept either side of OFFBOARD
MAX_RATE = 50.0  # Hz


def trim_ulog(source: Path, out: Path) -> None:
    log = ULog(str(source), list(TOPICS))
    status = next(d for d in log.data_list if d.name == "vehicle_status").data
    on = status["timestamp"][status["nav_state"] == NAV_STATE_OFFBOARD]
    lo, hi = on.min() - MARGIN * 1e6, on.max() + MARGIN * 1e6
    for d in log.data_list:
        t = d.data["timestamp"]
        keep = (t >= lo) & (t <= hi) if d.name != "vehicle_status" else np.ones(len(t), bool)
        index = np.flatnonzero(keep)
        rate = len(t) / max(1e-6, (t[-1] - t[0]) / 1e6)
        index = index[::max(1, round(rate / MAX_RATE))]
        d.data = {k: v[index] for k, v in d.data.items()}
    log.write_ulog(str(out))


def trim_tlog(source: Path, sysid: int, out: Path) -> None:
    log = read_tlog(source)
    data = gzip.decompress(source.read_bytes()) if source.suffix == ".gz" else source.read_bytes()
    ends = [*log.offsets[1:], log.size]
    kept = bytearray()
    for (_, msg), start, end in zip(log.records, log.offsets, ends, strict=True):
        kind = msg.get_type()
        if ((kind in VEHICLE_MESSAGES and msg.get_srcSystem() == sysid)
                or (kind == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system == sysid)):
            kept += data[start:end]
    out.write_bytes(gzip.compress(bytes(kept), mtime=0))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ulog", type=Path, required=True)
    p.add_argument("--tlog", type=Path, required=True)
    p.add_argument("--sysid", type=int, required=True, help="the ULog's vehicle, whose messages the .tlog keeps")
    p.add_argument("--out", type=Path, required=True, help="path stem: writes STEM.ulg and STEM.tlog.gz")
    args = p.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    trim_ulog(args.ulog, args.out.with_suffix(".ulg"))
    trim_tlog(args.tlog, args.sysid, args.out.with_suffix(".tlog.gz"))
    for path in (args.out.with_suffix(".ulg"), args.out.with_suffix(".tlog.gz")):
        print(f"{path}: {path.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
