"""A non-editable install finds its configuration files (configs/, installed as gcs.configs) and its weights
(gcs/core/data/models/) as package data, from any folder.

The project is built into a wheel from a copy of what the Dockerfile copies, installed without
dependencies into a fresh venv that sees this environment's third-party packages through a path
file (not its site folder: the editable install's finder there is never run), and run from a folder
with no checkout above it and no PYTHONPATH. The venv is kept in the user's cache, keyed by a hash
of those sources: numba's cache is keyed by the source files' paths, so a venv at a new path each
run would compile every kernel again. Its first command compiles them into a cache folder of its own.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ("pyproject.toml", "README.md", "gcs", "configs", "sim_bridge", "testbed")  # what the Dockerfile copies

pytestmark = pytest.mark.subprocess


def _run(*command, cwd, timeout=300, status=0):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH" and not k.startswith("FORMATION_GCS_")}
    out = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == status, f"{' '.join(map(str, command))}: {out.stdout}\n{out.stderr}"
    return out.stdout


def _digest() -> str:
    digest = hashlib.sha256(sys.prefix.encode())
    for name in SHIPPED:
        root = ROOT / name
        for path in sorted([root] if root.is_file() else (p for p in root.rglob("*") if p.is_file())):
            if "__pycache__" not in path.parts:
                digest.update(path.relative_to(ROOT).as_posix().encode() + path.read_bytes())
    return digest.hexdigest()[:16]


@pytest.fixture(scope="module")
def installed() -> Path:
    """The venv's bin folder after `pip install --no-deps <wheel>`, built once per version of the sources."""
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "formation-gcs"
    cache.mkdir(parents=True, exist_ok=True)
    tmp = cache / f"package-{_digest()}"
    with (cache / "package.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another test run building the same sources waits for it
        if not (tmp / "ready").exists():
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir()
            _install(tmp)
            (tmp / "ready").touch()
    return tmp / "venv" / "bin"


def _install(tmp: Path) -> None:
    source = tmp / "source"
    source.mkdir()
    for name in SHIPPED:
        copy = shutil.copytree if (ROOT / name).is_dir() else shutil.copy
        copy(ROOT / name, source / name, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                            if (ROOT / name).is_dir() else {}))
    _run(sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", tmp / "wheel",
         source, cwd=tmp)
    wheel, = (tmp / "wheel").glob("formation_gcs-*.whl")
    venv = tmp / "venv"
    _run(sys.executable, "-m", "venv", "--without-pip", venv, cwd=tmp)
    python = venv / "bin" / "python"
    _run(sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps", wheel, cwd=tmp)
    site = Path(_run(python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))", cwd=tmp).strip())
    (site / "third_party.pth").write_text(sysconfig.get_path("purelib") + "\n")


def _files(folder: Path, suffixes: tuple[str, ...]) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.suffix in suffixes)


def _packages(folder: Path, name: str) -> set[str]:
    """The dotted names of the package ``name`` in ``folder`` and of its subpackages (folders with an __init__.py)."""
    return {".".join([name, *p.parent.relative_to(folder).parts]) for p in folder.rglob("__init__.py")
            if "__pycache__" not in p.parts}


def test_the_installed_package_holds_its_data(installed, tmp_path):
    where = _run(installed / "python", "-c", "import gcs, gcs.core.settings as s; "
                 "print(s.CONFIGS, s.MODELS, s.find_scenario('paper'), gcs.__file__, sep='\\n')", cwd=tmp_path)
    configs, models, paper, gcs_init = map(Path, where.splitlines())
    for path in (configs, models, paper):
        assert path.is_relative_to(installed.parent), path  # the venv's copy, not the checkout's
    assert paper == configs / "scenarios" / "paper.yaml"
    assert _files(configs, (".yaml",)) == _files(ROOT / "configs", (".yaml",))
    assert _files(models, (".pt", ".json")) == _files(ROOT / "gcs/core/data/models", (".pt", ".json"))
    # pyproject.toml names every package: one missing there would be missing from the wheel
    top = ("gcs", "sim_bridge", "testbed")
    site = gcs_init.parents[1]
    assert set().union(*(_packages(site / name, name) for name in top)) == set().union(
        _packages(ROOT / "configs", "gcs.configs"), *(_packages(ROOT / name, name) for name in top))
    listed = _run(installed / "gcs", "vehicle-types", cwd=tmp_path)
    names = [line.split()[0] for line in listed.splitlines()[1:]]
    assert names == ["px4_sih_heavy", "px4_sih_quadx", "quad_a", "quad_b"]


def test_gcs_plan_of_the_packaged_paper_scenario_from_outside_the_checkout(installed, tmp_path):
    """The scenario by name, its vehicle types and the CNN-LSTM weights, all from the wheel; 3 s of flight
    prove each is found (the whole flight's numbers are tests/test_planning_mission.py's): the mission then
    fails for its time limit, and gcs plan says so and exits 1."""
    out = _run(installed / "gcs", "plan", "paper", "--time-limit", "3", "--json", "plan.json", cwd=tmp_path, status=1)
    assert "mission failed: the formation did not arrive within the time limit of 3 s" in out
    assert "speed (m/s)" in out
    result = json.loads((tmp_path / "plan.json").read_text())
    assert result["scenario"] == "paper" and result["predictor"] == "cnn_lstm_stream" and result["state"] == "failed"
    assert result["collision"] is False
    assert 2.9 <= result["flight_time_s"] <= 3.0  # the limit, less at most one 10 ms sample of the 100 ms cycles


def test_the_mavlink_path_is_found_through_its_entry_point(installed, tmp_path):
    """`--path mavlink` lives in `testbed`, which the station never imports: the wheel's entry point finds it."""
    out = _run(installed / "gcs", "plan", "paper", "--path", "mavlink", "--time-limit", "3", "--json", "plan.json",
               cwd=tmp_path, status=1)
    assert "mission failed: the formation did not arrive within the time limit of 3 s" in out
    result = json.loads((tmp_path / "plan.json").read_text())
    assert result["path"] == "mavlink" and result["collision"] is False
    assert sum(result["setpoints_sent"].values()) > 4 * 100  # 4 vehicles streamed at 50 Hz for 3 s of flight

