"""The import graph of ``sb3_dsr``, ``envs`` and ``benchmarks`` has no cycles, and its layers only point down.

The layers, bottom to top (:data:`FLOORS`): the library (its foundation, DrQ, the algorithms built on DrQ, the
``sb3_dsr`` package that re-exports them), the environments (``envs``), the rl-zoo3 integration
(``sb3_dsr.zoo``) and the research harness (``sb3_dsr.experiments``, ``sb3_dsr.analysis``, ``benchmarks``). A
module may import its own floor and the floors below it, never one above (:func:`upward_imports`); nothing below
the zoo reads ``sys.argv`` (:func:`test_nothing_below_the_zoo_reads_the_command_line`).

The graph is built from the source with :mod:`ast`, without importing anything, so that a cycle fails here and
not only when some entry point happens to import the modules in an unlucky order. What counts as an edge
``A -> B`` (both modules of the two packages):

* every ``import B`` and ``from B import name`` in ``A``, at module level *and inside functions or methods*: a
  deferred import hides a cycle from the interpreter but not from the layering, so it counts;
* imports under ``if TYPE_CHECKING:`` count too: they never run, but a module that needs a higher module's
  class even for its annotations is not below it (name what it needs with a ``Protocol`` instead);
* relative imports resolved against ``A``'s package (``from .x import y``, ``from .. import z``);
* ``from P import name`` goes to the submodule ``P.name`` when there is one, to the module that defines ``name``
  when ``P``'s ``__init__`` re-exports it lazily through its ``_PUBLIC_NAMES`` map (PEP 562), else to ``P``.

Importing ``P.sub`` also runs the ``__init__`` of every package above it; that implicit edge is not counted
(a submodule importing its own package's ``__init__`` is the normal shape of a package), only the explicit one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("sb3_dsr", "envs")
LAYERED = ("sb3_dsr", "envs", "benchmarks")
CYCLE = [["p.a", "p.b", "p.a"]]
#: The floors, bottom to top: (name, the module prefixes on it). A module is on the floor of its longest prefix.
FLOORS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("sb3_dsr.extras", "sb3_dsr.common", "sb3_dsr.augmentations", "sb3_dsr.buffers")),
    ("drq", ("sb3_dsr.drq",)),
    # BaselineDrQ (DrQ with CURL's and PAD's settings) is under common/ for the path its CenterCropEncoder has
    # in saved CURL and PAD models (pickled in their policy_kwargs); it is built on DrQ, so it is on this floor.
    ("algorithms", ("sb3_dsr.drq_dsr", "sb3_dsr.curl", "sb3_dsr.pad", "sb3_dsr.svea", "sb3_dsr.common.baseline")),
    ("library", ("sb3_dsr",)),  # the package itself: its lazy re-exports of the algorithms
    ("envs", ("envs",)),
    ("zoo", ("sb3_dsr.zoo",)),
    ("research", ("sb3_dsr.experiments", "sb3_dsr.analysis", "benchmarks")),
)


def module_files(package: str, root: Path = REPO) -> dict[str, Path]:
    """Map every module of ``package`` under ``root`` (an ``__init__`` under its package's name) to its file."""
    files = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        files[".".join(parts)] = path
    return files


def _lazy_exports(tree: ast.Module) -> dict[str, str]:
    """A package ``__init__``'s ``_PUBLIC_NAMES = {"name": "module", ...}`` map, empty when it has none."""
    for node in tree.body:
        if (
            isinstance(node, ast.Assign)
            and any(isinstance(target, ast.Name) and target.id == "_PUBLIC_NAMES" for target in node.targets)
            and isinstance(node.value, ast.Dict)
        ):
            return {
                key.value: value.value
                for key, value in zip(node.value.keys, node.value.values, strict=True)
                if isinstance(key, ast.Constant) and isinstance(value, ast.Constant)
            }
    return {}


def import_graph(packages: tuple[str, ...] = PACKAGES, root: Path = REPO) -> dict[str, set[str]]:
    """The edges ``module -> modules it imports`` among the modules of ``packages`` under ``root``."""
    files: dict[str, Path] = {}
    for package in packages:
        files.update(module_files(package, root))
    trees = {module: ast.parse(path.read_text(), filename=str(path)) for module, path in files.items()}
    lazy = {module: _lazy_exports(tree) for module, tree in trees.items()}

    def target(package: str, name: str) -> str | None:
        """Where ``from package import name`` leads among our modules."""
        if f"{package}.{name}" in files:
            return f"{package}.{name}"
        if name in lazy.get(package, {}):
            return lazy[package][name]
        return package if package in files else None

    graph: dict[str, set[str]] = {module: set() for module in files}
    for module, tree in trees.items():
        is_package = files[module].name == "__init__.py"
        for node in ast.walk(tree):  # every statement, in functions and ``if TYPE_CHECKING:`` blocks too
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            if isinstance(node, ast.Import):
                graph[module].update(alias.name for alias in node.names if alias.name in files)
                continue
            if node.level:  # relative: ``from .`` is this module's package (the module itself for an __init__)
                anchor = module.split(".")
                drop = node.level - 1 if is_package else node.level
                base = ".".join(anchor[: len(anchor) - drop] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                lead = target(base, alias.name)
                if lead is not None:
                    graph[module].add(lead)
        graph[module].discard(module)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted: the modules that
    import one another in a circle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph[node]):
            if succ not in index:
                connect(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            connect(node)
    return sorted(components)


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One shortest closed import path ``[a, b, ..., a]`` through each circle of :func:`strongly_connected`."""
    return [_cycle_through(graph, set(component)) for component in strongly_connected(graph)]


def _cycle_through(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """One closed path ``[a, b, ..., a]`` inside a strongly connected component (breadth-first from its first)."""
    start = min(component)
    parents: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for node in frontier:
            for succ in sorted(graph[node] & component):
                if succ == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(parents[path[-1]])
                    return [*reversed(path), start]
                if succ not in parents:
                    parents[succ] = node
                    following.append(succ)
        frontier = following
    raise AssertionError(f"{sorted(component)} is not strongly connected")


def floor_of(module: str, floors: tuple[tuple[str, tuple[str, ...]], ...] = FLOORS) -> int:
    """The index in ``floors`` of ``module``'s floor (its longest matching prefix); an error if it has none."""
    best: tuple[int, int] | None = None
    for index, (_, prefixes) in enumerate(floors):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > best[0]):
                best = (len(prefix), index)
    if best is None:
        raise AssertionError(f"{module} is on no floor of FLOORS: add its package to one")
    return best[1]


def upward_imports(graph: dict[str, set[str]], floors: tuple[tuple[str, tuple[str, ...]], ...] = FLOORS) -> list[str]:
    """Every edge of ``graph`` from a module to one on a higher floor, as ``"a (floor) -> b (floor)"``.

    An edge to a package that contains the module (``from sb3_dsr import __version__`` in ``sb3_dsr.common.x``)
    is the ``__init__`` that importing the module runs anyway, and is not counted; a name that such a package
    re-exports lazily leads to the module defining it (:func:`import_graph`), whose floor counts.
    """
    names = [name for name, _ in floors]
    found = []
    for module in sorted(graph):
        for target in sorted(graph[module]):
            if module.startswith(target + "."):
                continue
            low, high = floor_of(module, floors), floor_of(target, floors)
            if high > low:
                found.append(f"{module} ({names[low]}) -> {target} ({names[high]})")
    return found


def test_graph_sees_the_imports_it_must() -> None:
    """The graph builder finds edges of each kind (absolute, relative, deferred, lazy re-export), so an empty
    cycle list below means no cycles, not a builder that sees nothing."""
    graph = import_graph()
    assert "sb3_dsr.buffers" in graph["sb3_dsr.drq_dsr.drq_dsr"]
    assert len(graph) > 40
    assert sum(len(edges) for edges in graph.values()) > 80


@pytest.mark.parametrize(
    ("sources", "expected"),
    [
        ({"a": "from . import b\n", "b": "def f():\n    from .a import x\n"}, [["p.a", "p.b", "p.a"]]),
        ({"a": "import p.b\n", "b": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import p.a\n"}, CYCLE),
        ({"a": "import p.b\n", "b": "import os\nfrom . import c\n", "c": "from .. import p\n"}, []),
        ({"a": "from p import thing\n", "b": "import p.a\n", "__init__": '_PUBLIC_NAMES = {"thing": "p.b"}\n'}, CYCLE),
        ({"a": "import p.b\n", "b": "import p.c\n", "c": "class C:\n    def f(self):\n        import p.a\n"}, None),
    ],
)
def test_cycle_detection_on_hand_built_packages(
    tmp_path: Path, sources: dict[str, str], expected: list[list[str]]
) -> None:
    """A deferred relative import closes a cycle, so does a TYPE_CHECKING-only one and one through a lazy
    re-export of ``_PUBLIC_NAMES``; a submodule importing its package's ``__init__`` (which imports nothing)
    does not; a longer circle through a method's import is named in import order."""
    package = tmp_path / "p"
    package.mkdir()
    (package / "__init__.py").write_text(sources.pop("__init__", ""))
    for name, text in sources.items():
        (package / f"{name}.py").write_text(text)
    expected = [["p.a", "p.b", "p.c", "p.a"]] if expected is None else expected
    assert find_cycles(import_graph(("p",), tmp_path)) == expected


def test_no_import_cycles() -> None:
    """No module of ``sb3_dsr`` or ``envs`` imports, directly or through others, a module that imports it."""
    graph = import_graph()
    circles = [
        f"{', '.join(component)} (e.g. {' -> '.join(cycle)})"
        for component, cycle in zip(strongly_connected(graph), find_cycles(graph), strict=True)
    ]
    assert not circles, "modules that import one another in a circle: " + "; ".join(circles)


def test_layers_only_point_down() -> None:
    """No module imports one on a higher floor (deferred and TYPE_CHECKING imports count): the library never the
    environments, the zoo or the research harness; the environments never the zoo; the zoo never the harness."""
    graph = import_graph(LAYERED)
    assert {floor_of(module) for module in graph} == set(range(len(FLOORS)))  # every floor has modules
    assert "sb3_dsr.zoo.runs" in graph["sb3_dsr.experiments.runner"]  # the harness uses the zoo: a downward edge
    upward = upward_imports(graph)
    assert not upward, "imports that run up the layers (see FLOORS): " + "; ".join(upward)


@pytest.mark.parametrize(
    ("sources", "expected"),
    [
        ({"low": "def f():\n    from p import high\n", "high": "import p.low\n"}, ["p.low (low) -> p.high (high)"]),
        ({"low": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from p.high import X\n"}, None),
        ({"high": "from p.low import x\n", "low": "x = 1\n"}, []),
        ({"low": "from . import high\n"}, ["p.low (low) -> p.high (high)"]),
        ({"low": "from p import version\n"}, []),
    ],
)
def test_upward_imports_on_hand_built_packages(tmp_path: Path, sources: dict[str, str], expected: list[str]) -> None:
    """A deferred import, a TYPE_CHECKING one and a relative one from a lower floor to a higher one are found; a
    higher floor's import of a lower one is not."""
    package = tmp_path / "p"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "high.py").write_text("X = 1\n")
    for name, text in sources.items():
        (package / f"{name}.py").write_text(text)
    floors = (("low", ("p.low",)), ("high", ("p.high", "p")))
    expected = ["p.low (low) -> p.high (high)"] if expected is None else expected
    assert upward_imports(import_graph(("p",), tmp_path), floors) == expected


def test_nothing_below_the_zoo_reads_the_command_line() -> None:
    """The library and the environments behave the same whatever program runs them: no ``sys.argv`` there (the
    zoo and the research harness own their command lines)."""
    zoo = next(index for index, (name, _) in enumerate(FLOORS) if name == "zoo")
    readers = []
    for module, path in {**module_files("sb3_dsr"), **module_files("envs")}.items():
        if floor_of(module) >= zoo:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr == "argv" and getattr(node.value, "id", None) == "sys":
                readers.append(f"{module}:{node.lineno}")
    assert not readers, f"sys.argv read below the zoo: {readers}"


def _module_level_names(tree: ast.Module) -> set[str]:
    """The names a module binds at its top level: definitions, assignments and imports."""
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names.update(target.id for target in targets if isinstance(target, ast.Name))
        elif isinstance(node, ast.Import | ast.ImportFrom):
            names.update((alias.asname or alias.name).split(".")[0] for alias in node.names)
    return names


def test_lazy_re_exports_name_the_modules_that_define_them() -> None:
    """Every ``_PUBLIC_NAMES`` entry of a package ``__init__`` points at a module that has the name, so moving a
    function between modules cannot leave ``sb3_dsr.<package>.<name>`` pointing at its old home."""
    files = {**module_files("sb3_dsr"), **module_files("envs")}
    checked = 0
    for module, path in files.items():
        for name, home in _lazy_exports(ast.parse(path.read_text())).items():
            assert home in files, f"{module}._PUBLIC_NAMES[{name!r}] names {home}, which is not a module here"
            assert name in _module_level_names(ast.parse(files[home].read_text())), (
                f"{module}._PUBLIC_NAMES[{name!r}] = {home!r}, which does not define {name}"
            )
            checked += 1
    assert checked > 30


def test_the_buffer_is_pickled_under_its_public_path() -> None:
    """Pickles (``save_replay_buffer``, checkpoints) name ``sb3_dsr.buffers.SequenceReplayBuffer``, the path of
    the buffer from before it was split into modules: old pickles load, and new ones load in older checkouts."""
    import pickle

    import numpy as np
    from gymnasium import spaces

    from sb3_dsr.buffers import SequenceReplayBuffer

    buffer = SequenceReplayBuffer(8, spaces.Box(0, 255, (3, 4, 4), np.uint8), spaces.Box(-1, 1, (1,)), device="cpu")
    frames = np.arange(2 * 48, dtype=np.uint8).reshape(2, 1, 3, 4, 4)
    buffer.add(frames[0], frames[1], np.zeros((1, 1)), np.ones(1), np.zeros(1), [{}])
    data = pickle.dumps(buffer)
    assert b"sb3_dsr.buffers.windows" not in data and b"sb3_dsr.buffers.storage" not in data
    loaded = pickle.loads(data)
    assert type(loaded) is SequenceReplayBuffer and SequenceReplayBuffer.__module__ == "sb3_dsr.buffers"
    assert np.array_equal(loaded.sample(1).next_observations.numpy(), frames[1])


def test_every_test_file_is_on_a_layer() -> None:
    """Every test file is in the folder of one of the package's layers (conftest.py TEST_LAYERS), none elsewhere,
    so that ``pytest tests/library`` (``make test-lib``) runs all the library's tests."""
    import conftest

    assert conftest.TEST_LAYERS == ("library", "envs", "zoo", "research")
    folders = {path.relative_to(REPO / "tests").parts[:-1] for path in (REPO / "tests").rglob("test_*.py")}
    assert folders == {(layer,) for layer in conftest.TEST_LAYERS}, "test files outside tests/<layer>/"
    for layer in conftest.TEST_LAYERS:
        assert (REPO / "tests" / layer / "__init__.py").is_file(), f"tests/{layer} is not a package"
