"""Regenerate the bundled example files ``lqr_meta_analysis/examples/data/*.json``.

Run once; the files are committed. ``tests/test_examples.py`` reruns this into a temporary
folder and checks that the committed files are reproduced (so they never drift silently).

    python experiments/make_examples.py [--out DIR]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lqr_meta_analysis.examples import compleib
from lqr_meta_analysis.generate import perturbed_family, similar_systems
from lqr_meta_analysis.io import save_systems
from lqr_meta_analysis.systems import LQRSystem, SystemSet

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "lqr_meta_analysis" / "examples" / "data"

#: Seeds of the generated examples (documented in lqr_meta_analysis/examples/__init__.py).
SEEDS = {"paper-1x1": 101, "paper-2x2": 202, "paper-20x10": 2010, "boeing747-family": 747}

#: Boeing 747 longitudinal dynamics at 40000 ft, Mach 0.81, discretized (Boyd & Vandenberghe,
#: "Introduction to Applied Linear Algebra" (VMLS), Boeing 747 state-feedback exercise),
#: state (deviations of) speed, climb rate, pitch rate, pitch angle; inputs elevator, thrust.
BOEING_A = [
    [0.99, 0.03, -0.02, -0.32],
    [0.01, 0.47, 4.70, 0.00],
    [0.02, -0.06, 0.40, 0.00],
    [0.01, -0.04, 0.72, 0.99],
]
BOEING_B = [
    [0.01, 0.99],
    [-3.44, 1.66],
    [-0.83, 0.44],
    [-0.47, 0.25],
]


def boeing747() -> LQRSystem:
    return LQRSystem(BOEING_A, BOEING_B, Q=np.eye(4), R=np.eye(2), Psi=0.05 * np.eye(4), name="boeing747")


def build() -> dict[str, SystemSet]:
    """Every bundled example, by name."""
    out = {}
    for name, (d, k) in (("paper-1x1", (1, 1)), ("paper-2x2", (2, 2)), ("paper-20x10", (20, 10))):
        out[name] = similar_systems(d, k, 5, spread=0.25, rng=SEEDS[name], name=name)
    out["paper-scalar-empty"] = SystemSet(
        [LQRSystem([[3.0]], [[4.0]], name="S1"), LQRSystem([[1.0]], [[-1.0]], name="S2")],
        name="paper-scalar-empty",
    )
    out["boeing747"] = SystemSet([boeing747()], name="boeing747")
    out["boeing747-family"] = perturbed_family(
        boeing747(), 5, relative_spread=0.05, rng=SEEDS["boeing747-family"], name="boeing747-family"
    )
    for name in compleib.FAMILIES:  # COMPleib plants, zero-order hold (see examples/compleib.py)
        out[name] = compleib.family(name)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})"
    )
    args = parser.parse_args(argv)
    for name, S in build().items():
        path = args.out / f"{name}.json"
        save_systems(S, path)
        print(f"wrote {path} ({len(S)} systems, d={S.d}, k={S.k})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
