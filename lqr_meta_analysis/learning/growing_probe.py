"""A rollout probe whose horizon grows with its own growth estimate, for tasks without trajectories.

A rollout probe cannot see an instability slower than its horizon (``1.004^50 = 1.22``).
:func:`growing_probe` runs rounds of rollouts, each at least twice as long as the last; a
per-step rate ``rho_hat`` from how the mean stage cost changes between rounds, and a next
horizon of at least ``log(growth_factor) / |log rho_hat|`` (``~ c / |1 - rho_hat|``: a slow
instability must show within it), until the cost has settled within :data:`SETTLED_TOL` at
:data:`SETTLED_Z` standard errors (pass), grown by ``growth_factor`` (fail), or the horizon
would pass :data:`PROBE_HORIZON_FACTOR` times ``probe_horizon`` (fail). A gain that passes is
"not certified: passed a probe of N rollouts x L steps", never stable.

Not in the paper (keeps the iterates of Algorithm 3 in the stable set of Assumption 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..tasks.task_set import run_rollouts
from .config import TrainConfig

__all__ = [
    "PROBE_HORIZON_FACTOR", "ROUND_GROWTH", "SETTLED_TOL", "SETTLED_Z", "ProbeOutcome", "growing_probe",
]

#: The growing probe stops at this many times ``probe_horizon``.
PROBE_HORIZON_FACTOR = 16
#: The growing probe passes when ``|log r| <= log(1 + SETTLED_TOL)`` holds at ``SETTLED_Z``
#: standard errors (``r``: ratio of the second-half mean stage costs of successive rounds).
SETTLED_TOL = 0.25
SETTLED_Z = 3.0
#: A round of the growing probe is at most this many times longer than the last.
ROUND_GROWTH = 4


@dataclass(frozen=True)
class ProbeOutcome:
    """Result of :func:`growing_probe` on one task.

    Attributes
    ----------
    passed : bool
    rollouts : int
        Rollouts run (all rounds).
    horizon : int
        Length of the last round's rollouts.
    growth : float
        Second-half over first-half mean stage cost in the last round (``inf`` if diverged).
    note : str
        Why it failed ("" if it passed).
    """

    passed: bool
    rollouts: int
    horizon: int
    growth: float
    note: str = ""


def growing_probe(
    task: Any, K: NDArray[np.float64], config: TrainConfig, *, rng: np.random.Generator | int | None
) -> ProbeOutcome:
    """A rollout probe of ``K`` whose horizon grows with its own growth estimate (module docstring).

    Rounds of ``probe_rollouts`` rollouts through :func:`~lqr_meta_analysis.tasks.run_rollouts`
    (any task), the first of ``probe_horizon`` steps. Round ``j`` fails on a diverged rollout or a
    growth ``g_j`` (mean stage cost over the second half over the first) above
    ``growth_factor``. From the second round on, ``r_j`` is the ratio of the second-half mean
    costs of rounds ``j`` and ``j - 1`` (windows after the first round's transient): the probe
    passes once ``|log r_j| + SETTLED_Z se(log r_j) <= log(1 + SETTLED_TOL)``. Else the next
    horizon is ``log(growth_factor) / |log rho_hat|`` (an instability at that rate grows the cost
    ``growth_factor`` times within it), kept between ``2 L`` and ``ROUND_GROWTH L``, with the
    per-step rate ``log rho_hat = (2/3) log r_j / (L_j - L_{j-1})`` (window centers ``3 L / 4``
    apart by ``3 (L_j - L_{j-1}) / 4``, cost ``~ rho^{2t}``; ``log g_0 / L_0`` after the first
    round). It fails when the horizon would pass :data:`PROBE_HORIZON_FACTOR` times
    ``probe_horizon``. Round ``j`` draws from ``rng.spawn(...)[j]``.

    Not in the paper (keeps the iterates of Algorithm 3 in the stable set of Assumption 1).
    """
    N, L = config.probe_rollouts, config.probe_horizon
    L_max = PROBE_HORIZON_FACTOR * L
    streams = np.random.default_rng(rng).spawn(2 + int(math.log2(PROBE_HORIZON_FACTOR)))
    tol = math.log1p(SETTLED_TOL)
    total, prev = 0, None
    for stream in streams:
        out = run_rollouts(task, np.broadcast_to(K, (N, *K.shape)), horizon=L, rng=stream,
                           divergence_bound=config.divergence_bound)
        total += N
        if out.n_diverged:
            return ProbeOutcome(False, total, L, math.inf,
                                f"{out.n_diverged} of {N} rollouts of {L} steps diverged")
        half = L // 2
        late = out.late_costs
        first = (L * out.costs - (L - half) * late) / half
        ml = max(float(np.mean(late)), 1e-300)
        g = ml / max(float(np.mean(first)), 1e-300)
        if not g <= config.growth_factor:
            return ProbeOutcome(False, total, L, g, f"the stage cost grows {g:.3g}x within {L} steps")
        rel_var = float(np.var(late, ddof=1)) / ml**2 / N if N > 1 else math.inf
        if prev is None:
            rate = abs(math.log(g)) / L
        else:
            L_prev, ml_prev, var_prev = prev
            lr = math.log(ml / ml_prev)
            if abs(lr) + SETTLED_Z * math.sqrt(rel_var + var_prev) <= tol:
                return ProbeOutcome(True, total, L, g)
            rate = 2.0 * abs(lr) / (3.0 * (L - L_prev))
        if L >= L_max:
            break
        prev = (L, ml, rel_var)
        need = math.ceil(math.log(config.growth_factor) / rate) if rate > 0 else L_max
        L = min(max(2 * L, min(need, ROUND_GROWTH * L)), L_max)
    return ProbeOutcome(False, total, L, g,
                        f"the stage cost did not settle within {L} steps (growth {g:.3g}x)")

