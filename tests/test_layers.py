"""The package's layering: lower layers never import upper ones, and no module imports form a
cycle. Read from the source with ``ast`` (imports inside functions count too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "skinlearn"

# Bottom to top; a module may import its own layer's package and anything below.
LAYERS: list[set[str]] = [
    {"__init__", "config", "frames", "realtime", "kinematics"},
    {"sim"},
    {"rig"},
    {"record"},
    {"data", "calibrate"},
    {"train", "control"},
    {"deploy"},
    {"demo"},
    {"cli", "__main__"},
]
# Same layer, but one side must never need the other: the controller runs without torch.
FORBIDDEN = {("control", "train"), ("data", "calibrate"), ("calibrate", "data")}


def _layer(part: str) -> int:
    return next(i for i, names in enumerate(LAYERS) if part in names)


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"] or ["__init__"]
        out[".".join(["skinlearn", *parts])] = path
    return out


def _imports(path: Path, module: str) -> set[str]:
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("skinlearn")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            if name.startswith("skinlearn"):
                found.add(name)
                found |= {f"{name}.{a.name}" for a in node.names}
    return found


def _part(module: str) -> str:
    return module.split(".")[1] if "." in module else "__init__"


MODULES = _modules()
GRAPH = {m: {i for i in _imports(p, m) if i in MODULES and i != m} for m, p in MODULES.items()}


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_only_from_its_layer_or_below(module: str) -> None:
    here = _part(module)
    for imported in GRAPH[module]:
        there = _part(imported)
        if there == here:
            continue
        assert _layer(there) <= _layer(here), f"{module} imports {imported} (a layer above)"
        assert (here, there) not in FORBIDDEN, f"{module} imports {imported}"


def test_no_import_cycles() -> None:
    """Top-level imports only: a cycle there breaks import order and readability alike."""
    top: dict[str, set[str]] = {}
    for m, p in MODULES.items():
        tree = ast.parse(p.read_text())
        names = set()
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module)
                names |= {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
        top[m] = {n for n in names if n in MODULES and n != m}
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in top[m]:
            if state.get(n) == 1:
                raise AssertionError(" → ".join([*path[path.index(n) :], n]))
            if n not in state:
                visit(n, [*path, n])
        state[m] = 2

    for m in sorted(top):
        if m not in state:
            visit(m, [m])
