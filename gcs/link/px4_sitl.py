"""A fleet of real PX4 SITL autopilots (PX4's own simulator, SIH) at a scenario's formation start.

A user's PX4 build is a folder with ``bin/px4`` and ``etc/`` (a ``make px4_sitl`` build's
``build/px4_sitl_default``); :func:`sitl_dir` finds it from ``PX4_SITL_DIR``. Instance ``k``
sends its onboard (API) link to UDP 127.0.0.1:14540 + k (PX4's own rule, fixed by the
instance number, at most 10 instances apart), so a fleet that must not meet another takes
other instance numbers; its sysids are set by parameter, 1..N by default, as in the scenario.
Each start is from the airframe's defaults (the instance's folder is wiped), PX4's parameters
applied as PX4_PARAM_* environment variables after the airframe's, as PX4's rcS allows (the same for
every vehicle, and each vehicle's own on top: a fleet of different airframes).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.core.frames import enu_to_geodetic
from gcs.core.scenario import Scenario

API_PORT = 14540  # instance k sends its onboard link to this + k
OWN_PORT = 14580  # ... from this + k, which it binds
MAX_INSTANCE = 9  # PX4 sends instances 10 and up all to 14549


class Px4SitlError(RuntimeError):
    """No usable PX4 build, or a fleet that cannot start."""


def sitl_dir(path: str | os.PathLike | None = None) -> Path:
    """The PX4 SITL build named by ``path`` or ``PX4_SITL_DIR``, checked to hold ``bin/px4`` and ``etc/``."""
    named = path or os.environ.get("PX4_SITL_DIR")
    if not named:
        raise Px4SitlError("no PX4 SITL build named: set PX4_SITL_DIR to a folder with bin/px4 and etc/ "
                           "(a `make px4_sitl` build's build/px4_sitl_default)")
    root = Path(named).expanduser().resolve()
    missing = [p for p in ("bin/px4", "etc/init.d-posix/rcS") if not (root / p).exists()]
    if missing:
        raise Px4SitlError(f"PX4_SITL_DIR {root} is not a PX4 SITL build: it has no {', '.join(missing)}")
    return root


def runnable(root: Path, shadow: Path) -> Path:
    """``root``, or where its command aliases are not links to ``bin/px4`` (a build copied without its
    symbolic links: PX4's start script then fails on every ``px4-param``), a ``shadow`` folder of links
    that runs the same binary and start-up files."""
    aliases = [p for p in (root / "bin").glob("px4-*") if p.name != "px4-alias.sh"]
    if all(os.access(p, os.X_OK) for p in aliases):
        return root
    shutil.rmtree(shadow, ignore_errors=True)
    (shadow / "bin").mkdir(parents=True)
    (shadow / "etc").symlink_to(root / "etc")
    (shadow / "bin/px4").symlink_to(root / "bin/px4")
    for p in (root / "bin").glob("px4-*"):
        (shadow / "bin" / p.name).symlink_to(p if p.name == "px4-alias.sh" else Path("px4"))
    return shadow


@dataclass
class Px4Fleet:
    """``len(homes)`` PX4 SIH vehicles; ``homes`` (N, 3) world ENU, ``scenario`` gives the geodetic origin."""

    root: Path
    work: Path
    scenario: Scenario
    homes: np.ndarray
    first_instance: int = 0
    sysids: list[int] | None = None
    params: dict[str, float | int] = field(default_factory=dict)
    vehicle_params: dict[int, dict[str, float | int]] = field(default_factory=dict)  # by sysid, over ``params``
    speed: float = 1.0  # PX4_SIM_SPEED_FACTOR
    processes: list[subprocess.Popen] = field(default_factory=list)

    @classmethod
    def for_scenario(cls, root: Path, work: Path, scenario: Scenario, **options) -> Px4Fleet:
        """One vehicle per formation member, landed at its start, with the scenario's sysids."""
        starts = scenario.starts().copy()
        starts[:, 2] = 0.0
        sysids = [v.sysid for v in scenario.formation.vehicles]
        return cls(root, work, scenario, starts, sysids=sysids, **options)

    def __post_init__(self):
        last = self.first_instance + len(self.homes) - 1
        if self.first_instance < 0 or last > MAX_INSTANCE:
            raise Px4SitlError(f"PX4 instances {self.first_instance}..{last} do not fit 0..{MAX_INSTANCE}: "
                               "PX4 sends instances 10 and up to one shared port")
        self.sysids = self.sysids or list(range(1, len(self.homes) + 1))
        self.work = Path(self.work).resolve()  # the instances run in folders of their own

    @property
    def ports(self) -> list[int]:
        """The UDP port each vehicle's API link sends to, in order."""
        return [API_PORT + self.first_instance + k for k in range(len(self.homes))]

    @property
    def links(self) -> list[str]:
        return [f"udpin:127.0.0.1:{p}" for p in self.ports]

    def _check_free(self) -> None:
        """Two PX4s of one instance number share every port and both fail: refuse before starting one."""
        for k in range(len(self.homes)):
            instance = self.first_instance + k
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                try:
                    probe.bind(("127.0.0.1", OWN_PORT + instance))
                except OSError:
                    raise Px4SitlError(f"PX4 instance {instance} is already running (UDP {OWN_PORT + instance} is "
                                       "taken): stop it or choose other instance numbers") from None

    def start(self) -> Px4Fleet:
        self._check_free()
        o = self.scenario.origin
        self.work.mkdir(parents=True, exist_ok=True)
        root = runnable(self.root, self.work / "px4")
        for k, (home, sysid) in enumerate(zip(self.homes, self.sysids, strict=True)):
            instance = self.first_instance + k
            lat, lon, alt = enu_to_geodetic(home, o.latitude, o.longitude, o.altitude)
            folder = self.work / f"i{instance}"
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir(parents=True)
            env = os.environ | {"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim",
                                "PX4_SIM_SPEED_FACTOR": f"{self.speed:g}", "PX4_HOME_LAT": f"{float(lat):.9f}",
                                "PX4_HOME_LON": f"{float(lon):.9f}", "PX4_HOME_ALT": f"{float(alt):.3f}",
                                "PX4_PARAM_MAV_SYS_ID": str(sysid)} | {
                f"PX4_PARAM_{name}": f"{value:g}"
                for name, value in (self.params | self.vehicle_params.get(sysid, {})).items()}
            with open(folder / "console.log", "wb") as console:
                self.processes.append(subprocess.Popen(
                    [str(root / "bin/px4"), "-d", "-i", str(instance), "-w", str(folder), str(root / "etc")],
                    cwd=folder, env=env, stdin=subprocess.DEVNULL, stdout=console,
                    stderr=subprocess.STDOUT, start_new_session=True))
        return self

    def kill(self, index: int) -> None:
        """Kill vehicle ``index`` at once, as a crashed autopilot or a cut cable would go."""
        p = self.processes[index]
        if p.poll() is None:
            p.kill()
            p.wait()

    def stop(self, timeout: float = 5.0) -> None:
        """SIGINT each instance (PX4 closes its log), SIGKILL what is left after ``timeout``."""
        for p in self.processes:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for p in self.processes:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def logs(self) -> list[Path]:
        """The ULogs PX4 wrote of its armed flights, every instance's, oldest first."""
        return sorted(self.work.glob("i*/log/*/*.ulg"), key=lambda p: p.stat().st_mtime)

    def __enter__(self) -> Px4Fleet:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
