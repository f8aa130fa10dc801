"""The rooms import one way: core ← ros ← telemetry ← nodes; sweep on the core; cli on top."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "quasirigid_sim"
# room → the rooms it may import from (besides itself)
ALLOWED = {
    "core": set(),
    "ros": {"core"},
    "telemetry": {"core", "ros"},
    "sweep": {"core", "progress"},
    "nodes": {"core", "ros", "telemetry"},
    "progress": set(),
}


def _room(module: str) -> str:
    return module.split(".")[0]


def _imports(path: Path) -> set[str]:
    """Modules of quasirigid_sim imported by a file, as 'room.sub...'."""
    rel = path.relative_to(PACKAGE).with_suffix("")
    package = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                target = ".".join([*base, node.module] if node.module else base)
            elif node.module and node.module.startswith("quasirigid_sim."):
                target = node.module.removeprefix("quasirigid_sim.")
            else:
                continue
            if target:
                out.add(target)
            else:   # `from .. import x`: the package root
                out.update(alias.name for alias in node.names)
    return out


def test_rooms_import_only_downward():
    wrong = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE)
        if len(rel.parts) == 1:
            continue   # cli.py, paper.py, __init__.py: the top ties the rooms
        room = rel.parts[0]
        for target in _imports(path):
            other = _room(target)
            if other != room and other in ALLOWED and other not in ALLOWED[room]:
                wrong.append(f"{rel} imports {target}")
    assert not wrong, wrong


def test_core_imports_no_ros():
    for path in (PACKAGE / "core").rglob("*.py"):
        tree = ast.parse(path.read_text())
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert not {m for m in names if m.split(".")[0] in ("rclpy", "rcl_interfaces", "mcap", "rerun")}, path


def test_no_module_cycle_inside_the_core():
    graph = {}
    for path in (PACKAGE / "core").glob("*.py"):
        graph[path.stem] = {t.split(".")[1] for t in _imports(path) if t.startswith("core.") and "." in t}
    seen, stack = set(), set()

    def visit(node, trail):
        assert node not in stack, " → ".join([*trail, node])
        if node in seen:
            return
        stack.add(node)
        for nxt in graph.get(node, ()):
            visit(nxt, [*trail, node])
        stack.discard(node)
        seen.add(node)

    for node in graph:
        visit(node, [])
