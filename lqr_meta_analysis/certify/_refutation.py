"""Re-check a refutation of Assumption 1.1 from the data alone (no object of the run is trusted).

:func:`recheck_refutation` rebuilds the rows or constraints the certificate refers to from the
systems (the float data as exact rationals) and verifies the certificate's numbers against them:

* Motzkin (``slab_lp``, ``jury_lp``, ``necessary_lp``, ``coeff_hull``): the rows at ``row_index``
  of the rebuilt :class:`~._lp.StrictSystem` must equal the certificate's, and ``y >= 0``,
  ``y != 0``, ``sum_j y_j G_j = 0``, ``sum_j y_j c_j <= 0`` hold exactly;
* ``moment_sdp``: :func:`~._moment.check_certificate` with exact arithmetic on the rebuilt
  constraints (for a branch tree, on every leaf, and the leaves' paths must form a complete binary
  tree, :func:`~._moment.tree_gap`);
* ``shor_sdp``: :func:`~._shor.recheck_shor` (the scaled constraints rebuilt from the data and the
  certificate's basis, the identity checked in exact arithmetic);
* ``pbh``: the PBH test of the named system, run again, finds it not stabilizable.
"""

from __future__ import annotations

from fractions import Fraction

from ._coeff import coeff_hull_system
from ._lp import MotzkinCertificate, jury2_system, necessary_system, slab_system
from ._moment import BranchCertificate, MomentCertificate, check_certificate, relaxation_constraints, tree_gap
from ._pbh import PBHResult, pbh_test
from ._shor import ShorCertificate, recheck_shor

__all__ = ["recheck_refutation"]

def _moment_ok(systems, cert: MomentCertificate) -> bool:
    numbers = {"c": cert.c, "w": cert.w, "nu": cert.nu, "Z": cert.Z, "Z0": cert.Z0}
    cons = relaxation_constraints(systems, cert.products, cert.path, fresh=True)
    exact = check_certificate(cons, numbers, exact=True)["exact"]
    return bool(exact is not None and exact["ok"])


_BUILDERS = {
    "slab_lp": slab_system,
    "jury_lp": jury2_system,
    "necessary_lp": necessary_system,
    "coeff_hull": lambda S: coeff_hull_system(S)[0],
}


def recheck_refutation(systems, refutation) -> tuple[bool, str]:
    """``(ok, how)``: whether ``refutation`` (a :class:`~.stabilizer.Refutation`) re-checks."""
    cert = refutation.certificate
    if isinstance(cert, PBHResult):
        again = [pbh_test(s) for s in systems if s.label == cert.name]
        ok = bool(again) and not again[0].stabilizable
        return ok, "PBH test re-run on the named system"
    if isinstance(cert, ShorCertificate):
        return recheck_shor(systems, cert)
    if isinstance(cert, BranchCertificate):
        gap = tree_gap([p.path for p in cert.pieces])
        if gap is not None:
            return False, f"the pieces are not the leaves of a complete tree of half-spaces: {gap}"
        ok = all(_moment_ok(systems, p) for p in cert.pieces)
        return ok, (f"every leaf of the tree ({len(cert.pieces)} pieces on half-spaces covering z-space) "
                    "re-checked exactly (Positivstellensatz identities)")
    if isinstance(cert, MomentCertificate):
        if cert.path:
            return False, "a single Positivstellensatz identity on a half-space covers not all of z-space"
        return _moment_ok(systems, cert), "Positivstellensatz identity re-checked exactly"
    if isinstance(cert, MotzkinCertificate):
        st = _BUILDERS[refutation.method](systems)
        rows = [st.G[j] for j in cert.row_index]
        cs = [st.c[j] for j in cert.row_index]
        y = list(cert.multipliers)
        same = list(cs) == list(cert.c) and all(
            list(r) == list(g) for r, g in zip(rows, cert.G_rows, strict=True))
        comb = [sum((yj * r[col] for yj, r in zip(y, rows, strict=True)), Fraction(0)) for col in range(st.n)]
        rhs = sum((yj * cj for yj, cj in zip(y, cs, strict=True)), Fraction(0))
        ok = same and all(v >= 0 for v in y) and any(v > 0 for v in y) and not any(comb) and rhs <= 0
        return bool(ok), "Motzkin multipliers re-checked exactly on rows rebuilt from the data"
    return False, f"unknown certificate type {type(cert).__name__}"
