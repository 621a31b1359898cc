"""The layers run one way: core, then ``baselines``, then ``agents``, then the tools.

The core is every module of ``formation_env`` but the tools: the math, the
paths, shapes and references, the scenarios, the simulator, the env
adapters and the policy interface. ``baselines`` import the core only;
``agents`` the core and ``baselines``; the tools (the evaluation harness
with the ``--policy`` resolver, comparison, plotting and the ``formation``
command) sit on top and may import everything. ``docs/layout.md`` names the
same core and tools (``test_the_layout_page_names_the_core_and_the_tools``).

Every way of naming a module counts (each edge of a report says which): an
``import`` statement at module level, inside a function or under
``TYPE_CHECKING``, and a string: ``"module:attribute"`` or a dotted module
path (the tables of ``formation_env.agents.kinds`` and of the ``--policy`` resolver,
entry
points), or any constant given to ``importlib.import_module`` or
``__import__``. The import graph of the three packages has no cycle.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("formation_env", "baselines", "agents")
TOOLS = ("formation_env.cli", "formation_env.evaluation")
"""Tool modules (and packages: their submodules are tools too)."""


class Edge(NamedTuple):
    """``source`` imports ``target`` at ``file:line``."""

    source: str
    target: str
    file: str  # relative to the root the modules were found under
    line: int
    context: str  # one of CONTEXTS

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}, {self.context}"
        return f"{self.source} -> {self.target} ({where})"


INSTALLED_AS = {
    "baselines": "formation_env.baselines",
    "agents": "formation_env.agents",
}
"""The repository's folders installed under another name (package-dir)."""


def module_name(path: Path, root: Path) -> str:
    """``pkg.mod`` of ``root/pkg/mod.py``; ``pkg`` of ``root/pkg/__init__.py``.

    The folders ``baselines/`` and ``agents/`` are the packages
    ``formation_env.baselines`` and ``formation_env.agents``.
    """
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[0] in INSTALLED_AS and root == ROOT:
        parts[0:1] = INSTALLED_AS[parts[0]].split(".")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def discover(root: Path, packages: Iterable[str]) -> dict[str, list[Path]]:
    """Every module of ``packages`` under ``root``: name to its file(s).

    A module and a package of the same name (one being split into the other)
    are both kept, so both files' imports count.
    """
    modules: dict[str, list[Path]] = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            modules.setdefault(module_name(path, root), []).append(path)
    return modules


def _project_module(name: str, modules: Mapping[str, object]) -> str | None:
    """The longest prefix of dotted ``name`` that is a project module."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        prefix = ".".join(parts[:end])
        if prefix in modules:
            return prefix
    return None


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:end]) for end in range(1, len(parts))]


CONTEXTS = ("module level", "in a function", "under TYPE_CHECKING", "by a string")
"""Where an import runs: on import, on a call, only for mypy, or when a string
naming the module is imported (``importlib``), on use."""

DOTTED = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*(:[A-Za-z_][\w.]*)?$")
"""A module path, with an optional ``:attribute``."""

IMPORTERS = ("import_module", "__import__", "find_spec")
"""Functions whose constant argument names a module to import."""


def _is_type_checking(test: ast.expr) -> bool:
    name = test.attr if isinstance(test, ast.Attribute) else getattr(test, "id", "")
    return name == "TYPE_CHECKING"


def _imports(node: ast.AST, context: str) -> Iterator[tuple[ast.stmt, str]]:
    """Every import statement under ``node``, with where it runs."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.Import, ast.ImportFrom)):
            yield child, context
        elif isinstance(child, ast.If) and _is_type_checking(child.test):
            for statement in child.body:
                yield from _imports(ast.Module([statement], []), CONTEXTS[2])
            for statement in child.orelse:
                yield from _imports(ast.Module([statement], []), context)
        else:
            inner = isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            yield from _imports(child, CONTEXTS[1] if inner else context)


def imported_names(
    tree: ast.AST, module: str, is_package: bool
) -> list[tuple[str, int, str]]:
    """Every module an import statement of ``tree`` names: line and context.

    Relative imports are resolved against ``module``; ``from X import y``
    names ``X.y``, which ``import_graph`` takes for ``X`` when ``y`` is not
    a module.
    """
    package = module.split(".") if is_package else module.split(".")[:-1]
    found: list[tuple[str, int, str]] = []
    for node, context in _imports(tree, CONTEXTS[0]):
        if isinstance(node, ast.Import):
            found.extend((a.name, node.lineno, context) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                stem = ".".join([*base, *([node.module] if node.module else [])])
            else:
                stem = node.module or ""
            found.extend((f"{stem}.{a.name}", node.lineno, context) for a in node.names)
    return found


def _documentation(tree: ast.AST) -> set[int]:
    """The ids of the string constants that are documentation (bare statements)."""
    return {
        id(node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
    }


def _imported_by_call(tree: ast.AST) -> set[int]:
    """The ids of the constants given to ``importlib.import_module`` and the like."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            function = node.func
            name = getattr(function, "attr", None) or getattr(function, "id", "")
            if name in IMPORTERS:
                found.update(id(a) for a in node.args if isinstance(a, ast.Constant))
    return found


def string_names(tree: ast.AST, modules: Mapping[str, object]) -> list[tuple[str, int]]:
    """The project modules strings of ``tree`` name: the name and the line.

    A string counts if it is ``module:attribute``, a dotted module path, or
    any name given to ``import_module``/``__import__``/``find_spec``, and its
    module is a project module; documentation strings do not.
    """
    skip = _documentation(tree)
    by_call = _imported_by_call(tree)
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Constant) and isinstance(node.value, str)):
            continue
        text = node.value
        if id(node) in skip or not DOTTED.match(text):
            continue
        if ":" not in text and "." not in text and id(node) not in by_call:
            continue  # a bare word ("agents") is not a module path
        module = text.partition(":")[0]
        if _project_module(module, modules) is not None:
            found.append((module, node.lineno))
    return found


def import_graph(modules: Mapping[str, list[Path]], root: Path) -> list[Edge]:
    """The project's import edges (an import of ``a.b.c`` runs ``a`` and ``a.b``).

    The packages a module enters by an import (the target's ancestors that
    are not its own) are edges too; a module's own package is not. Strings
    that name a module (``string_names``) are edges too. Of several imports
    of one target, the edge keeps the one that runs first (module level, in
    a function, under ``TYPE_CHECKING``, then by a string).
    """
    edges: dict[tuple[str, str], Edge] = {}
    for source, files in modules.items():
        own = {source, *_ancestors(source)}
        for file in files:
            tree = ast.parse(file.read_text(), str(file))
            is_package = file.name == "__init__.py"
            where = file.relative_to(root).as_posix()
            named = [(n, line, CONTEXTS[3]) for n, line in string_names(tree, modules)]
            for name, line, context in imported_names(tree, source, is_package) + named:
                target = _project_module(name, modules)
                if target is None:
                    continue
                entered = [a for a in _ancestors(target) if a in modules]
                for node in (target, *entered):
                    if node == source or (node != target and node in own):
                        continue
                    edge = Edge(source, node, where, line, context)
                    known = edges.get((source, node))
                    if known is None or CONTEXTS.index(context) < CONTEXTS.index(
                        known.context
                    ):
                        edges[(source, node)] = edge
    return list(edges.values())


def find_cycles(edges: Iterable[Edge]) -> list[list[Edge]]:
    """One cycle (a list of edges) per strongly connected set of modules."""
    graph: dict[str, dict[str, Edge]] = {}
    for edge in edges:
        graph.setdefault(edge.source, {})[edge.target] = edge
        graph.setdefault(edge.target, {})
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def connect(node: str) -> None:  # Tarjan's algorithm
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in graph[node]:
            if succ not in index:
                connect(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(component)

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(graph) + 100))
    try:
        for node in sorted(graph):
            if node not in index:
                connect(node)
    finally:
        sys.setrecursionlimit(limit)
    return [_cycle_in(graph, component) for component in components]


def _cycle_in(graph: Mapping[str, Mapping[str, Edge]], members: set[str]) -> list[Edge]:
    """A shortest cycle through the first member of a strongly connected set."""
    start = min(members)
    paths: dict[str, list[Edge]] = {start: []}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for succ, edge in sorted(graph[node].items()):
                if succ == start:
                    return [*paths[node], edge]
                if succ in members and succ not in paths:
                    paths[succ] = [*paths[node], edge]
                    following.append(succ)
        frontier = following
    raise AssertionError(f"{sorted(members)} is not strongly connected")


def is_tool(module: str) -> bool:
    """Whether ``module`` is a tool module (or inside a tool package)."""
    return any(module == t or module.startswith(f"{t}.") for t in TOOLS)


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(f"{package}.")


def is_core(module: str) -> bool:
    """Whether ``module`` is a core module of ``formation_env``."""
    top = module.partition(".")[0]
    return (
        top == "formation_env"
        and not is_tool(module)
        and not any(_within(module, p) for p in INSTALLED_AS.values())
    )


LAYERS = ("the core", "baselines", "agents", "the tools")
"""The layers, bottom up: each may import those below it, never one above."""


def layer(module: str) -> int:
    """The index in ``LAYERS`` of ``module``'s layer."""
    if is_core(module):
        return 0
    if is_tool(module):
        return 3
    for folder, package in INSTALLED_AS.items():
        if _within(module, package):
            return LAYERS.index(folder)
    return LAYERS.index(module.partition(".")[0])


def layer_violations(edges: Iterable[Edge]) -> list[Edge]:
    """The edges from a module to one of a layer above its own."""
    return [e for e in edges if layer(e.target) > layer(e.source)]


def _report(title: str, lines: Iterable[str]) -> str:
    return title + "\n  " + "\n  ".join(lines)


# ------------------------------------------------------------------ the checker


def test_the_checker_resolves_imports_and_finds_cycles(tmp_path):
    files = {
        "pkg/__init__.py": "from .core import f\n",
        "pkg/core.py": "import numpy\n\ndef f():\n    from .tool import run\n",
        "pkg/typed.py": "if TYPE_CHECKING:\n    from .tool.helper import g\n",
        "pkg/tool/__init__.py": "",
        "pkg/tool/run.py": "from ..core import f\nfrom . import helper\n",
        "pkg/tool/helper.py": "from pkg import core\n",
        "pkg/named.py": (
            '"""Names pkg.tool.run:main in its documentation only."""\n'
            'TABLE = {"run": "pkg.tool.run:main", "word": "pkg"}\n'
            "def load():\n"
            '    return importlib.import_module("pkg")\n'
        ),
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    modules = discover(tmp_path, ["pkg"])
    assert sorted(modules) == [
        "pkg",
        "pkg.core",
        "pkg.named",
        "pkg.tool",
        "pkg.tool.helper",
        "pkg.tool.run",
        "pkg.typed",
    ]
    edges = import_graph(modules, tmp_path)
    assert sorted((e.source, e.target) for e in edges) == [
        ("pkg", "pkg.core"),
        ("pkg.core", "pkg.tool"),  # entering the package runs its __init__
        ("pkg.core", "pkg.tool.run"),  # inside a function: counted
        ("pkg.named", "pkg"),  # the constant given to import_module
        ("pkg.named", "pkg.tool"),  # "pkg.tool.run:main" enters the package
        ("pkg.named", "pkg.tool.run"),  # "module:attribute"
        ("pkg.tool.helper", "pkg.core"),
        ("pkg.tool.run", "pkg.core"),
        ("pkg.tool.run", "pkg.tool.helper"),
        ("pkg.typed", "pkg.tool"),
        ("pkg.typed", "pkg.tool.helper"),
    ]
    (cycle,) = find_cycles(edges)
    assert [(e.source, e.target) for e in cycle] == [
        ("pkg.core", "pkg.tool.run"),
        ("pkg.tool.run", "pkg.core"),
    ]
    assert "pkg/core.py:4, in a function" in str(cycle[0])
    typed = [e for e in edges if e.source == "pkg.typed"]
    assert {e.context for e in typed} == {"under TYPE_CHECKING"}
    named = [e for e in edges if e.source == "pkg.named"]
    assert {e.context for e in named} == {"by a string"}
    assert "pkg/named.py:2, by a string" in str(
        next(e for e in named if e.target == "pkg.tool.run")
    )


def test_the_project_graph_is_found():
    modules = discover(ROOT, PACKAGES)
    assert {
        "formation_env.policy",
        "formation_env.env",
        "formation_env.baselines.rhlf",
    } <= set(modules)
    pairs = {(e.source, e.target) for e in import_graph(modules, ROOT)}
    assert ("formation_env.baselines.rhlf", "formation_env.policy") in pairs
    assert (
        "formation_env.agents.gain_schedule_training",
        "formation_env.baselines",
    ) in pairs
    assert ("formation_env.evaluation.rollout", "formation_env.env") in pairs


# ------------------------------------------------------------------ the project


def test_no_import_cycles():
    cycles = find_cycles(import_graph(discover(ROOT, PACKAGES), ROOT))
    assert not cycles, _report(
        "import cycles:",
        (" ; ".join(str(e) for e in cycle) for cycle in cycles),
    )


def test_the_core_imports_no_tool_baseline_or_agent():
    violations = [
        e
        for e in layer_violations(import_graph(discover(ROOT, PACKAGES), ROOT))
        if is_core(e.source)
    ]
    assert not violations, _report(
        "core modules importing (or naming) tools, baselines or agents:",
        (str(e) for e in violations),
    )


def test_each_layer_imports_only_the_layers_below():
    violations = layer_violations(import_graph(discover(ROOT, PACKAGES), ROOT))
    assert not violations, _report(
        f"imports of a layer above (the layers, bottom up: {', '.join(LAYERS)}):",
        (
            f"{e}: {LAYERS[layer(e.source)]} -> {LAYERS[layer(e.target)]}"
            for e in violations
        ),
    )


def _named_modules(text: str, start: str, end: str) -> set[str]:
    """The ``formation_env`` modules named in backquotes between two bullets."""
    part = text[text.index(start) : text.index(end)]
    names = set(re.findall(r"`(\w+)`", part))
    return {
        f"formation_env.{name}"
        for name in names
        if (ROOT / "formation_env" / f"{name}.py").is_file()
        or (ROOT / "formation_env" / name / "__init__.py").is_file()
    }


def test_the_layout_page_names_the_core_and_the_tools():
    text = (ROOT / "docs" / "layout.md").read_text()
    core = _named_modules(text, "- `formation_env/`, the core:", "the tools on top")
    tools = _named_modules(text, "the tools on top", "- `baselines/`")
    modules = {
        name
        for name in discover(ROOT, ["formation_env"])
        if name.count(".") == 1 and not name.startswith("formation_env.__")
    }
    assert tools == set(TOOLS), "docs/layout.md's tools are not the test's TOOLS"
    assert core == {m for m in modules if is_core(m)}, (
        "docs/layout.md's core is not the test's: "
        f"not named {sorted({m for m in modules if is_core(m)} - core)}, "
        f"named but not core {sorted(core - {m for m in modules if is_core(m)})}"
    )


def _loaded_after(statement: str, prefixes: Iterable[str]) -> list[str]:
    prefixes = list(prefixes)
    code = (
        "import sys\n"
        f"{statement}\n"
        f"prefixes = {prefixes!r}\n"
        "print('\\n'.join(sorted(m for m in sys.modules if any(\n"
        "    m == p or m.startswith(p + '.') for p in prefixes))))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return result.stdout.split()


def test_importing_agents_loads_no_tool_and_no_ray():
    loaded = _loaded_after(
        "import formation_env.agents",
        [
            "formation_env.cli",
            "formation_env.evaluation",
            "formation_env.evaluation.comparison",
            "ray",
        ],
    )
    assert not loaded, f"import formation_env.agents loaded {loaded}"


def test_importing_the_env_loads_no_torch_baselines_or_agents():
    loaded = _loaded_after(
        "import formation_env",
        [
            "torch",
            "formation_env.baselines",
            "formation_env.agents",
            "baselines",
            "agents",
        ],
    )
    assert not loaded, f"import formation_env loaded {loaded}"
