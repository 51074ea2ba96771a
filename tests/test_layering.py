"""The package's import graph (docs/layout.md, "Layers"): no cycle, and no module imports a higher layer.

Every module of ``exo_daemon`` is parsed (not imported), and every ``import`` statement counts: at the
top, inside a function (a lazy import still ties the modules together) and under ``TYPE_CHECKING``
(a type is a dependency too). Importing a submodule is not counted as importing its package's
``__init__``.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "exo_daemon"

#: Lowest first, in the order the data flows (CAN frames → sample set → state → features → GVFs →
#: policy → decision → Zenoh). A module belongs to the layer of its longest listed prefix. The pipeline
#: chains state to policy, and the decision takes its result, so the decision sits above it.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("ground floor", ("exo_daemon", "exo_daemon.sample_set", "exo_daemon.config", "exo_daemon.runtime")),
    (
        "inputs",
        (
            "exo_daemon.canbus",
            "exo_daemon.datasets",
            "exo_daemon.recording.schemas",
            "exo_daemon.recording.reader",
            "exo_daemon.recording.ticks",
        ),
    ),
    ("state", ("exo_daemon.state",)),
    ("features", ("exo_daemon.features",)),
    ("gvf", ("exo_daemon.gvf",)),
    ("policy", ("exo_daemon.policy",)),
    ("pipeline", ("exo_daemon.pipeline", "exo_daemon.model")),
    ("decision", ("exo_daemon.decision",)),
    ("zenoh_link", ("exo_daemon.zenoh_link",)),
    ("training", ("exo_daemon.training",)),
    ("evaluation", ("exo_daemon.evaluation",)),
    ("daemon", ("exo_daemon.daemon", "exo_daemon.recording")),
    ("operations", ("exo_daemon.reliability", "exo_daemon.bench", "exo_daemon.dashboard")),
    (
        "command line",
        ("exo_daemon.cli", "exo_daemon.cli_options", "exo_daemon.training_cli", "exo_daemon.evaluation.cli"),
    ),
)


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _owner(name: str) -> str:
    """The module that ``import name`` runs last: ``name`` itself, or the nearest enclosing module."""
    while name not in MODULES:
        name = name.rpartition(".")[0]
    return name


def _targets(module: str, node: ast.Import | ast.ImportFrom) -> Iterator[str]:
    if isinstance(node, ast.Import):
        yield from (alias.name for alias in node.names)
        return
    base = node.module or ""
    if node.level:
        package = module.split(".")
        if MODULES[module].name != "__init__.py":
            package.pop()
        package = package[: len(package) - (node.level - 1)]
        base = ".".join([*package, *([node.module] if node.module else [])])
    for alias in node.names:  # ``from pkg import mod`` imports the module pkg.mod
        yield f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base


def import_graph() -> dict[str, dict[str, int]]:
    """module → {imported module: line of the first import}, modules of ``exo_daemon`` only."""
    graph: dict[str, dict[str, int]] = {m: {} for m in MODULES}
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for target in _targets(module, node):
                if target.split(".")[0] != "exo_daemon":
                    continue
                owner = _owner(target)
                if owner != module:
                    graph[module].setdefault(owner, node.lineno)
    return graph


def layer_of(module: str) -> int:
    """The layer of ``module``'s longest listed prefix; -1 if none (``exo_daemon`` names only the package's
    own ``__init__``, not every module)."""
    best, level = "", -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            inside = module.startswith(prefix + ".") and prefix != "exo_daemon"
            if (module == prefix or inside) and len(prefix) > len(best):
                best, level = prefix, i
    return level


def _cycle(graph: dict[str, dict[str, int]]) -> list[str] | None:
    """One import cycle as a path of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1 on the path, 2 done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                return [*path[path.index(t) :], t]
            if t not in state and (found := visit(t)):
                return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


GRAPH = import_graph()


def test_the_graph_sees_top_level_lazy_and_type_only_imports() -> None:
    """The parser finds the kinds of import this test relies on (else an empty graph would pass)."""
    assert "exo_daemon.config" in GRAPH["exo_daemon.pipeline"]  # top of the module
    assert "exo_daemon.daemon.run" in GRAPH["exo_daemon.cli"]  # inside a function
    assert "exo_daemon.pipeline" in GRAPH["exo_daemon.decision.checks"]  # under TYPE_CHECKING
    assert "exo_daemon.datasets.errors" in GRAPH["exo_daemon.evaluation.replay"]  # absolute from-import
    assert "exo_daemon.datasets.resample" in GRAPH["exo_daemon.datasets.hugadb"]  # relative from-import
    assert sum(len(t) for t in GRAPH.values()) > 200


def test_layers_are_found_by_the_longest_prefix() -> None:
    assert layer_of("exo_daemon.evaluation.cli") == len(LAYERS) - 1
    assert LAYERS[layer_of("exo_daemon.evaluation.sources")][0] == "evaluation"
    assert LAYERS[layer_of("exo_daemon")][0] == "ground floor"
    assert layer_of("exo_daemon.not_listed") == -1


def test_a_cycle_is_found() -> None:
    assert _cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b": 1}, "b": {}, "c": {"a": 1, "b": 1}}) is None


@pytest.mark.parametrize("module", sorted(MODULES))
def test_every_module_has_a_layer(module: str) -> None:
    assert layer_of(module) >= 0, f"{module}: no layer; add it to LAYERS here and to docs/layout.md"


def test_no_import_cycle() -> None:
    cycle = _cycle(GRAPH)
    assert cycle is None, "import cycle: " + " → ".join(cycle or ())


def test_no_module_imports_a_higher_layer() -> None:
    upward = [
        f"{m}:{line} imports {t} ({LAYERS[layer_of(t)][0]} above {LAYERS[layer_of(m)][0]})"
        for m, targets in sorted(GRAPH.items())
        for t, line in sorted(targets.items())
        if layer_of(t) > layer_of(m)
    ]
    assert not upward, "\n".join(upward)


def test_the_installed_package_holds_no_developer_tools() -> None:
    """The test VMs' drivers live in the checkout's tools/, not in the package."""
    assert not (PACKAGE / "devtools").exists()
    assert (PACKAGE.parent / "tools" / "vm.py").is_file()
