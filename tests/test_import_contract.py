"""The import contract between the station, the simulator and what they share, read from the sources with ast.

- nothing under ``gcs/`` imports ``sim_bridge`` or ``testbed`` (the rigs that compose both sides);
- ``sim_bridge`` imports from ``gcs`` only ``gcs.core`` and ``gcs.vehicle``;
- ``gcs.core`` imports nothing from ``gcs`` outside itself, and never ``sim_bridge``;
- ``gcs.vehicle`` imports only ``gcs.core`` and ``gcs.vehicle`` from the project.

Every import counts, at the top of a module or inside a function. The checker is run on the tree
and on a copy of it with one forbidden line added, which it must report.
"""

from __future__ import annotations

import ast
import shutil
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("gcs", "sim_bridge", "testbed")  # top-level packages the contract is about
CORE = ("gcs.core",)


@dataclass(frozen=True)
class Violation:
    file: str
    line: int
    importer: str
    imported: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.importer} imports {self.imported}"


def _within(module: str, packages: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(tree: ast.AST, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, imported module) of every import in a module, relative ones resolved; ``from a import b`` gives
    ``a.b`` (b may be a module) so that ``from gcs import core`` counts as ``gcs.core``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            found += [(node.lineno, f"{source}.{alias.name}" if alias.name != "*" else source)
                      for alias in node.names]
    return found


def allowed(importer: str, imported: str) -> bool:
    """Whether module ``importer`` may import ``imported`` under the contract."""
    if not _within(imported, PROJECT):
        return True
    if _within(importer, ("gcs",)) and _within(imported, ("sim_bridge", "testbed")):
        return False
    if _within(importer, CORE):
        return _within(imported, CORE)
    if _within(importer, ("gcs.vehicle",)):
        return _within(imported, CORE + ("gcs.vehicle",))
    if _within(importer, ("sim_bridge",)):
        return not _within(imported, ("gcs", "testbed")) or _within(imported, CORE + ("gcs.vehicle",))
    return True


def check(root: Path) -> list[Violation]:
    """Every import edge in ``root``'s project packages that breaks the contract."""
    out = []
    for package in ("gcs", "sim_bridge"):
        for path in sorted((root / package).rglob("*.py")):
            module = _module_name(root, path)
            tree = ast.parse(path.read_text(), filename=str(path))
            for line, imported in imports(tree, module, path.name == "__init__.py"):
                if _within(imported, ("gcs", "sim_bridge", "testbed")) and not allowed(module, imported):
                    out.append(Violation(str(path.relative_to(root)), line, module, imported))
    return out


def test_the_tree_keeps_the_contract():
    violations = check(ROOT)
    assert not violations, "\n".join(map(str, violations))


def test_the_checker_reports_a_forbidden_line(tmp_path):
    for package in ("gcs", "sim_bridge"):
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    station = tmp_path / "gcs" / "link" / "station.py"
    station.write_text(station.read_text() + "from sim_bridge import px4  # noqa\n")
    frames = tmp_path / "gcs" / "core" / "frames.py"  # a function-level import in the core counts too
    frames.write_text(frames.read_text() + "\n\ndef _late():\n    from gcs.link import station  # noqa\n")
    assert [str(v) for v in check(tmp_path)] == [
        f"gcs/core/frames.py:{len(frames.read_text().splitlines())}: gcs.core.frames imports gcs.link.station",
        f"gcs/link/station.py:{len(station.read_text().splitlines())}: gcs.link.station imports sim_bridge.px4"]


def test_the_rules_edge_by_edge():
    assert not allowed("gcs.mission.executor", "sim_bridge.fleet")
    assert not allowed("gcs.mission.executor", "testbed.rig")
    assert allowed("gcs.mission.executor", "gcs.link.station")
    assert allowed("sim_bridge.fleet", "gcs.core.frames") and allowed("sim_bridge.fleet", "gcs.vehicle.simulation")
    assert not allowed("sim_bridge.fleet", "gcs.planning.scenario") and not allowed("sim_bridge.cli", "gcs.plots")
    assert not allowed("gcs.core.scenario", "gcs.planning.gridmap") and not allowed("gcs.core.px4", "sim_bridge.px4")
    assert allowed("gcs.core.scenario", "gcs.core.formation") and allowed("gcs.core.vehicle_types", "gcs.core.settings")
    assert not allowed("gcs.vehicle.params", "gcs.planning.scenario") and allowed("gcs.vehicle.params", "gcs.core")
    # relative imports are resolved before they are judged
    tree = ast.parse("from ..link import station\nfrom . import frames\n")
    assert imports(tree, "gcs.core.px4", False) == [(1, "gcs.link.station"), (2, "gcs.core.frames")]
