"""The package's architecture, read from the source (nothing is imported): each layer
imports only from the layers before it, no import cycle, and no quadjax import hidden
inside a function to dodge one. And CI runs the README's test command as written there."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "quadjax"
LAYERS = ["utils", "inference", "sim", "task", "policy", "rollout", "baseline", "agents", "runs", "report", "cli"]
"""quadjax's first-level names, lowest first. `inference` is the public path of policy.runtime."""
ENTRY_POINTS = {"quadjax.__main__", "quadjax.train", "quadjax.eval"}
"""`python -m` shims over quadjax.cli: they may import anything, and nothing imports them."""
SAME_LAYER = {("inference", "policy")}
"""(importer, imported) pairs of different names that sit on one level."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.AST, name: str, is_package: bool) -> list[tuple[str, ast.stmt]]:
    """(imported quadjax module or name, statement) for every import in `tree`."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")[: len(name.split(".")) - node.level + (1 if is_package else 0)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out += [(module, node)] + [(f"{module}.{a.name}", node) for a in node.names]
    return [(m, n) for m, n in out if m == "quadjax" or m.startswith("quadjax.")]


def _modules() -> dict[str, tuple[Path, ast.AST]]:
    return {_module_name(p): (p, ast.parse(p.read_text(), str(p))) for p in PACKAGE.rglob("*.py")}


def _layer(module: str) -> str:
    return module.split(".")[1] if module.count(".") else "__init__"


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph = {}
    for name, (path, tree) in modules.items():
        targets = {m for m, _ in _imports(tree, name, path.name == "__init__.py")}
        graph[name] = {m for m in targets if m in modules and m != name and not name.startswith(m + ".")}
    return graph


def test_every_module_sits_in_a_known_layer():
    unknown = {m for m in _graph() if _layer(m) not in LAYERS and m not in ENTRY_POINTS and m != "quadjax"}
    assert not unknown, f"modules outside the layers {LAYERS}: {sorted(unknown)} (add them to a layer)"


def test_imports_run_one_way_along_the_layers():
    wrong = []
    for name, targets in _graph().items():
        if name in ENTRY_POINTS or name == "quadjax":
            continue
        for target in targets:
            if target == "quadjax" or target in ENTRY_POINTS:
                wrong.append(f"{name} imports {target}")
                continue
            here, there = _layer(name), _layer(target)
            if here == there or (here, there) in SAME_LAYER:
                continue
            if LAYERS.index(there) > LAYERS.index(here):
                wrong.append(f"{name} ({here}) imports {target} ({there}), a later layer")
    assert not wrong, "imports against the order " + " -> ".join(LAYERS) + ":\n" + "\n".join(sorted(wrong))


def test_no_import_cycle():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_no_quadjax_import_inside_a_function():
    hidden = []
    for name, (path, tree) in _modules().items():
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for _, node in _imports(fn, name, path.name == "__init__.py"):
                    hidden.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}: {ast.unparse(node)}")
    assert not hidden, "quadjax imports inside functions:\n" + "\n".join(sorted(set(hidden)))


def test_the_checker_sees_a_backward_import(tmp_path):
    """The order test is not vacuous: a sim module importing the trainer is caught."""
    tree = ast.parse("from quadjax.agents.sac import trainer\n")
    [(target, _)] = [(m, n) for m, n in _imports(tree, "quadjax.sim.params", False) if m.endswith("trainer")]
    assert LAYERS.index(_layer(target)) > LAYERS.index(_layer("quadjax.sim.params"))


def test_ci_runs_the_readmes_test_command_as_written():
    """`.ci/run` is what a newcomer types: the quick start's test command, character for character."""
    root = PACKAGE.parent
    quick_start = (root / "README.md").read_text().split("## Quick start", 1)[1].split("```bash", 1)[1].split("```")[0]
    commands = [line for line in quick_start.splitlines() if line and not line.startswith("#")]
    assert len(commands) == 2 and commands[1].endswith("python -m pytest -q"), commands
    ci = [line for line in (root / ".ci" / "run").read_text().splitlines() if line and not line.startswith("#")]
    assert ci[-1] == commands[1]
    assert all(line.startswith(("set ", "cd ")) for line in ci[:-1]), ci  # nothing installed beside it
