"""The layer order of the project, read from the sources with ast: every import points down it.

The floors, from the bottom (:data:`FLOORS`): core < vehicle < logs < prediction < planning < link < mission
< station < the applications (calibration, campaign, demo) < cli. ``sim_bridge`` stands beside the link and
imports only core and vehicle (the simulator shares the vehicle model with the station, nothing else). A package
or module that is on no floor (``testbed``, ``gcs.__main__``, the console's static files) sits on top: it may
import anything, and nothing on a floor imports it. Rooms on one floor do not import each other.

Nothing on a floor imports
``sim_bridge``: the station meets the simulator over MAVLink, and only the rigs on top put both in one process.

Every import counts, at the top of a module or inside a function, and there is no allow-list. On top of the
floors the module graph has no circle at all, inside a package or across. The checks are run on the tree and on a
copy of it with forbidden lines added, which they must report with file and line.
"""

from __future__ import annotations

import ast
import shutil
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "sim_bridge", "testbed")  # the project's top-level packages, whose imports are read
FLOORS = (
    ("gcs.core",),
    ("gcs.vehicle",),
    ("gcs.logs",),
    ("gcs.prediction",),
    ("gcs.planning",),
    ("gcs.link", "sim_bridge"),
    ("gcs.mission",),
    ("gcs.station",),
    ("gcs.calibration", "gcs.campaign", "gcs.demo"),
    ("gcs.cli",),
)
ONLY = {"sim_bridge": ("gcs.core", "gcs.vehicle")}  # rooms that import less than their floor allows
APART = ("sim_bridge",)  # rooms that only rooms on top import: the station reaches the simulator over MAVLink alone
TOP = len(FLOORS)


@dataclass(frozen=True)
class Violation:
    file: str
    line: int
    importer: str
    imported: str
    why: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.importer} imports {self.imported} ({self.why})"


def _within(module: str, room: str) -> bool:
    return module == room or module.startswith(room + ".")


def room_of(module: str) -> tuple[int, str | None]:
    """(floor, room) of a module; (TOP, None) for one on no floor."""
    for floor, rooms in enumerate(FLOORS):
        for room in rooms:
            if _within(module, room):
                return floor, room
    return TOP, None


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(tree: ast.AST, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, imported name) of every import in a module, relative ones resolved; ``from a import b`` gives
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


def allowed(importer: str, imported: str) -> str | None:
    """None if module ``importer`` may import ``imported``, else why not."""
    if not any(_within(imported, p) for p in PACKAGES):
        return None
    floor, room = room_of(importer)
    to_floor, to_room = room_of(imported)
    if room is None or room == to_room:
        return None
    if to_room in APART:
        return f"only what sits on top imports {to_room}"
    if room in ONLY:
        return None if any(_within(imported, r) for r in ONLY[room]) else f"{room} imports only {', '.join(ONLY[room])}"
    if to_floor == floor:
        return f"{room} and {to_room} share a floor"
    if to_floor > floor:
        return f"{to_room or imported} is above {room}"
    return None


@dataclass(frozen=True)
class Edge:
    file: str
    line: int
    importer: str
    imported: str  # a module of the project


def edges(root: Path) -> list[Edge]:
    """Every import of one of the project's modules by another, resolved to the module (``a.b.name`` -> ``a.b``)."""
    paths = {_module_name(root, p): p for package in PACKAGES for p in sorted((root / package).rglob("*.py"))}
    out = []
    for module, path in paths.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        seen = set()  # ``from a import b, c`` is one import of module a
        for line, name in imports(tree, module, path.name == "__init__.py"):
            while name and name not in paths:
                name = name.rpartition(".")[0]
            if name and name != module and (line, name) not in seen:
                seen.add((line, name))
                out.append(Edge(str(path.relative_to(root)), line, module, name))
    return out


def check(root: Path) -> list[Violation]:
    """Every import in ``root``'s project packages that goes against the floors."""
    return [Violation(e.file, e.line, e.importer, e.imported, why) for e in edges(root)
            if (why := allowed(e.importer, e.imported)) is not None]


def circles(root: Path) -> list[list[str]]:
    """Every set of modules that import each other round a circle (Tarjan's strongly connected components)."""
    graph: dict[str, set[str]] = {}
    for e in edges(root):
        graph.setdefault(e.importer, set()).add(e.imported)
        graph.setdefault(e.imported, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_every_import_points_down_the_floors():
    violations = check(ROOT)
    assert not violations, "\n".join(map(str, violations))


def test_no_modules_import_each_other_round_a_circle():
    assert circles(ROOT) == []


def test_what_sits_on_top_is_what_is_meant_to():
    """A new package or module lands on a floor by decision, never on top by default."""
    modules = {_module_name(ROOT, p) for package in PACKAGES for p in (ROOT / package).rglob("*.py")}
    on_top = {m.partition(".")[0] if m.startswith("testbed") else m for m in modules if room_of(m)[1] is None}
    assert on_top == {"gcs", "gcs.__main__", "gcs.console", "testbed"}


def test_the_checks_report_forbidden_lines_with_file_and_line(tmp_path):
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    station = tmp_path / "gcs" / "link" / "station.py"
    station.write_text(station.read_text() + "from sim_bridge import px4  # noqa\n")
    frames = tmp_path / "gcs" / "core" / "frames.py"  # a function-level import counts too
    frames.write_text(frames.read_text() + "\n\ndef _late():\n    from gcs.link import station  # noqa\n")
    apf = tmp_path / "gcs" / "planning" / "apf.py"
    apf.write_text(apf.read_text() + "from ..mission import executor  # noqa\n")  # relative, resolved first
    assert [str(v) for v in check(tmp_path)] == [
        f"gcs/core/frames.py:{len(frames.read_text().splitlines())}: gcs.core.frames imports gcs.link.station "
        "(gcs.link is above gcs.core)",
        f"gcs/link/station.py:{len(station.read_text().splitlines())}: gcs.link.station imports sim_bridge.px4 "
        "(only what sits on top imports sim_bridge)",
        f"gcs/planning/apf.py:{len(apf.read_text().splitlines())}: gcs.planning.apf imports gcs.mission.executor "
        "(gcs.mission is above gcs.planning)"]
    # two files of one package that import each other: no floor is broken, the circle is found
    a, b = tmp_path / "gcs" / "station" / "store.py", tmp_path / "gcs" / "station" / "oplog.py"
    a.write_text(a.read_text() + "\n\ndef _late():\n    from gcs.station import oplog  # noqa\n")
    b.write_text(b.read_text() + "\n\ndef _late():\n    from gcs.station.store import Store  # noqa\n")
    assert ["gcs.station.oplog", "gcs.station.store"] in circles(tmp_path)


def test_the_rules_edge_by_edge():
    assert allowed("gcs.mission.executor", "gcs.link.station") is None
    assert allowed("gcs.mission.executor", "sim_bridge.fleet") == "only what sits on top imports sim_bridge"
    assert allowed("gcs.station.manager", "testbed.virtual") == "testbed.virtual is above gcs.station"
    assert allowed("testbed.virtual", "sim_bridge.fleet") is None and allowed("testbed.virtual", "gcs.station") is None
    assert allowed("sim_bridge.fleet", "gcs.core.frames") is None and allowed("sim_bridge.fleet", "gcs.vehicle") is None
    assert allowed("sim_bridge.fleet", "gcs.planning.gridmap") == "sim_bridge imports only gcs.core, gcs.vehicle"
    assert allowed("gcs.link.station", "gcs.mission.fleet") == "gcs.mission is above gcs.link"
    assert allowed("gcs.logs.tlog", "gcs.link.replay") == "gcs.link is above gcs.logs"
    assert allowed("gcs.campaign.tasks", "gcs.demo") == "gcs.campaign and gcs.demo share a floor"
    assert allowed("gcs.cli", "gcs.demo") is None and allowed("gcs.core.px4", "numpy") is None
    assert allowed("gcs.core.scenario", "gcs.core.formation") is None  # inside a room anything goes but a circle
    assert room_of("gcs.station.api.app") == (7, "gcs.station") and room_of("testbed.virtual") == (TOP, None)
    # relative imports are resolved before they are judged
    tree = ast.parse("from ..link import station\nfrom . import frames\n")
    assert imports(tree, "gcs.core.px4", False) == [(1, "gcs.link.station"), (2, "gcs.core.frames")]
