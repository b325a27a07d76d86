"""The dependency rule of DESIGN.md 1, enforced: pure modules do no I/O, packages import only
downwards (shared_state <- planner <- agent <- sim_harness), and zenoh stays behind one seam."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("shared_state", "planner", "agent", "sim_harness")  # each may import only leftwards
# Pure: data in, data out. The two pure packages, the agent's protocol core (the node and
# the modules it is made of), uav-ctl's core and the harness's checkers (judged on hand-written
# histories).
PURE_PACKAGES = ("planner", "shared_state")
PURE_MODULES = ("agent/node.py", "agent/membership.py", "agent/servicing.py", "agent/events.py",
                "agent/verify.py", "agent/admission.py", "agent/budget.py", "agent/ctl/core.py",
                "agent/flight_rules.py",
                "sim_harness/checkers.py")
# The planner's thin shell (PyVRP keeps its I/O in read.py and cli.py the same way).
SHELL = {"planner/cli.py", "planner/fileio.py", "planner/draw.py"}
FORBIDDEN_MODULES = {
    "agent", "sim_harness", "zenoh", "time", "random", "socket", "os", "datetime",
    "subprocess", "threading", "asyncio", "pathlib", "io", "tempfile", "shutil", "logging",
    "sys", "signal", "select", "queue", "multiprocessing", "ctypes",
}
FORBIDDEN_CALLS = {"open", "print", "input"}
# The only module that imports zenoh: every session (agents, harness, tools) is opened there.
ZENOH_MODULES = {"agent/zenoh_transport.py"}


def sources(*dirs: str) -> list[Path]:
    return [p for d in dirs for p in sorted((ROOT / d).rglob("*.py"))]


def rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def pure_modules() -> list[Path]:
    files = [p for p in sources(*PURE_PACKAGES) if rel(p) not in SHELL]
    return files + [ROOT / m for m in PURE_MODULES]


def imported_modules(node: ast.AST) -> list[str]:
    """The absolute modules an import statement names ([] for any other node)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
        if node.module in PACKAGES:  # `from agent import events`: the submodules by name
            return [f"{node.module}.{a.name}" for a in node.names]
        return [node.module]
    return []


def imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    return [(getattr(n, "lineno", 0), name) for n in ast.walk(tree) for name in imported_modules(n)]


def violations(path: Path) -> list[str]:
    own = rel(path).split("/")[0]
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        line = node.lineno if isinstance(node, ast.stmt | ast.expr) else 0
        for name in imported_modules(node):
            top = name.split(".")[0]
            # the agent's pure modules may import each other (agent.events), not the shell
            if top in FORBIDDEN_MODULES and not (top == own == "agent" and name in AGENT_PURE):
                found.append(f"{rel(path)}:{line} imports {name}")
        if name_of_call(node) in FORBIDDEN_CALLS:
            found.append(f"{rel(path)}:{line} calls {name_of_call(node)}()")
        if isinstance(node, ast.Attribute) and node.attr == "random" and _is_np(node.value):
            found.append(f"{rel(path)}:{line} uses numpy's global RNG (np.random)")
    return found


AGENT_PURE = {m[:-3].replace("/", ".") for m in PURE_MODULES if m.startswith("agent/")} | {
    "agent.config"}  # AgentConfig: a validated frozen record (reads TOML only in load_toml)


def name_of_call(node: ast.AST) -> str | None:
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        return node.func.id
    return None


def _is_np(node: ast.AST) -> bool:
    return isinstance(node, ast.Name) and node.id in {"np", "numpy"}


def test_pure_modules_exist() -> None:
    missing = [m for m in PURE_MODULES if not (ROOT / m).is_file()]
    assert not missing and pure_modules(), f"pure modules missing: {missing}"


def test_pure_modules_do_no_io() -> None:
    bad = [v for p in pure_modules() for v in violations(p)]
    assert not bad, "pure modules must not do I/O:\n" + "\n".join(bad)


def test_packages_import_only_downwards() -> None:
    bad = []
    for i, pkg in enumerate(PACKAGES):
        above = set(PACKAGES[i + 1:]) | {"tests", "benchmarks"}
        for path in sources(pkg):
            for line, name in imports(path):
                if name.split(".")[0] in above:
                    bad.append(f"{rel(path)}:{line} imports {name}")
    assert not bad, "shared_state <- planner <- agent <- sim_harness:\n" + "\n".join(bad)


def test_exactly_the_transport_seams_import_zenoh() -> None:
    users = {rel(p) for p in sources(*PACKAGES)
             if any(name.split(".")[0] == "zenoh" for _, name in imports(p))}
    assert users == ZENOH_MODULES, f"zenoh must stay behind {sorted(ZENOH_MODULES)}: {sorted(users)}"


def test_key_expressions_are_formatted_in_one_module() -> None:
    bad = [f"{rel(p)}:{i + 1}" for p in sources(*PACKAGES) if rel(p) != "shared_state/keys.py"
           for i, line in enumerate(p.read_text().splitlines()) if 'f"uavfleet/' in line
           or "'uavfleet/" in line or '"uavfleet/' in line]
    assert not bad, "key expressions belong to shared_state/keys.py:\n" + "\n".join(bad)
