"""The ``lqr-meta`` command line.

Exit status (documented in the README and in ``lqr-meta --help``):

====  =====================================================================
0     success (``check``: certified; ``verify``: proved)
1     ``check``: refuted (with a certificate); ``verify``: the certificate does not prove its claim
2     ``check``: inconclusive
64    bad usage (unknown option, missing argument, invalid value)
65    bad data (a system, gain or config that fails validation)
66    missing or unreadable input file
69    a user-supplied task or ``--tasks`` entry point raised (the message names it)
70    internal error (a bug: please report it; ``--debug`` shows the traceback)
130   interrupted (Ctrl-C); no partial output file is left behind
====  =====================================================================

Each subcommand lives in its own module ``cli/_<name>.py`` with ``register(subparsers)``;
heavy imports (cvxpy, matplotlib) happen inside the command, so ``lqr-meta --help`` is fast.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
from collections.abc import Sequence

from ..errors import TaskError
from ._common import (
    EXIT_BROKEN_PIPE,
    EXIT_DATA,
    EXIT_FILE,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_TASK,
    EXIT_USAGE,
    UsageError,
)

__all__ = ["main"]

#: Subcommand modules, in the order ``--help`` lists them.
COMMANDS = ("examples", "generate", "show", "identify", "check", "verify", "audit", "train", "report")

EPILOG = """exit status: 0 success / certified / proved, 1 refuted / not proved, 2 inconclusive,
64 bad usage, 65 bad data, 66 missing or unreadable file, 69 a user task raised,
70 internal error, 130 interrupted, 141 standard output closed early"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="lqr-meta",
        description="Meta-learnability checks, certificates and zeroth-order MAML for sets of LQR systems.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"lqr-meta {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"._{name}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}._{name}":
                raise
            continue  # command not built yet
        module.register(sub)
    return parser


def _fail(code: int, message: str) -> int:
    from .._core.escape import terminal_text

    print(f"error: {terminal_text(message)}", file=sys.stderr)  # one line, whatever names it quotes
    return code


def _single_threaded_blas() -> contextlib.AbstractContextManager:
    """Limit BLAS/LAPACK (OpenBLAS, MKL) to one thread for the duration of a command.

    Our linear algebra is many small problems (``d <= 20``-ish eigenvalue, Lyapunov and
    Riccati solves), where a multithreaded BLAS only adds synchronization; on an oversubscribed
    machine it made ``lqr-meta check paper-2x2`` ~1.8x slower in wall time (measured against
    ``OPENBLAS_NUM_THREADS=1``, e.g. with ``experiments/bench_cli_check.py --env``; a 420 x 420
    eigenvalue call of ``directional_radius`` at ``d = 20`` ran ~40x slower with two busy cores).
    ``scipy.linalg`` is imported first so
    that its own OpenBLAS copy is loaded, and therefore limited, too. Library code is not
    affected: only commands run through :func:`main`. Without ``threadpoolctl`` this is a no-op.
    """
    try:
        import scipy.linalg  # noqa: F401  (load scipy's BLAS before limiting it)
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``lqr-meta`` with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    debug = "--debug" in (sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)  # for provenance records
        if args.command is None:
            parser.print_help()
            return EXIT_USAGE
        with _single_threaded_blas():
            return int(args.func(args))
    except UsageError as exc:
        return _fail(EXIT_USAGE, str(exc))
    except KeyboardInterrupt:
        return _fail(EXIT_INTERRUPTED, "interrupted")
    except BrokenPipeError:  # the reader of standard output quit (``lqr-meta show X | head``)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        name = exc.filename if exc.filename is not None else ""
        return _fail(EXIT_FILE, f"cannot read {name!s}: {exc.strerror or exc}")
    except ValueError as exc:  # every validation error of the package subclasses ValueError
        return _fail(EXIT_DATA, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    except OSError as exc:
        return _fail(EXIT_FILE, str(exc))
    except TaskError as exc:
        return _fail(EXIT_TASK, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    except Exception as exc:  # noqa: BLE001 - the contract is one line and exit 70
        if debug:
            raise
        return _fail(EXIT_INTERNAL, f"internal error: {type(exc).__name__}: {exc} (rerun with --debug)")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
