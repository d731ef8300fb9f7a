"""``lqr-meta train``: run the meta-learner (Algorithm 3) or a reference method; write a run folder.

Run folder ``--out DIR``:

``config.toml`` / ``config.json``  the configuration used (after command-line overrides)
``history.jsonl``                  one JSON object per iteration (keys: ``learner.HISTORY_FIELDS``)
``checkpoint.json``                ``{"format": "lqr-meta/checkpoint", "version": 1, "iteration", "K",
                                   "config"}``
``final_gain.json``                ``{"format": "lqr-meta/gain", "version": 1, "name", "K"}``
``summary.json``                   ``{"format": "lqr-meta/train-summary", "version": 1, ...}`` with provenance
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ._common import UsageError, command_of, positive_int


def register(sub: Any) -> None:
    from ..config import METHODS

    p = sub.add_parser(
        "train",
        help="meta-learn a shared initial gain (zeroth-order Algorithm 3, or an exact reference)",
        description="Run Algorithm 3 of the paper (zeroth-order MAML from rollouts only) or an exact "
        "reference "
        "(maml, fomaml, baseline) on a system set, writing config, per-iteration history, checkpoints, "
        "the final gain and a summary into --out.",
    )
    p.add_argument("systems", metavar="FILE|EXAMPLE", help="systems file (.json/.npz/.mat) or example name")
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
    p.add_argument("--gain", metavar="FILE", help="initial gain (lqr-meta/gain JSON, .npy, .npz, .mat)")
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar (default: when stderr is a terminal)",
    )
    p.set_defaults(func=run)


def _config(args: argparse.Namespace) -> Any:
    from ..config import TrainConfig

    out = Path(args.out)
    if args.config is not None:
        cfg = TrainConfig.from_toml(args.config)
    elif args.resume and (out / "config.toml").exists():
        cfg = TrainConfig.from_toml(out / "config.toml")
    else:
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
        )
        if v is not None
    }
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    return cfg.replace(**changes) if changes else cfg


def run(args: argparse.Namespace) -> int:
    from ..learner import train
    from ..provenance import sha256_file, sha256_systems
    from ._common import load_systems_arg

    S = load_systems_arg(args.systems)
    cfg = _config(args)
    out = Path(args.out)
    if args.resume and not (out / "checkpoint.json").exists():
        raise FileNotFoundError(2, "no checkpoint to resume from", str(out / "checkpoint.json"))
    K0 = None
    is_file = Path(args.systems).is_file()
    inputs: dict[str, Any] = {
        "systems": args.systems,
        "systems_kind": "file" if is_file else "example",
        "sha256": sha256_file(args.systems) if is_file else sha256_systems(S),
        "gain_file": args.gain,
    }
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
    print(f"{cfg.method}: {result.iterations} iterations, {result.stop_reason}: {result.message}")
    if ratio is not None:
        initial = first.get("cost_ratio")
    was = f" (initial {initial:.6g})" if isinstance(initial, float) else ""
    print(f"final average cost ratio {ratio:.6g}{was}; wrote {out}/")
    if result.stop_reason == "diverged":
        print(
            f"warning: {result.message}; smaller steps may help: `lqr-meta check {args.systems} --gain "
            f"{out}/final_gain.json` certifies safe r, eta and alpha at this gain",
            file=sys.stderr,
        )
    return 0
