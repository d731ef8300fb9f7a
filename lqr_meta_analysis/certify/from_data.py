"""A common stabilizer of the true systems behind identified models: the strongest data certificate
that applies, with the small-gain test kept as a method (``lqr-meta check --tasks``).

Methods, strongest first; the first that certifies decides, and the record says which:

``ellipsoid_given``
    the user's gain, by the robust LMI over each task's matrix ellipsoid
    (:func:`~lqr_meta_analysis.certify.ellipsoid.certify_gain_from_data`); a task it does not
    certify over the isotropic ellipsoid is tried over its row-wise ones
    (:func:`~lqr_meta_analysis.certify.ellipsoid.identification_model_sets`: the same event, so
    the same confidence), when its record has the row bounds;
``ellipsoid_synthesis``
    a gain designed over the ellipsoids (shared Lyapunov matrix and ``L = K Y``;
    :func:`~lqr_meta_analysis.certify.ellipsoid.synthesize_gain_from_data`);
``small_gain``
    the ball ``||[dA, dB]||_2 <= eps_i`` around the same models
    (:func:`~lqr_meta_analysis.certify.robust.certify_robust_stabilizer`), which also refutes a
    gain that destabilizes every model of a ball and reports a nominal refutation of the
    identified models. It runs only when no ellipsoid method certified.

The ball contains the ellipsoid, so the ellipsoid certifies whenever the ball does (up to solver
tolerance), and from fewer samples the more anisotropic the data: in
``experiments/bench_data_certificate.py`` (5 open-loop unstable tasks, 10 draws per size) the
samples per task at which half the draws are certified are 20x fewer than the small-gain test
needs on a 3-state chain, 5x on a 4-state, 2-input family and about the same on a dense 3-state
family whose data excite every direction evenly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core.values import to_jsonable
from ..errors import ShapeError
from ..sysid.least_squares import IdentificationRecord
from ..systems import SystemSet, as_system_set
from .ellipsoid import (
    DataCertificate,
    ModelSet,
    certify_gain_from_data,
    covers_line,
    identification_model_sets,
    model_set_from_identification,
    synthesize_gain_from_data,
)
from .robust import RobustCertificate, _given_verdict, certify_robust_stabilizer, robust_margins

__all__ = ["METHODS", "DataCheck", "check_stability_from_data"]

METHODS = ("ellipsoid_given", "ellipsoid_synthesis", "small_gain")


@dataclass(frozen=True, eq=False)
class DataCheck:
    """Verdict of :func:`check_stability_from_data`.

    Attributes
    ----------
    status : str
        ``"certified"``, ``"refuted"`` (by the small-gain method: the identified models have no
        common stabilizer) or ``"inconclusive"``.
    decided_by : str or None
        The method whose verdict this is (None when inconclusive).
    message : str
    covers : str
        What the verdict is a statement about (one line).
    K : ndarray or None
        The certified (or best) gain.
    confidence : float
        ``1 - sum_i (1 - c_i)``.
    margin : float
        The deciding method's margin (relative LMI eigenvalue, or small-gain ``1 - eps ||H||``).
    given : dict or None
        The verdict on the user's gain alone (``status``, ``message``, ``method``).
    methods : dict
        Per method: its result, or ``{"status": "skipped", "reason": ...}``.
    models : tuple of ModelSet
    """

    status: str
    decided_by: str | None
    message: str
    covers: str
    K: NDArray[np.float64] | None
    confidence: float
    margin: float
    given: dict | None
    methods: dict[str, Any]
    models: tuple[ModelSet, ...] = ()

    @property
    def data_certificate(self) -> DataCertificate | None:
        """The ellipsoid certificate that decided, if one did (what ``--certificate`` writes)."""
        result = self.methods.get(self.decided_by or "")
        return result if isinstance(result, DataCertificate) else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "decided_by": self.decided_by,
            "message": self.message,
            "covers": self.covers,
            "K": to_jsonable(self.K),
            "confidence": to_jsonable(self.confidence),
            "margin": to_jsonable(self.margin),
            "given": to_jsonable(self.given),
            "models": [m.to_dict() for m in self.models],
            "methods": {
                name: r.to_dict() if isinstance(r, DataCertificate | RobustCertificate) else to_jsonable(r)
                for name, r in self.methods.items()
            },
        }


def check_stability_from_data(
    models: SystemSet,
    records: Sequence[IdentificationRecord],
    *,
    gain: ArrayLike | None = None,
    rng: np.random.Generator | int | None = None,
    prove: bool = True,
) -> DataCheck:
    """Certify a common stabilizer of every true system behind identified models.

    Parameters
    ----------
    models : SystemSet
        The identified ``(A_hat_i, B_hat_i)`` (an identified systems file, or
        :attr:`lqr_meta_analysis.sysid.IdentifiedSet.models`).
    records : sequence of IdentificationRecord
        Each model's error bound: ``eps_i`` for the small-gain method, ``metric`` and ``gamma``
        for the ellipsoid (records written before 0.2.0 have only ``eps``: the ellipsoid methods
        are then skipped, with the reason).
    gain : array_like, shape (k, d), optional
        A candidate, tested first.
    rng : Generator, int or None
        Seeds the small-gain method's nominal search.
    prove : bool
        Prove the ellipsoid LMIs exactly (an unproved one is not certified).

    Returns
    -------
    DataCheck
    """
    S = as_system_set(models)
    recs = tuple(records)
    if len(recs) != len(S):
        raise ShapeError(f"{len(recs)} identification records for {len(S)} models")
    K_user = None if gain is None else np.asarray(gain, dtype=np.float64)
    joint = 1.0 - sum(1.0 - r.confidence for r in recs)
    methods: dict[str, Any] = {}
    sets: tuple[ModelSet, ...] = ()
    missing = [
        s.label for s, r in zip(S, recs, strict=True) if r.metric is None or not math.isfinite(r.gamma)
    ]
    if missing:
        reason = f"no ellipsoid recorded for {missing} (identified before 0.2.0: identify again)"
        methods["ellipsoid_given"] = methods["ellipsoid_synthesis"] = {"status": "skipped", "reason": reason}
    else:
        sets = tuple(
            model_set_from_identification(s.A, s.B, r, name=s.label) for s, r in zip(S, recs, strict=True)
        )
        if K_user is not None:
            given_cert = _given_over_sets(S, recs, sets, K_user, prove)
            methods["ellipsoid_given"] = given_cert
            if given_cert.status == "certified":
                sets = given_cert.models
        else:
            methods["ellipsoid_given"] = {"status": "skipped", "reason": "no gain given"}
        given_ok = isinstance(methods["ellipsoid_given"], DataCertificate) and (
            methods["ellipsoid_given"].status == "certified"
        )
        methods["ellipsoid_synthesis"] = (
            {"status": "skipped", "reason": "decided by ellipsoid_given"}
            if given_ok
            else synthesize_gain_from_data(sets, prove=prove)
        )
    decided = next(
        (
            name
            for name in ("ellipsoid_given", "ellipsoid_synthesis")
            if isinstance(methods[name], DataCertificate) and methods[name].status == "certified"
        ),
        None,
    )
    covers = (
        covers_line(sets, joint)
        if sets
        else (
            "every linear system within eps_i of its identified model (2-norm ball) at confidence "
            f"{joint:.4g}"
        )
    )
    flags = [r.diagnostics is not None and r.diagnostics.flagged for r in recs]
    eps, confs = [r.eps for r in recs], [r.confidence for r in recs]
    given = None
    if K_user is not None:
        g = methods["ellipsoid_given"]
        if isinstance(g, DataCertificate) and g.status == "certified":
            given = {
                "status": g.status,
                "message": g.message,
                "confidence": g.confidence,
                "margin": g.margin,
                "refuted_systems": [],
                "method": "ellipsoid_given",
            }
        else:  # the ball can refute a gain (it destabilizes every model within eps of one task)
            v = _given_verdict(robust_margins(S, K_user, eps, confs, flags), joint)
            given = {**{k: x for k, x in v.items() if k != "margins"}, "method": "small_gain"}
    if decided is not None:
        cert: DataCertificate = methods[decided]
        methods["small_gain"] = {"status": "skipped", "reason": f"decided by {decided}"}
        return DataCheck(
            "certified", decided, cert.message, covers, cert.K, joint, cert.margin, given, methods, sets
        )
    small = certify_robust_stabilizer(S, eps, confs, flagged=flags, gain=K_user, rng=rng)
    methods["small_gain"] = small
    if small.status != "inconclusive":
        return DataCheck(
            small.status,
            "small_gain",
            small.message,
            covers,
            small.K,
            small.confidence,
            small.margin,
            given,
            methods,
            sets,
        )
    tried = [f"{name}: {_short(methods[name])}" for name in METHODS]
    message = "no method certified a common stabilizer of the true systems (" + "; ".join(tried) + ")"
    return DataCheck(
        "inconclusive", None, message, covers, small.K, joint, small.margin, given, methods, sets
    )


def _given_over_sets(
    S: SystemSet, recs: Sequence[IdentificationRecord], sets: Sequence[ModelSet], K: NDArray[np.float64],
    prove: bool,
) -> DataCertificate:
    """:func:`certify_gain_from_data` of ``K`` over the isotropic ``sets``; if a task fails, over
    the first of its :func:`identification_model_sets` that certifies ``K`` alone (numpy re-check),
    the joint verdict (re-checked, proved if ``prove``) then over the chosen sets."""
    cert = certify_gain_from_data(sets, K, prove=prove)
    if cert.status == "certified" or cert.K is None:
        return cert
    chosen = list(sets)
    for i, (s, r, mg) in enumerate(zip(S, recs, cert.margins, strict=True)):
        if mg.ok:
            continue
        for alt in identification_model_sets(s.A, s.B, r, name=s.label)[1:]:
            if certify_gain_from_data([alt], K, prove=False).status == "certified":
                chosen[i] = alt
                break
    if all(c is m for c, m in zip(chosen, sets, strict=True)):
        return cert
    return certify_gain_from_data(chosen, K, prove=prove)


def _short(result: Any) -> str:
    if isinstance(result, dict):
        return f"skipped ({result['reason']})"
    return str(result.message)
