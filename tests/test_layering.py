"""Layering: the package imports light, and its public names resolve."""

from __future__ import annotations

import json
import subprocess
import sys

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
