"""Shared scaffolding of the experiment scripts: arguments, figure style, figure + JSON output.

Every experiment is ``main(argv=None) -> int`` with ``--seed``, ``--out`` and ``--quick``; it
calls the package (no mathematics here), plots with the style below and writes, next to each
``<name>.png``, a ``<name>.json`` holding the full configuration, the seeds, the provenance
(package versions, git revision, date, command: :func:`lqr_meta_analysis.provenance.collect`)
and the data plotted.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lqr_meta_analysis import provenance
from lqr_meta_analysis._core.atomic import atomic_path, write_json
from lqr_meta_analysis.sweep import to_jsonable  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "paper_figs"

#: Series styles readable in grayscale: luminance, line style and marker all differ.
SERIES = (
    {"color": "#000000", "linestyle": "-", "marker": "o"},
    {"color": "#0072B2", "linestyle": "--", "marker": "s"},
    {"color": "#D55E00", "linestyle": "-.", "marker": "^"},
    {"color": "#777777", "linestyle": ":", "marker": "D"},
    {"color": "#009E73", "linestyle": (0, (5, 1, 1, 1, 1, 1)), "marker": "v"},
    {"color": "#CC79A7", "linestyle": (0, (1, 1)), "marker": "x"},
)

#: Hatches for bar / band charts (certified, refuted, inconclusive, ...).
HATCHES = ("", "//", "..", "xx", "\\\\")


def style(i: int, *, markers: bool = True, markevery: int | None = None) -> dict[str, Any]:
    """Keyword arguments for ``ax.plot`` of series ``i``."""
    s = dict(SERIES[i % len(SERIES)])
    if not markers:
        s.pop("marker")
    elif markevery is not None:
        s["markevery"] = markevery
    return s


def set_style() -> None:
    plt.rcParams.update(
        {
            "figure.dpi": 110,
            "savefig.dpi": 150,
            "font.size": 10,
            "axes.titlesize": 10,
            "axes.labelsize": 10,
            "legend.fontsize": 8,
            "axes.grid": True,
            "grid.alpha": 0.3,
            "grid.linestyle": ":",
            "lines.linewidth": 1.6,
            "lines.markersize": 4,
        }
    )


def parser(description: str) -> argparse.ArgumentParser:
    """The common arguments: ``--seed``, ``--out``, ``--quick``, ``--workers``, ``--scheduler``."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--seed", type=int, default=0, help="root seed (numpy SeedSequence entropy); default 0")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"output folder (default {DEFAULT_OUT}, with --quick {DEFAULT_OUT / 'quick'})",
    )
    p.add_argument("--quick", action="store_true", help="tiny configuration for CI (seconds, not minutes)")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local worker processes for the sweep (default: 1 with --quick, else all cores)",
    )
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:8786)")
    p.add_argument("--progress", action="store_true", help="force the progress bar on")
    return p


def parse(p: argparse.ArgumentParser, argv: Sequence[str] | None, script: str) -> argparse.Namespace:
    """Parse ``argv`` (default ``sys.argv[1:]``); ``args.command`` is the command line that
    reproduces the run (``python experiments/<script> ...``), recorded in every JSON."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    if args.out is None:  # a quick run never overwrites the real figures
        args.out = DEFAULT_OUT / "quick" if args.quick else DEFAULT_OUT
    args.command = shlex.join(["python", f"experiments/{Path(script).name}", *argv])
    return args


def start(
    doc: str, argv: Sequence[str] | None, script: str, full: dict[str, Any], quick: dict[str, Any]
) -> tuple[argparse.Namespace, Timer, dict[str, Any]]:
    """The opening of every ``main``: parse the common arguments (description: the first line
    of the script's docstring ``doc``), start the wall clock, and copy the configuration
    (``quick`` with ``--quick``, else ``full``)."""
    args = parse(parser(doc.splitlines()[0]), argv, script)
    timer = Timer()
    return args, timer, dict(quick if args.quick else full)


def sweep_kwargs(args: argparse.Namespace, name: str) -> dict[str, Any]:
    """Keyword arguments for :func:`lqr_meta_analysis.sweep.run_sweep` from the common arguments.

    With ``--quick`` (and no explicit ``--workers``) tasks run in-process (no pool start-up).
    Results stream to ``<out>/sweeps/<name>-seed<seed>/`` so an interrupted full run resumes;
    with ``--quick`` the progress label is ``<name>-quick`` and nothing is streamed.
    """
    if args.quick:
        name += "-quick"
    workers = args.workers if args.workers is not None else (1 if args.quick else None)
    kw: dict[str, Any] = {
        "root_seed": int(args.seed),
        "progress": True if args.progress else None,
        "desc": name,
    }
    if args.scheduler:
        kw["scheduler"] = args.scheduler
    elif workers == 1:
        kw["executor"] = "serial"
    else:
        kw["max_workers"] = workers
    if not args.quick:
        kw["out"] = Path(args.out) / "sweeps" / f"{name}-seed{args.seed}"
    return kw


#: The ZO estimator's parameters shared by the trainer and the estimator tasks (D, M, r, l).
ZO_KEYS = ("num_meta_samples", "num_inner_samples", "radius", "horizon")


def learning_curve(history: list[dict[str, Any]], final: dict[str, Any]) -> list[float | None]:
    """``cost_ratio`` at ``K_0, ..., K_n``: one per accepted step, then the final gain's."""
    return [row["cost_ratio"] for row in history if row["step_size"] > 0] + [final["cost_ratio"]]


def train_run(config: dict[str, Any], rng: Any, *, method: str) -> tuple[Any, Any]:
    """One :func:`lqr_meta_analysis.learning.trainer.train` run of a sweep task on the bundled set
    ``config["systems"]`` with ``config``'s ``iterations, alpha, eta`` and :data:`ZO_KEYS`;
    the trainer's seed is drawn from the task's stream ``rng``.
    Returns ``(TrainConfig, result of train)``."""
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.learning.trainer import TrainConfig, train

    S = examples.load(config["systems"])
    cfg = TrainConfig(
        method=method,
        iterations=config["iterations"],
        alpha=config["alpha"],
        eta=config["eta"],
        **{k: config[k] for k in ZO_KEYS},
        **({"clip": config["clip"]} if "clip" in config else {}),
        seed=int(rng.integers(2**31)),
    )
    return cfg, train(S, cfg, progress=False)


class Timer:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    @property
    def seconds(self) -> float:
        return time.perf_counter() - self.t0


def save(
    fig: Any,
    args: argparse.Namespace,
    name: str,
    *,
    config: dict[str, Any],
    data: dict[str, Any],
    seconds: float,
    notes: str = "",
) -> tuple[Path, Path]:
    """Write ``<out>/<name>.png`` and ``<out>/<name>.json`` (both atomically).

    The JSON is ``{"format": "lqr-meta/figure", "version": 1, "figure", "quick", "config",
    "seeds": {"root_seed", "scheme"}, "seconds", "notes", "data", "provenance"}``; NaN/inf in the
    data are written as ``null``.
    """
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png, js = out / f"{name}.png", out / f"{name}.json"
    with atomic_path(png) as tmp:
        fig.savefig(tmp, bbox_inches="tight")
    plt.close(fig)
    record = {
        "format": "lqr-meta/figure",
        "version": 1,
        "figure": name,
        "png": png.name,
        "quick": bool(args.quick),
        "config": to_jsonable(config),
        "seeds": {
            "root_seed": int(args.seed),
            "scheme": "numpy.random.SeedSequence(root_seed).spawn(n): task seed index s uses child s "
            "(lqr_meta_analysis.sweep, seed_scheme='common')",
        },
        "seconds": float(seconds),
        "notes": notes,
        "data": to_jsonable(data),
        "provenance": provenance.collect(command=args.command),
    }
    write_json(js, record)
    return png, js


def load(path: str | Path) -> dict[str, Any]:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def quantiles(rows: Sequence[Sequence[float | None]], qs: Sequence[float] = (25, 50, 75)) -> dict[str, list]:
    """Per-column percentiles of ragged rows of numbers (``None``/NaN = missing, ignored):
    the summary drawn as median and interquartile band. Columns with no value give ``None``."""
    width = max((len(r) for r in rows), default=0)
    M = np.full((len(rows), width), np.nan)
    for i, r in enumerate(rows):
        M[i, : len(r)] = [np.nan if v is None else v for v in r]
    out: dict[str, list] = {}
    for q in qs:
        col = []
        for j in range(width):
            v = M[:, j][np.isfinite(M[:, j])]
            col.append(float(np.percentile(v, q)) if v.size else None)
        out[f"q{int(q)}"] = col
    return out


def as_float_array(values: Sequence[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def log_axis(ax: Any, which: str = "y") -> None:
    """Log scale without minor tick labels (they collide when the range spans under a decade);
    call it after plotting. Ranges up to 2.5 decades get 1-2-5 ticks, longer ones decades."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis = ax.yaxis if which == "y" else ax.xaxis
    (ax.set_yscale if which == "y" else ax.set_xscale)("log")
    lo, hi = ax.get_ylim() if which == "y" else ax.get_xlim()
    axis.set_minor_formatter(NullFormatter())
    if lo > 0 and np.log10(hi / lo) <= 2.5:  # short range: 1-2-5 ticks with plain labels
        axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FuncFormatter(_tick_label))


def _tick_label(v: float, _pos: Any = None) -> str:
    """``0.02``, ``5``, ``2e+05``: short labels for 1-2-5 log ticks."""
    return f"{v:g}"
