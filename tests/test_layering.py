"""Layering: the package imports light, and its public names resolve."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import lqr_meta_analysis

HEAVY = ("cvxpy", "matplotlib", "numba", "control")


def _loaded_after(statement: str, heavy: tuple[str, ...] = HEAVY) -> list[str]:
    code = f"import sys, json; {statement}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    mods = json.loads(out)
    return [m for m in heavy if any(x == m or x.startswith(m + ".") for x in mods)]


def test_import_package_is_light():
    assert _loaded_after("import lqr_meta_analysis") == []


def test_foundation_modules_are_light():
    """io, generate and examples need numpy/scipy only (python-control is imported lazily)."""
    assert (
        _loaded_after(
            "import lqr_meta_analysis.io, lqr_meta_analysis.generate, lqr_meta_analysis.examples as e; "
            "e.load('paper-2x2')"
        )
        == []
    )


def test_cli_help_is_light():
    """Every subcommand module imports cvxpy / matplotlib inside ``run`` (cli/__init__.py contract)."""
    code = "from lqr_meta_analysis.cli import build_parser; build_parser()"
    assert _loaded_after(code, ("cvxpy", "matplotlib")) == []


def test_all_names_resolve():
    for name in lqr_meta_analysis.__all__:
        assert getattr(lqr_meta_analysis, name) is not None, name
    assert len(set(lqr_meta_analysis.__all__)) == len(lqr_meta_analysis.__all__)


def test_cli_command_modules_import_no_sibling_command():
    """Shared CLI helpers live in cli/_common.py: one command module never imports another."""
    import ast
    from pathlib import Path

    cli = Path(lqr_meta_analysis.__file__).parent / "cli"
    commands = {p.stem for p in cli.glob("_*.py")} - {"_common", "__init__"}
    for path in sorted(cli / f"{name}.py" for name in commands):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module in commands:
                raise AssertionError(f"{path.name} imports the sibling command module {node.module}")


# ----------------------------------------------------------------------------- layers and cycles
#: The layers, bottom to top: a module may import only from its own layer or below. Each entry
#: is a module or a package prefix; the longest match wins. Package ``__init__`` files have the
#: layer listed for the package; they may also import their own subpackage lazily (inside a
#: function, e.g. a module ``__getattr__``), which is how ``sysid`` exposes its experiment.
LAYERS: dict[str, int] = {
    "errors": 0,
    "_core": 0,
    "systems": 1,
    "lqr": 1,
    "maml": 1,
    "generate": 1,
    "io": 1,
    "provenance": 1,
    "examples": 1,
    "sysid": 1,
    "sysid.least_squares": 1,
    "tasks": 2,
    "examples._family": 2,
    "examples.pendulum": 2,
    "examples.lagged_pendulum": 2,
    "examples.magnetic_bearing": 2,
    "sysid.experiment": 3,
    "learning": 3,
    "certify": 3,
    "examples.pendulum_study": 4,
    "sweep": 4,
    "report": 5,
    "cli": 6,
    "_deprecated": 7,
    "": 7,  # the package's __init__: the public facade
}
PKG = "lqr_meta_analysis"


def _modules() -> dict[str, tuple[Path, bool]]:
    root = Path(lqr_meta_analysis.__file__).parent
    mods = {}
    for path in root.rglob("*.py"):
        parts = list(path.relative_to(root).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return mods


def _layer(mod: str) -> int:
    best = max((p for p in LAYERS if p == "" or mod == p or mod.startswith(p + ".")), key=len)
    return LAYERS[best]


def _edges() -> list[tuple[str, str, bool, int]]:
    """(importer, imported, at module level, line) for every import of a package module,
    function-level imports included, plus the implicit import of each imported module's
    packages (importing ``a.b.c`` runs ``a/__init__`` and ``a/b/__init__``)."""
    import ast

    mods = _modules()
    edges = []
    for name, (path, is_pkg) in mods.items():
        tree = ast.parse(path.read_text())
        top = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_pkg else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)] if name else []
                    mod = ".".join(base + ([node.module] if node.module else []))
                elif (node.module or "").startswith(PKG):
                    mod = node.module[len(PKG) + 1 :] if node.module != PKG else ""
                else:
                    continue
                for alias in node.names:
                    sub = f"{mod}.{alias.name}" if mod else alias.name
                    targets.append(sub if sub in mods else mod)
            elif isinstance(node, ast.Import):
                targets = [a.name[len(PKG) + 1 :] for a in node.names if a.name.startswith(PKG + ".")]
            for target in targets:
                if target == name:
                    continue
                parts = target.split(".")
                implied = [".".join(parts[:j]) for j in range(1, len(parts))]
                for t in [target, *implied]:
                    if t and not (name == t or name.startswith(t + ".")):  # not one's own package
                        edges.append((name, t, id(node) in top, node.lineno))
    return edges


def test_every_module_has_a_layer_and_imports_downward():
    mods = _modules()
    bad = []
    for src, dst, eager, line in _edges():
        own_subtree = mods[src][1] and dst.startswith(src + ".")
        if _layer(dst) > _layer(src) and not (own_subtree and not eager):
            bad.append(f"{src} (layer {_layer(src)}) imports {dst} (layer {_layer(dst)}) at line {line}")
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    """No cycle among the package's modules, function-level imports included (Tarjan's SCCs)."""
    graph: dict[str, set[str]] = {m: set() for m in _modules()}
    for src, dst, _, _ in _edges():
        if dst:  # every module imports the root package implicitly; that is not a dependency
            graph[src].add(dst)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                cycles.append(sorted(scc))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_layering_test_sees_a_violation():
    """The edge extraction finds function-level imports (a known one: the facade loads the report
    renderers inside a function), so an upward import hidden in a function would be seen."""
    assert ("", "report._notebook", False) in {(s, d, e) for s, d, e, _ in _edges()}
