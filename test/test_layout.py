"""The package's import graph: no cycles, and imports run from higher layers to lower ones only.

The graph is read from the sources (``ast``), every import counted, those inside functions too:
a lazy import that closes a cycle is still a cycle for the reader.
"""

import ast
from pathlib import Path

import stl_pi2_ros

PKG = Path(stl_pi2_ros.__file__).resolve().parent

#: Layers, lowest first. A module may import its own layer's modules only within its own
#: subpackage, and any lower layer's modules.
LAYERS = [
    {"_version", "errors", "signals"},
    {"kernels"},
    {"core"},
    {"scenario"},
    {"recording"},
    {"training"},
    {"graph", "deploy"},
    {"security"},
    {"plotting"},
    {"experiments"},
    {"nodes"},
    {"cli", "__init__"},
]
RANK = {top: i for i, layer in enumerate(LAYERS) for top in layer}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def import_graph() -> dict[str, set[str]]:
    """``{module: {imported modules of this package}}``, dotted names relative to the package."""
    paths = {module_name(p): p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts}
    graph = {}
    for mod, path in paths.items():
        here = mod.split(".") if mod else []
        if not is_package(path):
            here = here[:-1]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here[:len(here) - (node.level - 1)] if node.level > 1 else here
                    base = ".".join(base + ([node.module] if node.module else []))
                elif node.module and node.module.split(".")[0] == "stl_pi2_ros":
                    base = node.module.partition(".")[2]
                else:
                    continue
                for alias in node.names:
                    sub = f"{base}.{alias.name}" if base else alias.name
                    targets.append(sub if sub in paths else base)
            elif isinstance(node, ast.Import):
                targets += [a.name.partition(".")[2] for a in node.names
                            if a.name.split(".")[0] == "stl_pi2_ros"]
            for t in targets:
                while t and t not in paths:
                    t = t.rpartition(".")[0]
                if t != mod:
                    edges.add(t)
        graph[mod] = edges
    return graph


def top(mod: str) -> str:
    return mod.split(".")[0] if mod else "__init__"


def test_every_module_has_a_layer():
    missing = {top(m) for m in import_graph()} - set(RANK)
    assert not missing, f"modules without a layer in LAYERS: {missing}"


def test_no_import_cycle():
    graph = import_graph()
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                cycle = stack[stack.index(n):] + [n]
                raise AssertionError("import cycle: " +
                                     " -> ".join(c or "stl_pi2_ros" for c in cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_imports_run_downwards():
    bad = []
    for mod, edges in import_graph().items():
        for n in edges:
            a, b = top(mod), top(n)
            if a == b:
                continue
            if RANK[b] >= RANK[a]:
                bad.append(f"{mod or 'stl_pi2_ros'} (layer {RANK[a]}) imports "
                           f"{n or 'stl_pi2_ros'} (layer {RANK[b]})")
    assert not bad, "\n".join(sorted(bad))


def test_the_graph_sees_known_edges():
    """The reader of imports works: edges the code certainly has are found."""
    g = import_graph()
    assert "core.stl.task" in g["core.stl"]
    assert "kernels.jit" in g["core.rollout"]
    assert "training.runner" in g[""]
    assert "scenario.loader" in g["scenario"]


def test_public_api_unchanged():
    import stl_pi2_ros as sp
    for name in ("load_scenario", "Scenario", "train", "TrainResult", "Trainer", "evaluate",
                 "ConfigError", "ShapeError", "__version__"):
        assert hasattr(sp, name), name
