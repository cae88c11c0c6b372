"""The house's plan holds: nothing imports upward (robots ← tasks, retarget, sim ← wbc), each room of
``wbc`` imports only what its package docstring allows, nothing but the CLI imports the benchmarks,
and no folder holds more than a dozen modules. Read from the sources' import statements (ast), so a
new import that breaks the plan fails here before it tangles the rooms."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robots", "tasks", "retarget", "sim", "wbc")
ROBOTS = {"robots", "robots.numerics", "robots.devices", "robots.arms"}
EVERYTHING = (
    ROBOTS | {"tasks", "retarget", "sim"} | {f"wbc.{p.name}" for p in (ROOT / "wbc").iterdir() if p.is_dir()}
)
#: Room → the rooms it may import (besides itself).
ALLOWED = {
    "robots": {"robots.numerics", "robots.arms"},
    "robots.numerics": set(),
    "robots.arms": {"robots.numerics"},
    "robots.devices": {"robots", "robots.numerics"},
    "tasks": ROBOTS,
    "retarget": ROBOTS,
    "sim": ROBOTS,
    "wbc.timing": set(),
    "wbc.link": ROBOTS,
    "wbc.ik": ROBOTS | {"tasks"},
    "wbc.control": ROBOTS | {"tasks", "retarget", "wbc.ik"},
    "wbc.record": ROBOTS | {"tasks", "sim"},
    "wbc.runtime": EVERYTHING - {"wbc.bench", "wbc.runtime"},
    "wbc.bench": EVERYTHING,
    "wbc": EVERYTHING,  # the CLI, the public API and the dataset commands
}


def _room(module: str) -> str:
    """The room a dotted module name lives in: a subpackage of robots/ or wbc/, else its package."""
    parts = module.split(".")
    if parts[0] in ("robots", "wbc") and len(parts) > 1 and (ROOT / parts[0] / parts[1]).is_dir():
        return f"{parts[0]}.{parts[1]}"
    return parts[0]


def _imports() -> dict[str, set[tuple[str, str]]]:
    """Room → {(imported room, importing module)} over every module of the five packages."""
    found: dict[str, set[tuple[str, str]]] = defaultdict(set)
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            room = _room(module)
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    if name.split(".")[0] in PACKAGES and _room(name) != room:
                        found[room].add((_room(name), module))
    return found


IMPORTS = _imports()


@pytest.mark.parametrize("room", sorted(ALLOWED))
def test_each_room_imports_only_what_its_floor_allows(room):
    wrong = sorted(
        (target, module) for target, module in IMPORTS.get(room, ()) if target not in ALLOWED[room]
    )
    assert not wrong, f"{room} imports upward or sideways: {wrong}"


def test_every_room_is_in_the_plan():
    assert set(IMPORTS) <= set(ALLOWED), f"rooms without a rule: {sorted(set(IMPORTS) - set(ALLOWED))}"


def test_only_the_command_line_imports_the_benchmarks():
    users = {module for room, edges in IMPORTS.items() if room != "wbc.bench" for target, module in edges
             if target == "wbc.bench"}  # fmt: skip
    assert users == {"wbc.cli"}, sorted(users)


@pytest.mark.parametrize(
    "folder", sorted({p.parent for package in PACKAGES for p in (ROOT / package).rglob("__init__.py")})
)
def test_no_folder_holds_more_than_a_dozen_modules(folder):
    modules = [p for p in folder.glob("*.py") if p.name != "__init__.py"]
    assert len(modules) <= 12, f"{folder.relative_to(ROOT)}: {len(modules)} modules"
    assert (folder / "__init__.py").read_text(encoding="utf-8").startswith('"""'), "say what the room owns"
