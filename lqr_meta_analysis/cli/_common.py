"""Shared pieces of the CLI: exit codes, errors, argument types, loading inputs and writing outputs."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_REFUTED = 1
EXIT_INCONCLUSIVE = 2
EXIT_USAGE = 64
EXIT_DATA = 65
EXIT_FILE = 66
EXIT_TASK = 69
EXIT_INTERNAL = 70
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports a pipeline reader that quit early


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
        f"{spec!r} is neither an existing file nor a bundled example; examples: {', '.join(examples.names())}"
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
    """Print the summary, write the JSON (atomically) and render the report, in that order.

    A closed standard output (``lqr-meta check ... | head``) does not stop the files from being
    written: see :func:`print_summary`."""
    from .._core.atomic import write_json

    print_summary(summary)
    if json_path is not None:
        write_json(json_path, data)
        print(f"wrote {json_path}", file=sys.stderr)
    if renderer is not None:
        render_report(renderer, data, systems=systems)


def print_summary(text: str) -> None:
    """Print ``text`` to standard output; if its reader has gone (a broken pipe), send the rest of
    standard output to ``os.devnull`` and go on, so the command still writes its files."""
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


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
def load_tasks_arg(spec: str):  # type: ignore[no-untyped-def]
    """The :class:`~lqr_meta_analysis.tasks.TaskSet` returned by the entry point ``MODULE:FUNCTION``.

    As ``uvicorn module:app``: ``MODULE`` is imported (the current directory is searched
    first), ``FUNCTION`` (a dotted attribute path) is called without arguments and must return
    a sequence of tasks (or ``LQRSystem``s, a ``SystemSet``, a ``TaskSet``) of one ``(d, k)``.

    Raises
    ------
    UsageError
        Malformed spec, no such module, no such attribute, or not callable (exit 64).
    TaskError
        Importing the module or calling the function raised (exit 69).
    ValidationError
        The function returned something that is not such a sequence (exit 65).
    """
    import importlib
    import os
    import sys

    from ..errors import TaskError, ValidationError
    from ..tasks.task_set import as_task_set

    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise UsageError(f"--tasks {spec!r}: expected MODULE:FUNCTION, for example mytasks:make_tasks")
    cwd = os.getcwd()
    if cwd not in sys.path:
        sys.path.insert(0, cwd)
    try:
        obj = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name is not None and (module_name == exc.name or module_name.startswith(exc.name + ".")):
            raise UsageError(
                f"--tasks {spec!r}: no module named {module_name!r} (searched the current directory and "
                "the Python path)"
            ) from None
        raise TaskError(f"--tasks {spec!r}: importing {module_name!r} failed: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - user code: any failure is reported as the entry point's
        raise TaskError(
            f"--tasks {spec!r}: importing {module_name!r} raised {type(exc).__name__}: {exc}"
        ) from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise UsageError(
                f"--tasks {spec!r}: {getattr(obj, '__name__', module_name)!r} has no attribute {part!r}"
            )
        obj = getattr(obj, part)
    if not callable(obj):
        raise UsageError(
            f"--tasks {spec!r}: {attr!r} is not callable (it is {type(obj).__name__}); "
            "expected a function returning the tasks"
        )
    try:
        result = obj()
    except Exception as exc:  # noqa: BLE001 - user code
        raise TaskError(f"--tasks {spec!r}: {attr}() raised {type(exc).__name__}: {exc}") from exc
    try:
        return as_task_set(result)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"--tasks {spec!r}: {attr}() returned {type(result).__name__}: {exc}") from None


def probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text}")
    return value


def add_identification_args(p: argparse.ArgumentParser, *, seed: bool = True) -> None:
    """The options of identification from data (``identify``, ``check --tasks``)."""
    p.add_argument(
        "--samples", type=positive_int, default=100, metavar="N", help="rollouts per task (default 100)"
    )
    p.add_argument(
        "--horizon", type=positive_int, default=20, metavar="L", help="steps per rollout (default 20)"
    )
    p.add_argument(
        "--input-noise", type=nonneg_float, default=1.0, metavar="S",
        help="standard deviation of the exciting input noise (default 1)",
    )
    p.add_argument(
        "--confidence", type=probability, default=0.95, metavar="C",
        help="joint confidence of all the error bounds (default 0.95)",
    )
    p.add_argument(
        "--excite-gain", metavar="FILE",
        help="excitation policy K (k x d) of the identification rollouts, u = -K x + S e (default 0)",
    )
    if seed:
        p.add_argument("--seed", type=int, default=0, help="seed of the excitation and rollouts (default 0)")


def identify_from_args(args: argparse.Namespace, candidate_file: str | None = None):  # type: ignore[no-untyped-def]
    """Resolve ``--tasks``, load the excitation gain (and a candidate gain) and identify;
    warnings go to stderr. Returns ``(tasks, identified set, candidate K or None)``."""
    import sys

    from ..io import load_gain
    from ..sysid.experiment import identify_tasks

    tasks = load_tasks_arg(args.tasks)
    K = None if args.excite_gain is None else load_gain(args.excite_gain, tasks.k, tasks.d)
    candidate = None if candidate_file is None else load_gain(candidate_file, tasks.k, tasks.d)
    if args.input_noise <= 0:
        raise UsageError("--input-noise must be > 0: identification needs an exciting input")
    ident = identify_tasks(
        tasks, rollouts=args.samples, horizon=args.horizon, input_noise=args.input_noise,
        confidence=args.confidence, gain=K, rng=args.seed,
    )
    for w in ident.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return tasks, ident, candidate


def identification_table(ident) -> list[str]:  # type: ignore[no-untyped-def]
    """Per task: samples, eps, confidence, noise estimate, diagnostics (for the summaries)."""
    import numpy as np

    rows = []
    for s, r in zip(ident.models, ident.records, strict=True):
        dg = r.diagnostics
        rows.append(
            f"  {s.label:<14} {r.samples:>8d} {r.eps:>10.4g} {r.confidence:>10.4g} "
            f"{float(np.trace(r.noise_cov)):>10.4g} {'FLAGGED' if dg.flagged else 'ok':>8}"
        )
    head = f"  {'task':<14} {'samples':>8} {'eps':>10} {'conf.':>10} {'tr Psi^':>10} {'resid.':>8}"
    return [head, *rows]
