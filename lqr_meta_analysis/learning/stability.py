"""Is the gain a run returns stabilizing? Exact with models; certified from data without them.

A rollout probe (:func:`~lqr_meta_analysis.learning.trainer.probe_stability`) cannot see an
instability slower than its horizon: a gain with ``rho(A - B K) = 1.005`` grows by only
``1.005^50 = 1.28`` over 50 steps. Without models, :func:`check_final_gain` therefore excites
every task around the gain (``u = -K x + s e``), identifies it with a high-probability error
ellipsoid (:func:`~lqr_meta_analysis.sysid.identify_tasks`) and certifies the gain for every
linear system consistent with the data
(:func:`~lqr_meta_analysis.certify.ellipsoid.certify_gain_from_data`, proved exactly), or
refutes it when it destabilizes every model within the small-gain ball of some task
(:func:`~lqr_meta_analysis.certify.robust.robust_margins`). The record says which, with the
confidence; a gain that only passed the probe is "not certified", never "stable".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._core.linalg import spectral_radius_of
from .._core.values import to_jsonable
from ..errors import ValidationError
from ..tasks.protocol import SupportsTrajectories
from ..tasks.task_set import TaskSet
from .config import TrainConfig

__all__ = ["StabilityRecord", "check_final_gain"]

#: Spawn key of the data check's random stream (``SeedSequence(seed, spawn_key=(key,))``),
#: apart from the iterations' and the initial probe's streams.
CHECK_KEY = 2**32 + 1


@dataclass(frozen=True)
class StabilityRecord:
    """What is known about the stability of a gain on a task set.

    Attributes
    ----------
    status : str
        ``"stable"`` (exact, every task has a model), ``"unstable"`` (exact), ``"certified"``
        (from data, at ``confidence``), ``"refuted"`` (from data: destabilizes a true system with
        probability at least ``confidence``), ``"not_certified"`` or ``"skipped"``.
    method : str
        ``"exact"``, ``"ellipsoid_analysis"``, ``"small_gain"``, ``"probe"`` or ``"none"``.
    statement : str
        One line for the run's record.
    confidence : float or None
    details : dict
        Method-specific evidence (JSON-able): spectral radii, the data certificate, the
        identification settings.
    """

    status: str
    method: str
    statement: str
    confidence: float | None = None
    details: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "method": self.method,
            "statement": self.statement,
            "confidence": self.confidence,
            "details": to_jsonable(self.details),
        }


def check_final_gain(
    tasks: TaskSet,
    K: NDArray[np.float64],
    config: TrainConfig,
    *,
    probe: Any | None = None,
    rng: np.random.Generator | int | None = None,
) -> StabilityRecord:
    """The :class:`StabilityRecord` of ``K`` on ``tasks`` (module docstring).

    Parameters
    ----------
    tasks : TaskSet
    K : ndarray, shape (k, d)
    config : TrainConfig
        ``final_check``, ``check_rollouts``, ``check_horizon``, ``check_input_noise`` and
        ``check_confidence`` say what is done without models.
    probe : StabilityProbe, optional
        The last probe the gain passed (its size is quoted when nothing better is available).
    rng : Generator, int or None
        The data check's stream.
    """
    models = tasks.models()
    if models is not None:
        rho = [spectral_radius_of(s.A - s.B @ K) for s in models]
        worst = max(rho)
        status = "stable" if worst < 1 else "unstable"
        statement = f"{status} on every task's model (exact: max rho = {worst:.6g})"
        return StabilityRecord(status, "exact", statement, details={"rho": rho})
    probed = _probe_words(config, probe)
    if config.final_check == "none":
        return StabilityRecord("skipped", "none", "not checked (final_check = 'none')")
    without = [t.name for t in tasks if not isinstance(t, SupportsTrajectories)]
    if config.final_check == "probe" or without:
        why = (
            f"tasks {without} return no trajectories to identify" if without else "final_check = 'probe'"
        )
        return StabilityRecord("not_certified", "probe", f"not certified: {probed} ({why})")
    return _from_data(tasks, K, config, probed, rng)


def _probe_words(config: TrainConfig, probe: Any | None) -> str:
    n = config.probe_rollouts if probe is None else probe.rollouts // max(len(probe.growth), 1)
    return f"passed a probe of {n} rollouts x {config.probe_horizon} steps per task"


def _from_data(
    tasks: TaskSet, K: NDArray[np.float64], config: TrainConfig, probed: str, rng: Any
) -> StabilityRecord:
    from ..certify.ellipsoid import certify_gain_from_data, covers_line, model_set_from_identification
    from ..certify.robust import _given_verdict, robust_margins
    from ..sysid.experiment import identify_tasks

    size = f"{config.check_rollouts} rollouts x {config.check_horizon} steps per task"
    settings = {
        "rollouts": config.check_rollouts,
        "horizon": config.check_horizon,
        "input_noise": config.check_input_noise,
        "confidence": config.check_confidence,
    }
    try:
        ident = identify_tasks(
            tasks,
            rollouts=config.check_rollouts,
            horizon=config.check_horizon,
            input_noise=config.check_input_noise,
            confidence=config.check_confidence,
            gain=K,
            rng=rng,
        )
    except ValidationError as exc:
        return StabilityRecord(
            "not_certified", "probe", f"not certified: {probed}; the data check failed to identify ({exc})",
            details={"identification": settings},
        )
    S, recs = ident.models, ident.records
    sets = [model_set_from_identification(s.A, s.B, r, name=s.label) for s, r in zip(S, recs, strict=True)]
    cert = certify_gain_from_data(sets, K)
    details: dict[str, Any] = {"identification": settings, "warnings": list(ident.warnings),
                               "ellipsoid": cert.to_dict()}
    joint = cert.confidence
    if cert.status == "certified":
        how = "proved exactly" if cert.proof is not None and cert.proof.proved else "re-checked in numpy"
        statement = (
            f"certified from data at confidence {joint:.4g} (ellipsoid LMI, {how}; {size}): "
            f"{covers_line(sets, joint)}"
        )
        return StabilityRecord("certified", "ellipsoid_analysis", statement, joint, details)
    flags = [r.diagnostics is not None and r.diagnostics.flagged for r in recs]
    margins = robust_margins(S, K, [r.eps for r in recs], [r.confidence for r in recs], flags)
    verdict = _given_verdict(margins, joint)
    details["small_gain"] = {k: v for k, v in verdict.items() if k != "margins"}
    if verdict["status"] == "refuted":
        statement = f"refuted from data ({size}): {verdict['message']}"
        return StabilityRecord("refuted", "small_gain", statement, float(verdict["confidence"]), details)
    statement = f"not certified: {probed}; the data check ({size}) did not certify it ({cert.message})"
    return StabilityRecord("not_certified", "probe", statement, None, details)
