"""The layers the imports show, read from the source with ``ast``: no import cycle, an env package that imports
neither ``agents``, nor ``baselines``, nor the harness, and no private name that crosses a module outside tests.

The import graph holds every ``import`` and ``from ... import`` of the installed packages (slam_gym, agents,
baselines), at any depth in a file (inside functions too: a lazy import is still a dependency), relative imports
resolved. ``from pkg import name`` is an edge to ``pkg.name`` where that is a module, else to ``pkg``; the implicit
import of a parent package (``import a.b.c`` also runs ``a`` and ``a.b``) is not an edge. An import under
``if TYPE_CHECKING:`` is an edge for the layers (an env module names no agent type either) but not for the cycles:
it never runs, and it is how a module annotates with the type of a module that imports it.

The env package is every ``slam_gym`` module outside :data:`HARNESS` and other than the package root (which holds
the lazy ``slam_gym.evaluate``). A new harness module joins :data:`HARNESS`; a new env module needs nothing.
"""

from __future__ import annotations

import ast
import importlib.util
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("slam_gym", "agents", "baselines")
ENV_ROOT = "slam_gym"
#: the harness: the agent registry, the episode runner, evaluation and the leaderboard, the CLI, reproductions and
#: benchmarks (each with its submodules, should it become a package)
HARNESS = ("slam_gym.registry", "slam_gym.evaluation", "slam_gym.leaderboard", "slam_gym.cli",
           "slam_gym.reproduce", "slam_gym.bench")
ABOVE_ENV = ("agents", "baselines")  # packages the env package never imports
SCRIPTS = REPO / "scripts"


# ---- the graph -------------------------------------------------------------------------------------------------


def package_dirs(names=PACKAGES) -> dict[str, Path]:
    """{package: its folder} of the packages as this interpreter imports them (the installed ones)."""
    out = {}
    for name in names:
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.submodule_search_locations, f"package {name} is not importable"
        out[name] = Path(list(spec.submodule_search_locations)[0])
    return out


def module_files(dirs: dict[str, Path]) -> dict[str, Path]:
    """{dotted module name: file} of every ``.py`` file under each package folder."""
    out = {}
    for name, folder in dirs.items():
        for path in sorted(folder.rglob("*.py")):
            parts = [name, *path.relative_to(folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _typing_only(tree: ast.AST) -> set[int]:
    """ids of the import nodes inside ``if TYPE_CHECKING:`` (or ``typing.TYPE_CHECKING``) blocks."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING"):
            out |= {id(n) for stmt in node.body for n in ast.walk(stmt) if isinstance(n, (ast.Import, ast.ImportFrom))}
    return out


def imported_names(module: str, path: Path) -> list[tuple[int, str, str | None, bool]]:
    """Every import of a file as ``(line, module, name, typing_only)``, at any depth, relative imports resolved:
    ``import a.b`` gives ``(line, "a.b", None, ...)``, ``from a import b`` ``(line, "a", "b", ...)`` (``b`` a name or
    a module of ``a``); ``typing_only``: under ``if TYPE_CHECKING:``."""
    tree = ast.parse(path.read_text(), str(path))
    typing_only = _typing_only(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name, None, id(node) in typing_only) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if _is_package(path) else module.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            out += [(node.lineno, source, alias.name, id(node) in typing_only) for alias in node.names]
    return sorted(out)


def import_target(source: str, name: str | None, known) -> str:
    """The module an import reaches: ``source.name`` where that is a module in ``known``, else ``source``."""
    if name is not None and f"{source}.{name}" in known:
        return f"{source}.{name}"
    return source


def import_graph(files: dict[str, Path], typing: bool = True) -> dict[str, set[str]]:
    """{module: the modules of ``files`` it imports}; an import of something below a module (a name the module
    file does not define as a submodule) is an edge to that module; imports of other packages are left out.
    ``typing=False``: without the imports under ``if TYPE_CHECKING:`` (the graph of what runs)."""
    graph = {m: set() for m in files}
    for module, path in files.items():
        for _, source, name, typing_only in imported_names(module, path):
            if typing_only and not typing:
                continue
            target = import_target(source, name, files)
            while target not in files and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in files and target != module:
                graph[module].add(target)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[tuple[list[str], list[str]]]:
    """One cycle per strongly connected component of more than one module (Tarjan): ``(chain, others)``, the chain
    of module names that starts and ends at the component's first module in sorted order (``[a, b, c, a]``, the
    shortest such cycle) and the component's modules that chain leaves out."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    out = []
    for comp in components:
        chain = _cycle_through(min(comp), comp, graph)
        out.append((chain, sorted(comp - set(chain))))
    return sorted(out)


def _cycle_through(start: str, comp: set[str], graph: dict[str, set[str]]) -> list[str]:
    """The shortest cycle from ``start`` back to it inside its component (breadth first), ``[start, ..., start]``."""
    parent, frontier, last = {}, [start], None
    while last is None:  # a component of more than one module holds a cycle through each of its modules
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    last = v
                    break
                if w not in parent:
                    parent[w] = v
                    nxt.append(w)
            if last is not None:
                break
        frontier = nxt
    path, v = [start], last
    while v != start:
        path.append(v)
        v = parent[v]
    path.append(start)
    return path[::-1]


def _within(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def is_harness(module: str) -> bool:
    return _within(module, HARNESS)


def is_env(module: str) -> bool:
    """Whether a module belongs to the env package: ``slam_gym`` below its root, outside the harness."""
    return module.startswith(ENV_ROOT + ".") and not is_harness(module)


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """``"a imports b"`` for every edge from an env module to ``agents``, ``baselines``, the harness, or the package
    root (which reaches the harness through the lazy ``slam_gym.evaluate``)."""
    bad = []
    for module in sorted(graph):
        if is_env(module):
            for target in sorted(graph[module]):
                if _within(target, ABOVE_ENV) or is_harness(target) or target == ENV_ROOT:
                    bad.append(f"{module} imports {target}")
    return bad


def chains(cycles) -> list[str]:
    """The cycles of :func:`find_cycles` as text: ``"a -> b -> a"``, plus ``" (in one cycle group with c, d)"``."""
    return [" -> ".join(chain) + (f" (in one cycle group with {', '.join(others)})" if others else "")
            for chain, others in cycles]


# ---- private names ---------------------------------------------------------------------------------------------


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_crossings(files: dict[str, Path], known=None) -> list[str]:
    """Where a private name crosses a module, as ``"path:line: what"``:

    - ``from x import _name``, x another module (a private *module* imported this way counts by the next rule);
    - an import of a private module (a path segment starting with ``_``) from outside the package that holds it;
    - ``obj._attr`` where obj is not ``self``, ``cls`` or ``super()``.

    Dunder names are public. ``known``: the module names that are modules (default: those of ``files``).
    """
    known = set(files) if known is None else set(known)
    out = []
    for module, path in sorted(files.items()):
        where = path.relative_to(REPO) if path.is_relative_to(REPO) else path
        found = []
        for line, source, name, _ in imported_names(module, path):
            target = import_target(source, name, known)
            if name is not None and _private(name) and target == source:
                found.append((line, f"from {source} import {name} (a private name of another module)"))
                continue
            parts = target.split(".")
            for i, part in enumerate(parts):
                holder = ".".join(parts[:i])
                if _private(part) and holder and not _within(module, [holder]):
                    found.append((line, f"imports {target} (a private module of {holder})"))
                    break
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and _private(node.attr):
                v = node.value
                if isinstance(v, ast.Name) and v.id in ("self", "cls"):
                    continue
                if isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id == "super":
                    continue
                found.append((node.lineno, f"{ast.unparse(v)}.{node.attr} (a private attribute)"))
        out += [f"{where}:{line}: {what}" for line, what in sorted(found)]
    return out


def script_files() -> dict[str, Path]:
    """{module name: file} of the scripts, named as they import each other (the folder is on their path)."""
    return {p.stem: p for p in sorted(SCRIPTS.glob("*.py"))}


# ---- the checks on this project --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def files() -> dict[str, Path]:
    return module_files(package_dirs())


@pytest.fixture(scope="module")
def graph(files) -> dict[str, set[str]]:
    return import_graph(files)


@pytest.fixture(scope="module")
def runtime_graph(files) -> dict[str, set[str]]:
    return import_graph(files, typing=False)


def test_the_graph_is_read_from_the_installed_packages(files, graph):
    import agents
    import slam_gym

    assert files["slam_gym"] == Path(slam_gym.__file__) and files["agents"] == Path(agents.__file__)
    assert {"slam_gym.env", "slam_gym.kernels.ekf", "agents.phd.filter", "baselines.network"} <= set(files)
    # edges the code is known to hold: a relative import, an absolute one, one inside a function
    assert "slam_gym.backend" in graph["slam_gym.env"]
    assert "slam_gym.problem" in graph["agents.nn"]
    assert "slam_gym.evaluation" in graph["slam_gym"]  # the lazy evaluate


def test_no_import_cycle(runtime_graph):
    assert chains(find_cycles(runtime_graph)) == []


def test_the_env_package_imports_no_agent_and_no_harness(graph):
    assert layer_violations(graph) == []
    assert {m for m in graph if is_env(m)} >= {"slam_gym.env", "slam_gym.registration", "slam_gym.recorded",
                                              "slam_gym.kernels.pairs", "slam_gym.problem"}


def test_import_slam_gym_loads_no_harness_and_no_agent(files):
    """What the graph says, at run time: every env module imports, and neither it nor ``import slam_gym`` loads a
    harness module, ``agents`` or ``baselines`` (``slam_gym.evaluate`` is imported on first use)."""
    compiled = importlib.util.find_spec("numba") is not None  # the kernels' modules need the numba extra
    env_modules = sorted(m for m in files if is_env(m) and (compiled or not m.startswith("slam_gym.kernels.")))
    code = textwrap.dedent(f"""
        import importlib, sys
        for m in {env_modules!r}:
            importlib.import_module(m)
        top = ("agents", "baselines") + {HARNESS!r}
        print(sorted(m for m in sys.modules if any(m == t or m.startswith(t + ".") for t in top)))
        import slam_gym
        print(slam_gym.evaluate.__module__)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "[]"
    assert is_harness(out[1])  # the lazy evaluate still works


def test_no_private_name_crosses_a_module(files):
    """Outside tests: slam_gym, agents, baselines and scripts."""
    scripts = script_files()
    assert private_crossings(files) == []
    assert private_crossings(scripts, known=set(scripts) | set(files)) == []


# ---- the checks on a planted tree: they fail where they should -------------------------------------------------


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))


@pytest.fixture
def planted(tmp_path) -> dict[str, Path]:
    """A tiny slam_gym / agents pair with a cycle, layer violations and private crossings planted."""
    _write(tmp_path, {
        "slam_gym/__init__.py": "from .problem import NEW\n",
        "slam_gym/problem.py": "NEW = -1\n_SECRET = 1\n",
        "slam_gym/kernels/__init__.py": "",
        "slam_gym/kernels/ekf.py": "from .. import problem\nfrom ..problem import NEW\n",
        "slam_gym/env.py": """
            import numpy as np
            import slam_gym.kernels.ekf
            from . import problem, registry_free

            def act():
                from agents.nn import decide   # a lazy import is still an edge
                return decide
            """,
        "slam_gym/registry_free.py": "from slam_gym.a import x\n",
        "slam_gym/a.py": "from . import b\nx = 1\n",
        "slam_gym/b.py": "from .c import y\nfrom . import d\n",
        "slam_gym/d.py": "from .a import x\n",
        "slam_gym/sc.py": "from . import helpers\n",
        "slam_gym/helpers.py": """
            from typing import TYPE_CHECKING

            if TYPE_CHECKING:  # annotations only: a layer edge, not a run-time one
                from agents.nn import Agent
                from .sc import Sc
            """,
        "slam_gym/c.py": "import slam_gym.registry_free\ny = 2\n",
        "slam_gym/metrics.py": "from slam_gym import NEW\nfrom slam_gym.cli import main\n",
        "slam_gym/cli.py": "import agents\nfrom .registry_free import x\n\ndef main():\n    pass\n",
        "agents/__init__.py": "",
        "agents/_common.py": "def helper():\n    pass\n",
        "agents/nn.py": """
            from ._common import helper
            from slam_gym.problem import _SECRET
            import slam_gym.env as env

            class Agent(Base):
                def act(self, p):
                    self._cache = p._frame, self.metrics._add
                    super()._build()
                    return cls._x, p.__class__, helper._private
            def decide():
                pass
            """,
        "scripts/tool.py": "from agents._common import helper\nimport _shared\n",
        "scripts/_shared.py": "",
    })
    return module_files({"slam_gym": tmp_path / "slam_gym", "agents": tmp_path / "agents"})


def test_the_graph_resolves_relative_lazy_and_from_imports(planted):
    g = import_graph(planted)
    # `import numpy` is left out; `import slam_gym.kernels.ekf` is one edge (its parents are not); `from . import
    # problem` names a module, `from ..problem import NEW` the module that holds NEW; the lazy import counts
    assert g["slam_gym.env"] == {"slam_gym.kernels.ekf", "slam_gym.problem", "slam_gym.registry_free", "agents.nn"}
    assert g["slam_gym.kernels.ekf"] == {"slam_gym.problem"}
    assert g["slam_gym.metrics"] == {"slam_gym", "slam_gym.cli"}  # NEW is no module: an edge to the package
    assert g["agents.nn"] == {"agents._common", "slam_gym.problem", "slam_gym.env"}
    assert g["slam_gym"] == {"slam_gym.problem"}


def test_a_planted_cycle_is_reported_as_a_chain(planted):
    g = import_graph(planted, typing=False)
    # the shortest chain of each group, and the group's other modules
    assert chains(find_cycles(g)) == [
        "agents.nn -> slam_gym.env -> agents.nn",
        "slam_gym.a -> slam_gym.b -> slam_gym.d -> slam_gym.a (in one cycle group with slam_gym.c, "
        "slam_gym.registry_free)",
    ]
    g["slam_gym.env"].discard("agents.nn")
    g["slam_gym.b"].discard("slam_gym.d")
    assert chains(find_cycles(g)) == [
        "slam_gym.a -> slam_gym.b -> slam_gym.c -> slam_gym.registry_free -> slam_gym.a"]
    g["slam_gym.registry_free"].discard("slam_gym.a")
    assert find_cycles(g) == []
    # with the imports under TYPE_CHECKING, the annotation-only cycle shows
    assert "slam_gym.helpers -> slam_gym.sc -> slam_gym.helpers" in chains(find_cycles(import_graph(planted)))


def test_planted_layer_violations_are_found(planted):
    assert layer_violations(import_graph(planted)) == [
        "slam_gym.env imports agents.nn",
        "slam_gym.helpers imports agents.nn",  # for annotations only: still a layer edge
        "slam_gym.metrics imports slam_gym",
        "slam_gym.metrics imports slam_gym.cli",
    ]  # the harness (cli) may import agents


def test_planted_private_crossings_are_found(planted, tmp_path):
    found = [s.split(": ", 1)[1] for s in private_crossings(planted)]
    assert found == [
        "from slam_gym.problem import _SECRET (a private name of another module)",  # agents.nn
        "p._frame (a private attribute)",
        "self.metrics._add (a private attribute)",
        "helper._private (a private attribute)",  # not cls._x, super()._build, self._cache or p.__class__
    ]
    # inside its package a private module is fine (agents.nn imports agents._common); from outside it is not
    scripts = {p.stem: p for p in sorted((tmp_path / "scripts").glob("*.py"))}
    found = [s.split(": ", 1)[1] for s in private_crossings(scripts, known=set(scripts) | set(planted))]
    assert found == ["imports agents._common (a private module of agents)"]  # `import _shared`: a sibling's
