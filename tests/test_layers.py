"""The package's layer order (docs/architecture.md), enforced by walking every import with ast.

Function-level imports count too: a lazy import is still a dependency. A layer
may import itself and the layers listed for it, nothing else of the package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import cariface

PACKAGE = Path(cariface.__file__).parent

_BASE = {"utils", "conf"}
ALLOWED: dict[str, set[str]] = {
    "utils": {"conf"},
    "conf": set(),
    "version": set(),  # the package's version string
    "geometry": set(),  # pure math: nothing of the package, not even utils
    "utils.testing": _BASE | {"geometry"},
    "assets": _BASE | {"geometry"},
    "synth": _BASE | {"geometry", "assets"},
    "space": _BASE | {"geometry", "assets"},
    "data": _BASE | {"geometry", "assets", "synth"},
    # leaves of eval below the network: the metric definitions (validation logs val/nme_iod with
    # them), the oracle-box reference shapes (the L-PCA and ERT rows start from them) and drawing
    "eval.metrics": _BASE | {"geometry"},
    "eval.baselines": _BASE | {"geometry", "eval.metrics"},
    "eval.plots": _BASE | {"geometry", "eval.metrics"},
    "model": _BASE | {"geometry", "assets", "space", "data", "eval.metrics", "eval.baselines"},
    "detect": _BASE | {"geometry", "assets", "synth", "data"},
    # picture -> face box -> crop -> network -> refinement -> mesh step (from fit) -> Prediction -> files
    "inference": _BASE | {"geometry", "data", "model", "detect", "fit", "eval.plots"},
    "eval": _BASE | {"geometry", "assets", "space", "data", "model", "inference", "eval.metrics", "eval.baselines",
                     "eval.plots"},
    "callbacks": _BASE | {"geometry", "assets", "space", "data", "model", "inference", "eval", "eval.metrics",
                          "eval.baselines", "eval.plots"},
    # fitting a model to given landmarks sits beside eval (docs/fitting.md)
    "fit": _BASE | {"geometry", "assets", "space", "data", "model", "eval.metrics"},
}
ENTRY_POINTS = {"train", "evaluate", "predict", "export", "slurm_preview", "api", "__init__"}  # may import every layer


def layer_of(module: str) -> str:
    """``cariface.a.b.c`` -> its layer name (``utils.testing`` and the eval leaves ``eval.metrics``,
    ``eval.baselines``, ``eval.plots`` are layers of their own)."""
    parts = module.split(".")[1:]
    if not parts:
        return "__init__"
    if parts[:2] in (["utils", "testing"], ["eval", "metrics"], ["eval", "baselines"], ["eval", "plots"]):
        return ".".join(parts[:2])
    return parts[0]


def module_name(path: Path, root: Path = PACKAGE) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, root: Path = PACKAGE):
    """(line, absolute module, imported names) of every import in the file, relative ones resolved."""
    mod = module_name(path, root)
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                yield node.lineno, ".".join(base + ([node.module] if node.module else [])), [a.name for a in node.names]
            else:
                yield node.lineno, node.module or "", [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, []


def package_imports(path: Path, root: Path = PACKAGE) -> list[tuple[int, str]]:
    """(line, absolute module) of every ``cariface`` import in the file, relative ones resolved."""
    return [(line, n) for line, n, _ in _imports(path, root) if n == "cariface" or n.startswith("cariface.")]


def violations(root: Path = PACKAGE) -> list[str]:
    bad = []
    for path in sorted(root.rglob("*.py")):
        src = layer_of(module_name(path, root))
        if src in ENTRY_POINTS:
            continue
        if src not in ALLOWED:
            bad.append(f"{path.relative_to(root)}: layer {src!r} is not in the documented order")
            continue
        for line, target in package_imports(path, root):
            dst = layer_of(target)
            if dst != src and dst not in ALLOWED[src]:
                bad.append(f"{path.relative_to(root)}:{line}: {src} imports {target} ({dst})")
    return bad


def test_imports_follow_the_layer_order():
    assert violations() == []


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (function-level imports included).

    ``from cariface.a import b`` points at the module ``cariface.a.b`` when there is one (else at
    ``cariface.a``, whose ``__init__`` runs); an import of a name inside a module points at that module.
    """
    modules = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}

    def known(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        for _, target, names in _imports(path, root):
            if target != root.name and not target.startswith(root.name + "."):
                continue
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in modules]
            for dst in subs or [known(target)]:
                if dst and dst != mod:
                    graph[mod].add(dst)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) per strongly connected group of modules that import each other."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for group in groups:  # a shortest way back to the group's first module, through the group
        start, inside = group[0], set(group)
        back = {start: None}
        queue = [start]
        while queue:
            v = queue.pop(0)
            for w in sorted(graph[v] & inside):
                if w == start:
                    path = [start]
                    while v is not None:
                        path.append(v)
                        v = back[v]
                    cycles.append(path[::-1])
                    queue = []
                    break
                if w not in back:
                    back[w] = v
                    queue.append(w)
    return cycles


def test_no_import_cycles():
    cycles = import_cycles(import_graph())
    assert cycles == [], "import circles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_walker_sees_lazy_and_relative_imports(tmp_path):
    # a fake package whose geometry reaches up twice: once relatively at top level, once lazily
    pkg = tmp_path / "cariface"
    (pkg / "geometry").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "geometry" / "__init__.py").write_text("from ..model import net\n")
    (pkg / "geometry" / "x.py").write_text("def f():\n    from cariface.assets import load_template\n")
    found = violations(pkg)
    assert any("geometry imports cariface.model" in v for v in found)
    assert any("x.py:2: geometry imports cariface.assets" in v for v in found)


def test_the_cycle_walker_finds_a_planted_circle(tmp_path):
    # a fake package: a -> b lazily, b -> a through ``from . import a``; c imports a but is in no circle
    pkg = tmp_path / "cariface"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text("import os\n\n\ndef f():\n    from cariface.sub.b import g\n")
    (pkg / "sub" / "b.py").write_text("from . import a\n")
    (pkg / "c.py").write_text("from .sub.a import f\n")
    graph = import_graph(pkg)
    assert graph["cariface.c"] == {"cariface.sub.a"} and graph["cariface.sub.b"] == {"cariface.sub.a"}
    assert import_cycles(graph) == [["cariface.sub.a", "cariface.sub.b", "cariface.sub.a"]]
    (pkg / "sub" / "b.py").write_text("import cariface.sub\n")  # the package's __init__ imports nothing
    assert import_cycles(import_graph(pkg)) == []


@pytest.mark.parametrize("module, layer", [("cariface.utils.testing", "utils.testing"),
                                           ("cariface.eval.metrics", "eval.metrics"), ("cariface.eval.plots", "eval.plots"),
                                           ("cariface.eval.report", "eval"), ("cariface.inference.faces", "inference"),
                                           ("cariface.utils.files", "utils"), ("cariface.model.module", "model"),
                                           ("cariface", "__init__")])
def test_layer_names(module, layer):
    assert layer_of(module) == layer
