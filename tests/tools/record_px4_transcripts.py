"""Record PX4's side of the conformance script (tests/px4_script.py) into tests/px4_transcripts/.

    PX4_SITL_DIR=/path/to/build .venv/bin/python tests/tools/record_px4_transcripts.py [--runs 2]

Starts one PX4 SIH quadrotor (instance 9: its API link on UDP 14549, sysid 1) at the paper scenario's
origin for each run, flies the script against it on the wall clock and writes ``px4_run<k>.json``.
Several runs show how much PX4 itself varies from run to run, which the test's tolerances must cover.
About two minutes a run.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from gcs.link.px4_sitl import sitl_dir  # noqa: E402
from tests.px4_script import record_px4  # noqa: E402

OUT = ROOT / "tests" / "px4_transcripts"


def dump(transcript: dict) -> str:
    """Indented JSON with each list of scalars on one line: a few kB a run, and readable diffs."""
    text = json.dumps(transcript, indent=1)
    flat = re.sub(r"\[\n\s*([^\[\]{}]*?)\n\s*\]", lambda m: "[" + re.sub(r",\n\s*", ", ", m.group(1)) + "]", text)
    return flat + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2)
    args = parser.parse_args()
    root = sitl_dir()
    OUT.mkdir(exist_ok=True)
    for k in range(1, args.runs + 1):
        with tempfile.TemporaryDirectory(prefix="px4-transcript-") as work:
            transcript = record_px4(root, Path(work))
        path = OUT / f"px4_run{k}.json"
        path.write_text(dump(transcript))
        print(f"{path}: {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()
