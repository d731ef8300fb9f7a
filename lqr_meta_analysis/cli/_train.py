"""``lqr-meta train``: run the meta-learner (Algorithm 3) or a reference method; write a run folder.

The tasks are a systems file / bundled example, or ``--tasks MODULE:FUNCTION``: a Python
callable returning the tasks (:func:`._common.load_tasks_arg`; exit 64 for a bad entry point,
65 if it returns something else than a sequence of tasks of one ``(d, k)``, 69 if it or a
task raises).

Run folder ``--out DIR`` (:mod:`lqr_meta_analysis.learning.run_folder`):

``config.toml`` / ``config.json``  the configuration used (after command-line overrides)
``history.jsonl``                  one JSON object per iteration (keys: ``learner.HISTORY_FIELDS``)
``checkpoint.json``                ``{"format": "lqr-meta/checkpoint", "version": 1, "iteration", "K",
                                   "config"}``
``final_gain.json``                ``{"format": "lqr-meta/gain", "version": 1, "name", "K"}``
``summary.json``                   ``{"format": "lqr-meta/train-summary", "version": 1, ...}`` with provenance

``--resume`` reads the folder with :meth:`~lqr_meta_analysis.learning.run_folder.RunFolder.load`
(the one reader of a run folder): its configuration (``config.toml``, which may have been edited,
else ``config.json``) unless ``--config`` is given, and its checkpoint; a torn last history line
is dropped with a warning when no row before the checkpoint is lost.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from .._core.escape import terminal_text
from ._common import UsageError, command_of, positive_int


def register(sub: Any) -> None:
    from ..learning.config import METHODS

    p = sub.add_parser(
        "train",
        help="meta-learn a shared initial gain (zeroth-order Algorithm 3, or an exact reference)",
        description="Run Algorithm 3 of the paper (zeroth-order MAML from rollouts only) or an exact "
        "reference "
        "(maml, fomaml, baseline) on a system set or on your own tasks (--tasks), writing config, "
        "per-iteration history, checkpoints, the final gain and a summary into --out.",
    )
    p.add_argument(
        "systems", metavar="FILE|EXAMPLE", nargs="?", help="systems file (.json/.npz/.mat) or example name"
    )
    p.add_argument(
        "--tasks",
        metavar="MODULE:FUNCTION",
        help="a Python function returning the tasks (searched from the current directory), instead of FILE",
    )
    p.add_argument(
        "--config", metavar="CFG.toml", help="TOML file of TrainConfig fields (default: paper values)"
    )
    p.add_argument("--out", metavar="DIR", required=True, help="run folder (created)")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.json")
    p.add_argument("--iterations", type=positive_int, metavar="N", help="override the maximum iterations")
    p.add_argument("--seed", type=int, metavar="S", help="override the seed")
    p.add_argument("--method", choices=METHODS, help="override the method")
    p.add_argument(
        "--baseline",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="ZO: baseline-subtracted one-point estimates (J(K+U) - J(K)) U",
    )
    p.add_argument(
        "--directions", choices=("iid", "orthogonal", "antithetic"), help="ZO: direction sets (default iid)"
    )
    p.add_argument(
        "--common-noise",
        type=int,
        metavar="G",
        help="ZO: common random numbers, G noise paths per estimate (0: independent noise)",
    )
    p.add_argument(
        "--precision", choices=("float64", "float32"), help="ZO: rollout arithmetic (default float64)"
    )
    p.add_argument(
        "--steps",
        choices=("paper", "auto"),
        help="paper: alpha, eta, r, D, M as configured (default); auto: chosen from a probe at the "
        "initial gain, written to DIR/steps.json",
    )
    p.add_argument(
        "--iterate-check",
        choices=("probe", "data"),
        help="model-free: accept an iterate that passes the rollout probe (default) or only one "
        "certified from data",
    )
    p.add_argument(
        "--iterate-fallback",
        choices=("probe", "reject"),
        help="with --iterate-check data: accept a task that cannot be certified from data on a growing "
        "probe (default) or never",
    )
    p.add_argument(
        "--adapted-probe",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="model-free, eta > 0: also require every estimated adapted gain K - eta g_i to pass the "
        "rollout probe (L is defined only there)",
    )
    p.add_argument(
        "--adaptive-samples",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="zo, zo2, zo_hf: grow the outer sample size D during training by the norm test "
        "(Byrd et al. 2012; theta = norm_test_theta, cap max_meta_samples in --config)",
    )
    p.add_argument(
        "--trust-region",
        type=float,
        metavar="F",
        help="cap each step at this fraction of the distance to the stability boundary (0: off)",
    )
    p.add_argument(
        "--scheduler",
        metavar="WHERE",
        help="where rollouts run: local, processes:N or a Dask address tcp://host:port (same numbers)",
    )
    p.add_argument("--gain", metavar="FILE", help="initial gain (lqr-meta/gain JSON, .npy, .npz, .mat)")
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: when stderr is a terminal)",
    )
    p.set_defaults(func=run)


def _config(args: argparse.Namespace, run: Any = None) -> Any:
    """The configuration: ``--config``, else that of the run folder ``run`` being resumed
    (a :class:`~lqr_meta_analysis.learning.run_folder.RunContents`), else the defaults; with
    the command-line overrides."""
    from ..learning.config import TrainConfig

    cfg = None
    if args.config is not None:
        cfg = TrainConfig.from_toml(args.config)
    elif run is not None:
        cfg = run.train_config()
    if cfg is None:
        cfg = TrainConfig()
    changes = {
        k: v
        for k, v in (
            ("iterations", args.iterations),
            ("seed", args.seed),
            ("method", args.method),
            ("baseline", args.baseline),
            ("directions", args.directions),
            ("common_noise", args.common_noise),
            ("precision", args.precision),
            ("steps", args.steps),
            ("iterate_check", args.iterate_check),
            ("iterate_fallback", args.iterate_fallback),
            ("adapted_probe", args.adapted_probe),
            ("adaptive_samples", args.adaptive_samples),
            ("trust_region", args.trust_region),
            ("scheduler", args.scheduler),
        )
        if v is not None
    }
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    return cfg.replace(**changes) if changes else cfg


def _tasks(args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The tasks and the provenance facts about them."""
    from ..provenance import sha256_file, sha256_systems
    from ._common import load_systems_arg, load_tasks_arg

    if (args.systems is None) == (args.tasks is None):
        raise UsageError("train: give either FILE|EXAMPLE or --tasks MODULE:FUNCTION (not both)")
    if args.tasks is not None:
        return load_tasks_arg(args.tasks), {"tasks": args.tasks, "tasks_kind": "entry_point"}
    S = load_systems_arg(args.systems)
    is_file = Path(args.systems).is_file()
    return S, {
        "systems": args.systems,
        "systems_kind": "file" if is_file else "example",
        "sha256": sha256_file(args.systems) if is_file else sha256_systems(S),
    }


def run(args: argparse.Namespace) -> int:
    from ..learning.trainer import train
    from ..provenance import sha256_file

    S, inputs = _tasks(args)
    out = Path(args.out)
    run = None
    if args.resume and out.is_dir():
        from ..learning.run_folder import RunFolder

        # torn_tail="drop": train() reads the folder again and warns about a dropped line
        run = RunFolder.load(out, torn_tail="drop")
    cfg = _config(args, run)
    if args.resume and (run is None or run.checkpoint is None):
        raise FileNotFoundError(2, "no checkpoint to resume from", str(out / "checkpoint.json"))
    K0 = None
    inputs["gain_file"] = args.gain
    if args.gain is not None:
        from ..io import load_gain

        K0 = load_gain(args.gain, S.k, S.d)
        inputs["gain_sha256"] = sha256_file(args.gain)
    result = train(
        S,
        cfg,
        K0=K0,
        out_dir=out,
        resume=args.resume,
        progress=args.progress,
        command=command_of(args),
        inputs=inputs,
    )
    first = result.history[0] if result.history else {}
    ratio = result.final.get("cost_ratio")
    summary = f"{cfg.method}: {result.iterations} iterations, {result.stop_reason}: {result.message}"
    print(terminal_text(summary))
    if ratio is not None:
        initial = first.get("cost_ratio")
        was = f" (initial {initial:.6g})" if isinstance(initial, float) else ""
        print(f"final average cost ratio {ratio:.6g}{was}; wrote {out}/")
    elif result.final:
        print(f"the final gain is not stabilizing (exact check); wrote {out}/")
    else:
        print(f"model-free tasks: no exact diagnostics; wrote {out}/")
    if result.stop_reason in ("diverged", "no_descent"):
        hint = (
            f"`lqr-meta check {args.systems} --gain {out}/final_gain.json` certifies safe r, eta and alpha "
            "at this gain"
            if args.systems is not None
            else "try a smaller alpha or radius"
        )
        print(terminal_text(f"warning: {result.message}; smaller steps may help: {hint}"), file=sys.stderr)
    return 0
