"""Certificates of the paper's claims (Assumption 1, Lemmas 1, 3, 4) and policy audits.

Results are values (frozen dataclasses with ``status``, ``method``, ``message`` and evidence),
re-checked in numpy, and proved in exact rational arithmetic where the data allow (``proof``;
the independent checker is :mod:`lqr_meta_analysis.certify.standalone`). cvxpy is imported only inside
the functions that solve an SDP/LMI, so ``import lqr_meta_analysis.certify`` does not load it.
"""

from __future__ import annotations

from .._core.values import to_jsonable as to_jsonable
from ._result import MethodOutcome as MethodOutcome
from .audit import (
    PolicyAudit as PolicyAudit,
    audit_policy as audit_policy,
    riccati_lower_bound as riccati_lower_bound,
)
from .certificate import (
    Proof as Proof,
    certificate_document as certificate_document,
    prove_verdict as prove_verdict,
    write_certificate as write_certificate,
)
from .hessian_bounds import (
    CounterexampleSearch as CounterexampleSearch,
    Lemma3Check as Lemma3Check,
    Lemma4Check as Lemma4Check,
    lemma3_check as lemma3_check,
    lemma4_check as lemma4_check,
    search_counterexamples as search_counterexamples,
)
from .lemma1 import (
    StepRadii as StepRadii,
    StepSizeRecommendation as StepSizeRecommendation,
    safe_step_sizes as safe_step_sizes,
    step_radii as step_radii,
)
from .meta_learnability import (
    CandidateGain as CandidateGain,
    CheckOptions as CheckOptions,
    CheckResult as CheckResult,
    GainEvaluation as GainEvaluation,
    GainSystemCheck as GainSystemCheck,
    Recommended as Recommended,
    SetLemma1 as SetLemma1,
    SystemCheck as SystemCheck,
    WitnessVerification as WitnessVerification,
    check_meta_learnability as check_meta_learnability,
)
from .proof import ExactProof as ExactProof, prove_common_stabilizer as prove_common_stabilizer
from .stabilizer import (
    METHODS as METHODS,
    STAGES as STAGES,
    Candidate as Candidate,
    DecayCertificate as DecayCertificate,
    Refutation as Refutation,
    StabilizerCertificate as StabilizerCertificate,
    Stage as Stage,
    StageContext as StageContext,
    StageOutcome as StageOutcome,
    certified_decay_rate as certified_decay_rate,
    certify_common_stabilizer as certify_common_stabilizer,
)
from .stationary import (
    StationaryPointResult as StationaryPointResult,
    check_stationary_point as check_stationary_point,
)
from .verify import (
    SystemVerification as SystemVerification,
    Verification as Verification,
    verify_common_stabilizer as verify_common_stabilizer,
)

__all__ = [
    "METHODS",
    "STAGES",
    "Candidate",
    "CandidateGain",
    "CheckOptions",
    "CheckResult",
    "CounterexampleSearch",
    "DecayCertificate",
    "ExactProof",
    "GainEvaluation",
    "GainSystemCheck",
    "Lemma3Check",
    "Lemma4Check",
    "MethodOutcome",
    "PolicyAudit",
    "Proof",
    "Recommended",
    "Refutation",
    "SetLemma1",
    "StabilizerCertificate",
    "Stage",
    "StageContext",
    "StageOutcome",
    "StationaryPointResult",
    "StepRadii",
    "StepSizeRecommendation",
    "SystemCheck",
    "SystemVerification",
    "Verification",
    "WitnessVerification",
    "audit_policy",
    "certificate_document",
    "certified_decay_rate",
    "certify_common_stabilizer",
    "check_meta_learnability",
    "check_stationary_point",
    "lemma3_check",
    "lemma4_check",
    "prove_common_stabilizer",
    "prove_verdict",
    "riccati_lower_bound",
    "safe_step_sizes",
    "search_counterexamples",
    "step_radii",
    "to_jsonable",
    "verify_common_stabilizer",
    "write_certificate",
]
