"""Shared pieces of the CLI: exit codes, errors, argument types, loading inputs and writing outputs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_REFUTED = 1
EXIT_INCONCLUSIVE = 2
EXIT_USAGE = 64
EXIT_DATA = 65
EXIT_FILE = 66
EXIT_INTERNAL = 70
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """Bad command-line usage (exit 64)."""


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def nonneg_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def load_systems_arg(spec: str):  # type: ignore[no-untyped-def]
    """A systems file path, or the name of a bundled example (``lqr-meta examples``)."""
    from .. import examples
    from ..io import load_systems

    if Path(spec).exists() or any(sep in spec for sep in ("/", "\\")) or "." in Path(spec).name:
        return load_systems(spec)
    if spec in examples.names():
        return examples.load(spec)
    raise UsageError(
        f"{spec!r} is neither an existing file nor a bundled example; "
        f"examples: {', '.join(examples.names())}"
    )


def command_of(args: argparse.Namespace) -> str:
    """The exact ``lqr-meta ...`` command line of this invocation, for provenance records."""
    from ..provenance import command_line

    return command_line(args.argv, prog="lqr-meta")


def report_renderer(kind: str, spec: str | None) -> tuple[Path, Any] | None:
    """Validate ``--report`` before any work is done: the suffix (``.html``/``.htm``/``.md``) and
    that ``lqr_meta_analysis.report.render_<kind>`` exists. Returns ``(path, render)`` or None."""
    if spec is None:
        return None
    path = Path(spec)
    if path.suffix.lower() not in (".html", ".htm", ".md"):
        raise UsageError(f"--report {spec!r}: expected a file name ending in .html or .md")
    try:
        from .. import report
    except ModuleNotFoundError as exc:
        if exc.name != "lqr_meta_analysis.report":
            raise
        raise UsageError("--report: reports not available (no lqr_meta_analysis.report module)") from None
    render = getattr(report, f"render_{kind}", None)
    if render is None:
        raise UsageError(f"--report: reports not available (no lqr_meta_analysis.report.render_{kind})")
    return path, render


def emit(data: dict, summary: str, *, json_path: str | None, renderer: Any, systems: Any) -> None:
    """Print the summary, write the JSON (atomically) and render the report, in that order."""
    from .._atomic import write_json

    print(summary)
    if json_path is not None:
        write_json(json_path, data)
        print(f"wrote {json_path}", file=sys.stderr)
    if renderer is not None:
        render_report(renderer, data, systems=systems)


def render_report(renderer: tuple[Path, Any], result: dict, *, systems: Any = None) -> None:
    """Call ``render_<kind>(result, path)`` (with ``systems=`` when the renderer accepts it, so
    figures need not reload the inputs)."""
    import inspect

    path, render = renderer
    try:
        accepts_systems = "systems" in inspect.signature(render).parameters
    except (TypeError, ValueError):
        accepts_systems = False
    if accepts_systems and systems is not None:
        render(result, path, systems=systems)
    else:
        render(result, path)
    print(f"wrote {path}", file=sys.stderr)


def load_inputs(spec: str, gain_file: str | None) -> tuple[Any, dict[str, Any], Any]:
    """Load SYSTEMS and the optional gain; return ``(systems, inputs, K)``."""
    from ..provenance import sha256_file, sha256_systems

    systems = load_systems_arg(spec)
    is_file = Path(spec).is_file()
    inputs: dict[str, Any] = {
        "systems": spec,
        "systems_kind": "file" if is_file else "example",
        "sha256": sha256_file(spec) if is_file else sha256_systems(systems),
        "sha256_canonical": sha256_systems(systems),
        "gain_file": gain_file,
    }
    K = None
    if gain_file is not None:
        from ..io import load_gain

        K = load_gain(gain_file, systems.k, systems.d)
        inputs["gain_sha256"] = sha256_file(gain_file)
    return systems, inputs, K
