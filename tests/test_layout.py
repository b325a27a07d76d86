"""The dependency rule of DESIGN.md 1: the pure packages touch no clock, network, disk or RNG."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PURE = ("planner", "shared_state")
# The planner's thin shell (PyVRP keeps its I/O in read.py and cli.py the same way).
SHELL = {"planner/cli.py", "planner/fileio.py", "planner/draw.py"}
FORBIDDEN_MODULES = {
    "agent", "sim_harness", "zenoh", "time", "random", "socket", "os", "datetime",
    "subprocess", "threading", "asyncio", "pathlib", "io", "tempfile", "shutil", "logging",
}
FORBIDDEN_CALLS = {"open", "print", "input"}


def pure_modules() -> list[Path]:
    files = [p for pkg in PURE for p in sorted((ROOT / pkg).rglob("*.py"))]
    return [p for p in files if p.relative_to(ROOT).as_posix() not in SHELL]


def imported_modules(node: ast.AST) -> list[str]:
    """The absolute modules an import statement names ([] for any other node)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
        return [node.module]
    return []


def violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        line = node.lineno if isinstance(node, ast.stmt | ast.expr) else 0
        for name in imported_modules(node):
            if name.split(".")[0] in FORBIDDEN_MODULES:
                found.append(f"{path.name}:{line} imports {name}")
        if name_of_call(node) in FORBIDDEN_CALLS:
            found.append(f"{path.name}:{line} calls {name_of_call(node)}()")
        if isinstance(node, ast.Attribute) and node.attr == "random" and _is_np(node.value):
            found.append(f"{path.name}:{line} uses numpy's global RNG (np.random)")
    return found


def name_of_call(node: ast.AST) -> str | None:
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        return node.func.id
    return None


def _is_np(node: ast.AST) -> bool:
    return isinstance(node, ast.Name) and node.id in {"np", "numpy"}


def test_pure_packages_exist() -> None:
    assert pure_modules(), "planner/ and shared_state/ must contain modules"


def test_pure_packages_do_no_io() -> None:
    bad = [v for p in pure_modules() for v in violations(p)]
    assert not bad, "pure packages must not do I/O:\n" + "\n".join(bad)


def test_only_a_few_agent_modules_touch_zenoh() -> None:
    users = sorted(
        p.relative_to(ROOT).as_posix()
        for p in (ROOT / "agent").rglob("*.py")
        if any(name.split(".")[0] == "zenoh"
               for n in ast.walk(ast.parse(p.read_text())) for name in imported_modules(n))
    )
    assert len(users) <= 3, f"zenoh should stay behind the transport seam, imported by: {users}"
