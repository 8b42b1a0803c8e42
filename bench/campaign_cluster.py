"""A campaign on a two-node Ray cluster on this machine (loopback only), its second node stopped half way.

    .venv/bin/python bench/campaign_cluster.py [--document clutter] [--stop-at 0.5] [--port 6390]
                                               [--reference out/bench/campaign_scaling/1-workers]
                                               [--json out/bench/campaign_cluster.json]

Starts a head node (`ray start --head`, one CPU) and, in another process, a second node
(`ray start --address ... --block`, one CPU); runs `gcs campaign DOCUMENT --address` against them;
once the share --stop-at of the missions is stored, stops the second node (SIGTERM to its
`ray start --block`, which takes its raylet and workers down with it). Prints how many missions
each node flew before and after the stop, whether any was lost, and, against a reference folder of
the same document (bench/campaign_scaling.py's), whether every flight came out the same.
"""

from __future__ import annotations

import argparse
import json
import signal
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from gcs.campaign.document import load_campaign
from gcs.campaign.results import Results, flight_columns

RAY = str(Path(sys.executable).with_name("ray"))


def stored(folder: Path) -> int:
    try:
        db = sqlite3.connect(folder / "results.sqlite")
        count = db.execute("SELECT COUNT(*) FROM results").fetchone()[0]
        db.close()
        return count
    except sqlite3.OperationalError:
        return 0


def node_ids(address: str) -> list[str]:
    import ray

    ray.init(address=address, log_to_driver=False)
    try:
        return [n["NodeID"] for n in ray.nodes() if n["Alive"]]
    finally:
        ray.shutdown()


def wait_for_nodes(address: str, count: int, timeout: float = 60.0) -> list[str]:
    """The cluster's nodes once it has ``count`` of them alive (the head's GCS may take seconds to answer)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            ids = node_ids(address)
        except ConnectionError:
            ids = []
        if len(ids) >= count or time.monotonic() > deadline:
            return ids
        time.sleep(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--document", default="clutter")
    parser.add_argument("--stop-at", type=float, default=0.5, help="share of the missions stored before the stop")
    parser.add_argument("--port", type=int, default=6390)
    parser.add_argument("--reference", type=Path, default=Path("out/bench/campaign_scaling/1-workers"))
    parser.add_argument("--out", type=Path, default=Path("out/bench/campaign_cluster"))
    parser.add_argument("--json", type=Path, default=Path("out/bench/campaign_cluster.json"))
    args = parser.parse_args()
    address = f"127.0.0.1:{args.port}"
    node = ["--num-cpus", "1", "--node-ip-address", "127.0.0.1", "--disable-usage-stats"]
    # both nodes in the foreground of processes of their own (--block), each stopped by a signal: `ray stop` would
    # stop every Ray process of the machine, another campaign's local instance too
    head_node = subprocess.Popen([RAY, "start", "--head", "--port", str(args.port), "--include-dashboard", "false",
                                  "--block", *node], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    second = None
    try:
        head, = wait_for_nodes(address, 1)
        second = subprocess.Popen([RAY, "start", "--address", address, "--block", *node],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        other, = set(wait_for_nodes(address, 2)) - {head}
        _, tasks = load_campaign(args.document)
        subprocess.run(["rm", "-rf", str(args.out)], check=True)
        began = time.perf_counter()
        campaign = subprocess.Popen([sys.executable, "-m", "gcs", "campaign", args.document, "--out", str(args.out),
                                     "--address", address, "--quiet"])
        while stored(args.out) < args.stop_at * len(tasks) and campaign.poll() is None:
            time.sleep(0.5)
        at = stored(args.out)
        second.send_signal(signal.SIGTERM)
        second.wait(timeout=60)
        stopped_at = time.time()  # its raylet and workers are gone: nothing it ran can land after this
        print(f"stopped the second node after {at} of {len(tasks)} missions "
              f"({time.perf_counter() - began:.0f} s); nodes alive now: {len(node_ids(address))}", flush=True)
        campaign.wait()
        wall = time.perf_counter() - began
    finally:
        for process in (second, head_node):
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGTERM)
                process.wait(timeout=60)
    results = Results(args.out / "results.sqlite")
    rows = results.rows([t.key for t in tasks])
    results.close()
    name = {head: "head", other: "second"}
    before = Counter(name.get(r["node"], r["node"]) for r in rows if r["stored_at"] <= stopped_at)
    after = Counter(name.get(r["node"], r["node"]) for r in rows if r["stored_at"] > stopped_at)
    lost = [r["key"] for r in rows if r["status"] == "lost"]
    same = None  # how many flights match the reference's
    if (args.reference / "results.sqlite").is_file():
        reference = Results(args.reference / "results.sqlite")
        theirs = {r["key"]: flight_columns(r) for r in reference.rows([t.key for t in tasks])}
        reference.close()
        compared = [r for r in rows if r["key"] in theirs]
        same = f"{sum(flight_columns(r) == theirs[r['key']] for r in compared)} of {len(compared)} compared"
    print(f"\n{'':<24} {'head':>6} {'second':>7}\n{'missions before the stop':<24} {before['head']:>6} "
          f"{before['second']:>7}\n{'missions after the stop':<24} {after['head']:>6} {after['second']:>7}")
    print(f"campaign exit {campaign.returncode}, {len(rows)} of {len(tasks)} missions stored, {len(lost)} lost, "
          f"{wall:.0f} s" + (f"; the same flights as {args.reference}: {same}" if same is not None
                             else ""))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"document": args.document, "tasks": len(tasks), "stored": len(rows),
                                     "stopped_after": at, "before": before, "after": after, "lost": lost,
                                     "same_as_reference": same, "wall_s": wall, "exit": campaign.returncode},
                                    indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
