"""The vehicle model: dynamics, sliding-mode controller, RBF observers, wind, vehicle types.

No I/O and no MAVLink: the simulator, the data generator and the planner all import it.

The numerical kernels are compiled with numba and cached on disk. Numba checks only the
source file of the function it caches, not the files that function calls into, so the
cache lives in a folder named after a hash of this package's sources: editing any of them
can never run stale machine code.
"""

import hashlib
import os
from pathlib import Path

import numba


def _cache_dir() -> Path:
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode() + path.read_bytes())
    base = os.environ.get("NUMBA_CACHE_DIR") or Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return Path(base) / "formation-gcs" / f"numba-{digest.hexdigest()[:16]}"


numba.config.CACHE_DIR = str(_cache_dir())
