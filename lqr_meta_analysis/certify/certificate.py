"""The ``lqr-meta/certificate`` v1 file: a self-contained, exactly checkable verdict.

:func:`prove_verdict` turns a verdict of :func:`~.stabilizer.certify_common_stabilizer` into the
claim block of a certificate and proves it with the independent checker
(:mod:`lqr_meta_analysis.certify.standalone`); :func:`certificate_document` assembles the file
(docs/certificate-schema.md), :func:`write_certificate` writes it atomically.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from .._core.atomic import write_json
from ..systems import as_system_set
from . import standalone as certcheck
from ._coeff import coeff_hull_system
from ._lp import MotzkinCertificate
from ._moment import BranchCertificate, MomentCertificate, checker_piece
from ._refutation import recheck_refutation
from ._shor import ShorCertificate, checker_block
from .proof import (
    PROOF_BUDGET,
    ExactProof,
    exact_systems,
    identify_rows,
    motzkin_rows,
    prove_common_stabilizer,
    prove_schur_stabilizer,
    prove_uncontrollable_mode,
)

#: Why a refutation proved by the package's exact re-check has no certificate file (too large
#: for the standalone checker's limits).
NOT_CHECKABLE = "not checkable by the standalone checker"

__all__ = ["NOT_CHECKABLE", "Proof", "prove_verdict", "unproved", "systems_block", "certificate_document",
           "data_certificate_document", "write_certificate"]

@dataclass(frozen=True)
class Proof:
    """Outcome of the exact step for one verdict.

    Attributes
    ----------
    verdict : str
        ``"proved"``: the independent checker accepts the claim block, or (a refutation beyond
        the checker's size limit, then ``block`` is None) the package's exact re-check accepts it
        (``reason`` says so). Otherwise the evidence is
        floating-point only and ``reason`` says why the exact step did not prove it:
        ``"certified"`` for a stabilizer (numpy re-check with margin), ``"numerical"`` for a
        refutation (e.g. a PBH test on a nearly, not exactly, uncontrollable mode).
    reason : str
    claim : str
        ``"common_stabilizer"`` or ``"no_common_stabilizer"``.
    block : dict or None
        The certificate's ``stabilizer`` or ``refutation`` object (exact numbers as strings).
    seconds : float
    exact : ExactProof or None
        Details of a stabilizer proof (rounded K, P_i, gamma, attempts).
    """

    verdict: str
    reason: str
    claim: str
    block: dict | None
    seconds: float
    exact: ExactProof | None = None

    @property
    def proved(self) -> bool:
        return self.verdict == "proved"

    @property
    def stopped_by(self) -> str:
        """``"time_limit"`` if the caller's time budget ended the exact step, else ``"done"``
        (a refutation's exact re-check has no budget)."""
        return "done" if self.exact is None else self.exact.stopped_by

    def to_dict(self) -> dict:
        """The ``proof`` object of the check schema."""
        ex = self.exact
        return {
            "verdict": self.verdict, "reason": self.reason, "claim": self.claim, "seconds": self.seconds,
            "bits": None if ex is None or ex.P is None else (ex.bits or 53),
            "gamma": None if ex is None or ex.gamma is None else str(ex.gamma),
            "stopped_by": self.stopped_by,
        }


def prove_verdict(systems, result, *, time_budget: float = PROOF_BUDGET) -> Proof | None:
    """Exact proof of a certified or refuted :class:`~.stabilizer.StabilizerCertificate`.

    ``time_budget``: a wall-clock cap (seconds) on a stabilizer proof, none by default
    (:data:`~.proof.PROOF_BUDGET`). Returns None for an inconclusive result (there is no claim to
    prove).
    """
    S = as_system_set(systems)
    t0 = time.perf_counter()
    if result.status == "certified":
        if getattr(result, "K_exact", None) is not None:  # an exact rational witness, no P_i
            ex = prove_schur_stabilizer(S, result.K_exact)
        else:
            ex = prove_common_stabilizer(S, result.K, result.P, result.decay_rate, time_budget=time_budget)
        return Proof("proved" if ex.proved else "certified", ex.reason, "common_stabilizer",
                     ex.stabilizer_block() if ex.K is not None else None, time.perf_counter() - t0, ex)
    if result.status != "refuted" or result.refutation is None:
        return None
    method, cert = result.refutation.method, result.refutation.certificate
    work = len(S) * S.d**4 * (S.d + 1) ** S.k
    if method == "coeff_hull" and S.k >= 2 and work > certcheck.MAX_POLY_WORK:
        return _package_only(S, result.refutation, t0,
                             f" (n d^4 (d + 1)^k = {work} exceeds its limit {certcheck.MAX_POLY_WORK})")
    if isinstance(cert, MotzkinCertificate):
        variables = coeff_hull_system(S)[1] if method == "coeff_hull" else None
        try:
            ids = identify_rows(S, cert.G_rows, cert.c, variables)
        except ValueError as exc:
            return Proof("numerical", f"the LP rows cannot be named for the checker: {exc}",
                         "no_common_stabilizer", None, time.perf_counter() - t0)
        rows = motzkin_rows(S, ids, [str(y) for y in cert.multipliers])
        motzkin = {"kind": "motzkin", "method": method, "rows": rows}
        block: dict | None = motzkin
        try:
            reason = certcheck.check_motzkin(motzkin, S.d, S.k, [s.label for s in S], exact_systems(S))
            verdict = "proved"
        except certcheck.NotProved as exc:
            reason, verdict = f"the exact re-check of the LP multipliers failed: {exc}", "numerical"
    elif method == "pbh":
        index = [s.label for s in S].index(cert.name)
        pbh = prove_uncontrollable_mode(S[index], index)
        block, reason = pbh.block, pbh.reason
        verdict = "proved" if pbh.status == "proved" else "numerical"
    elif isinstance(cert, MomentCertificate | BranchCertificate | ShorCertificate):
        if work > certcheck.MAX_POLY_WORK:
            return _package_only(S, result.refutation, t0,
                                 f" (n d^4 (d + 1)^k = {work} exceeds its limit {certcheck.MAX_POLY_WORK})")
        if isinstance(cert, ShorCertificate):
            block = {"kind": "shor", "method": method, **checker_block(S, cert)}
            check = certcheck.check_shor
        else:
            pieces = cert.pieces if isinstance(cert, BranchCertificate) else (cert,)
            block = {"kind": "moment", "method": method, "pieces": [checker_piece(S, p) for p in pieces]}
            check = certcheck.check_moment
        try:
            reason = check(block, S.d, S.k, [s.label for s in S], exact_systems(S))
            verdict = "proved"
        except (certcheck.NotProved, certcheck.Malformed) as exc:  # the package and the checker disagree
            reason = f"the independent checker rejects the Positivstellensatz identity: {exc}"
            verdict = "numerical"
    else:
        return Proof("numerical", f"the independent checker has no rule for a refutation by {method!r}",
                     "no_common_stabilizer", None, time.perf_counter() - t0)
    return Proof(verdict, reason, "no_common_stabilizer", block, time.perf_counter() - t0)


def _package_only(S, refutation, t0: float, why: str = "") -> Proof:
    """A refutation proved by the package's exact re-check (:func:`~._refutation.recheck_refutation`:
    rows or constraints rebuilt from the data) that the standalone checker cannot take."""
    ok, how = recheck_refutation(S, refutation)
    if not ok:
        return Proof("numerical", f"the exact re-check of the {refutation.method} certificate failed ({how})",
                     "no_common_stabilizer", None, time.perf_counter() - t0)
    reason = f"proved in exact rational arithmetic by the package ({how}); {NOT_CHECKABLE}{why}"
    return Proof("proved", f"{reason}; no certificate file written", "no_common_stabilizer", None,
                 time.perf_counter() - t0)


def unproved(result, reason: str) -> Proof | None:
    """The :class:`Proof` of a verdict whose exact step was not run (None if inconclusive)."""
    if result.status == "certified":
        return Proof("certified", reason, "common_stabilizer", None, 0.0)
    if result.status == "refuted":
        return Proof("numerical", reason, "no_common_stabilizer", None, 0.0)
    return None


def systems_block(systems) -> dict:
    """The certificate's ``systems`` object: the ``(A_i, B_i)`` data as float hex strings."""
    S = as_system_set(systems)
    items = [{"name": s.label, "A": [[float(x).hex() for x in r] for r in s.A],
              "B": [[float(x).hex() for x in r] for r in s.B]} for s in S]
    sha = certcheck.systems_sha256(S.d, S.k, [(A, B) for A, B in exact_systems(S)])
    return {"name": S.name, "d": S.d, "k": S.k, "n": len(S), "items": items, "sha256": sha}


def certificate_document(systems, proof: Proof, *, provenance: dict | None = None) -> dict:
    """The ``lqr-meta/certificate`` v1 document for a proof (proved or not)."""
    if proof.block is None:
        raise ValueError(f"nothing to write: {proof.reason}")
    key = "stabilizer" if proof.claim == "common_stabilizer" else "refutation"
    doc = {
        "format": certcheck.FORMAT,
        "version": certcheck.VERSION,
        "claim": proof.claim,
        "verdict": proof.verdict,
        "reason": proof.reason,
        "systems": systems_block(systems),
        key: proof.block,
    }
    if provenance is not None:
        doc["provenance"] = provenance
    return doc


def data_certificate_document(cert, *, name: str | None = None, provenance: dict | None = None) -> dict:
    """The ``lqr-meta/certificate`` v1 document of a proved data certificate
    (:class:`~.ellipsoid.DataCertificate`): claim ``robust_stabilizer``, the model centers as the
    systems, each task's ``W_i`` and ``C_i`` in ``models``, the exact ``K``, ``Y_i``, ``mu_i``."""
    from ..systems import LQRSystem, SystemSet

    if cert.proof is None or not cert.proof.proved:
        raise ValueError(f"nothing to write: the data certificate is {cert.status} and not proved exactly")
    centers = SystemSet([LQRSystem(m.A_hat, m.B_hat, name=m.name) for m in cert.models], name=name)

    def hexes(M) -> list[list[str]]:
        return [[float(x).hex() for x in r] for r in M]

    items = [{"name": m.name, "W": hexes(m.W), "C": hexes(m.C), "confidence": m.confidence,
              "source": m.source, "flagged": m.flagged} for m in cert.models]
    exact = [(certcheck.matrix(it["W"], m.d + m.k, m.d + m.k, "W"), certcheck.matrix(it["C"], m.d, m.d, "C"))
             for it, m in zip(items, cert.models, strict=True)]
    doc = {
        "format": certcheck.FORMAT,
        "version": certcheck.VERSION,
        "claim": "robust_stabilizer",
        "verdict": "proved",
        "reason": cert.proof.reason,
        "confidence": cert.confidence,
        "covers": cert.covers,
        "systems": systems_block(centers),
        "models": {"items": items, "sha256": certcheck.models_sha256(exact)},
        "robust": {"kind": "ellipsoid", "method": cert.method, **cert.proof.evidence_block()},
    }
    if provenance is not None:
        doc["provenance"] = provenance
    return doc


def write_certificate(path, doc: dict) -> None:
    """Write a certificate document atomically."""
    write_json(path, doc)
