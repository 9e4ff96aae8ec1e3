"""The package's architecture, read from the source (nothing is imported): each layer
imports only from the layers before it, no import cycle, and no quadjax import hidden
inside a function to dodge one. CI runs the README's test command as written there, and the
docs, docstrings and notebooks name only files and quadjax modules that exist."""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import quadjax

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


# -- References in the docs ---------------------------------------------------------------------
ROOT = PACKAGE.parent
DOC_FILES = ["README.md", "pyproject.toml", "docs/*.md", "notebooks/*.ipynb", "policies/*.md", "train/**/*.toml",
             "quadjax/**/*.py", "benchmarks/*.py", "benchmarks/*.md", "experiments/**/*.py", "experiments/**/README.md",
             "tests/*.py"]
"""Where a newcomer reads a path or a module name (this file aside: it holds the checker's examples of
stale names). CHANGELOG.md and experiments/robust/RESULTS.md are
records: they name files where they were then (the RESULTS header says so)."""
SOURCE_DIRS = ("quadjax", "benchmarks", "experiments", "tests", "docs", "train", "notebooks", ".ci")
"""Paths under these are checked; eval/ and policies/ also hold outputs that commands write."""
NOT_PATHS = {"quadjax/SingleRotorFailure-v0"}
"""Names shaped like paths that are not: the Gymnasium id."""
PLACEHOLDER_STEMS = {"NAME", "PRESET"}
"""File names that stand for any (train/NAME.toml: a preset)."""
DATA_PACKAGES = {"quadjax.presets", "quadjax.presets.pipelines", "quadjax.assets"}
"""Packages pyproject.toml maps from data folders (train/, quadjax/assets/)."""
PATH = re.compile(r"(?<![\w/.-])((?:" + "|".join(re.escape(d) for d in SOURCE_DIRS) + r")/[\w./-]*[\w/])")
DOTTED = re.compile(r"(?<![\w.])quadjax(?:\.\w+)+")
FILE_SUFFIXES = {"json", "jsonl", "csv", "npz", "toml", "md", "py", "msgpack", "png", "gif", "mp4", "xml"}


def _stale_paths(text: str) -> set[str]:
    """Repository paths in `text` that do not exist (placeholders like train/NAME.toml skipped)."""
    found = {m.group(1).rstrip(".") for m in PATH.finditer(text)}
    return {p for p in found - NOT_PATHS if Path(p).stem not in PLACEHOLDER_STEMS and not (ROOT / p).exists()}


def _module_file(parts: list[str]) -> Path | None:
    path = ROOT.joinpath(*parts)
    return next((f for f in (path / "__init__.py", path.with_suffix(".py")) if f.exists()), None)


@functools.cache
def _defined(path: Path) -> dict[str, set[str] | None]:
    """A module's top-level names (a class: its methods and fields; else None), star imports followed."""
    names: dict[str, set[str] | None] = {}
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.ClassDef):
            names[node.name] = {n.name for n in node.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
            names[node.name] |= {t.id for n in node.body if isinstance(n, (ast.Assign, ast.AnnAssign))
                                 for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
                                 if isinstance(t, ast.Name)}
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            names[node.name] = None
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                names.update({n.id: None for n in ast.walk(target) if isinstance(n, ast.Name)})
        elif isinstance(node, ast.ImportFrom) and any(a.name == "*" for a in node.names):
            names.update(_defined(_module_file(node.module.split("."))))
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update({(a.asname or a.name).split(".")[0]: None for a in node.names})
    return names


def _resolves(ref: str) -> bool:
    """Whether `quadjax.a.b.c` names a module, a name defined in one, or a method or field of its class."""
    parts = ref.split(".")
    if ref in DATA_PACKAGES or parts[-1] in FILE_SUFFIXES:
        return True
    if len(parts) > 1 and parts[1] in quadjax._LAZY:  # a top-level name (loaded lazily): where it lives
        return _resolves(f"{quadjax._LAZY[parts[1]]}.{'.'.join(parts[1:])}")
    for k in range(len(parts), 0, -1):
        if (module := _module_file(parts[:k])) is not None:
            rest = parts[k:]
            if not rest or rest[0].startswith("__"):
                return True
            names = _defined(module)
            if rest[0] not in names:
                return False
            members = names[rest[0]]
            return len(rest) == 1 or members is None or rest[1] in members
    return False


def test_the_docs_name_files_and_modules_that_exist():
    """A path or a `quadjax.` name in the docs, docstrings or notebooks that a move left behind."""
    stale = []
    for pattern in DOC_FILES:
        for path in sorted(ROOT.glob(pattern)):
            if ".venv" in path.parts or "__pycache__" in path.parts or path == Path(__file__).resolve():
                continue  # this file's own examples of stale names, below
            text, where = path.read_text(), path.relative_to(ROOT)
            stale += [f"{where}: {p} (no such file)" for p in sorted(_stale_paths(text))]
            stale += [f"{where}: {r} (no such module or name)" for r in
                      sorted({m.group(0).rstrip(".") for m in DOTTED.finditer(text)}) if not _resolves(r)]
    assert not stale, "stale references:\n" + "\n".join(stale)


MARKDOWN_FILES = ["README.md", "CHANGELOG.md", "docs/*.md", "policies/*.md", "benchmarks/*.md", "experiments/**/*.md"]
LINK = re.compile(r"\]\(((?:[^()\s#]*?\.md)?)#([^)\s]+)\)")
"""A Markdown link to a heading: [text](file.md#anchor), or (#anchor) in the same file."""


def _anchors(text: str) -> set[str]:
    """The anchors GitHub gives a Markdown file's headings: lower case, punctuation but - and _ dropped,
    spaces as hyphens, a repeated heading numbered (-1, -2); fenced code left out."""
    anchors, seen, fenced = set(), {}, False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"#{1,6}\s+(.*?)\s*$", line)):
            slug = re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-")
            anchors.add(f"{slug}-{seen[slug]}" if slug in seen else slug)
            seen[slug] = seen.get(slug, 0) + 1
    return anchors


def test_the_docs_link_to_headings_that_exist():
    """A link to a section (RESULTS.md#training-speed-...) that a renamed heading left pointing nowhere."""
    broken, links = [], 0
    for pattern in MARKDOWN_FILES:
        for path in sorted(ROOT.glob(pattern)):
            if ".venv" in path.parts:
                continue
            for m in LINK.finditer(path.read_text()):
                target, links = (path.parent / m.group(1)) if m.group(1) else path, links + 1
                if not target.is_file() or m.group(2) not in _anchors(target.read_text()):
                    broken.append(f"{path.relative_to(ROOT)}: {m.group(0)}")
    assert links > 10 and not broken, "links to no heading:\n" + "\n".join(broken)
    assert _anchors("# A b\n```\n# not a heading\n```\n## Training speed (`benchmarks/x.py`)\n# A b\n") == {
        "a-b", "training-speed-benchmarksxpy", "a-b-1"}


def test_the_reference_checker_sees_a_moved_file_and_a_moved_name():
    """Not vacuous: the old flat paths of moved code are caught, their new ones pass."""
    assert _stale_paths("see `quadjax/baseline.py` and quadjax/report/mjcf.py") == {"quadjax/baseline.py"}
    assert _stale_paths("train/NAME.toml, quadjax/SingleRotorFailure-v0") == set()
    assert not _resolves("quadjax.mjcf.model_xml") and _resolves("quadjax.report.mjcf.model_xml")
    assert not _resolves("quadjax.rollout.engine.no_such_name")
    assert _resolves("quadjax.inference.Policy") and _resolves("quadjax.task.env.QuadrotorEnv.step")
    assert _resolves("quadjax.run_maneuver") and _resolves("quadjax.Policy.load") and not _resolves("quadjax.no_such")


def test_every_top_level_name_resolves():
    """`quadjax.X` for every name `quadjax` lists (loaded lazily: a moved name fails only when used)."""
    import quadjax

    assert {"Policy", "PolicyFileError", "run_maneuver", "maneuver_metrics", "run_cases", "numpy_controller",
            "load_policy", "train", "load_preset"} <= set(quadjax.__all__)
    missing = [name for name in quadjax.__all__ if getattr(quadjax, name, None) is None]
    assert not missing, missing
