"""``lqr-meta identify``: identify black-box tasks from excited rollouts, with error bounds.

Writes a ``lqr-meta/systems`` file whose systems carry an ``identification`` record (the
bound ``eps`` on ``||[A_hat - A, B_hat - B]||_2``, its confidence, the samples, the noise
estimate and the residual diagnostics), so every other command runs on the identified set.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ._common import add_identification_args, identification_table, identify_from_args

DESCRIPTION = """Excite each task of --tasks module:function with random inputs
(u = -K x + S e, e ~ N(0, I); K from --excite-gain, default 0), identify (A_i, B_i) by least squares
with a high-probability error bound (self-normalized martingale bound, Abbasi-Yadkori et al.
2011; noise covariance estimated from the residuals), fit Q, R to the stage costs, and write
the identified set. Tasks whose residuals look nonlinear or coloured get a warning."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "identify",
        help="identify a set of black-box tasks from rollouts (with error bounds)",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--tasks", required=True, metavar="MODULE:FUNCTION", help="a callable returning the tasks")
    p.add_argument("-o", "--out", required=True, metavar="FILE", help="systems file to write (.json)")
    add_identification_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..io import save_systems
    from ._common import UsageError

    if Path(args.out).suffix.lower() != ".json":
        raise UsageError(f"-o {args.out!r}: the identification records need a .json systems file")
    _, ident, _ = identify_from_args(args)
    cfg = ident.config
    print(
        f"identified {len(ident.models)} tasks of {args.tasks} ({cfg['rollouts']} rollouts x "
        f"{cfg['horizon']} steps each, input noise {cfg['input_noise']:g}, seed {args.seed}); "
        f"all bounds hold together with probability >= {ident.confidence:g}"
    )
    print("\n".join(identification_table(ident)))
    save_systems(ident.models, args.out, identification=ident.records)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
