"""``lqr-meta verify CERT.json [SYSTEMS]``: re-check a certificate with the independent checker.

Exit 0: the certificate proves its claim (and its systems are SYSTEMS, when given); 1: it does
not (one line saying which inequality failed for which system, or which system and matrix
differ from SYSTEMS); 65: malformed file; 66: unreadable file.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ._common import EXIT_DATA, EXIT_FILE, EXIT_OK, EXIT_REFUTED


def register(sub: Any) -> None:
    p = sub.add_parser(
        "verify",
        help="re-check an lqr-meta/certificate file exactly (independent checker)",
        description="Re-check a certificate written by `lqr-meta check --certificate` with the "
        "standalone checker lqr_meta_analysis/certify/standalone.py (exact rational arithmetic, standard "
        "library only). With SYSTEMS, also check that the certificate is about exactly those systems. "
        "Exit 0: proved; 1: not proved or a mismatch; 65: malformed file; 66: unreadable file.",
    )
    p.add_argument("certificate", metavar="CERT.json", help="certificate file")
    p.add_argument("systems", metavar="SYSTEMS", nargs="?",
                   help="systems file or example name the certificate should be about")
    p.set_defaults(func=run)


def mismatch(doc: dict, S: Any) -> str | None:
    """First difference between the certificate's systems and ``S`` (one line), or None."""
    from ..certify import standalone as certcheck

    d, k, names, data = certcheck.read_systems(doc)
    if (d, k) != (S.d, S.k):
        return f"the certificate is about (d, k) = ({d}, {k}) systems, SYSTEMS has ({S.d}, {S.k})"
    if len(data) != len(S):
        return f"the certificate has {len(data)} systems, SYSTEMS has {len(S)}"
    for i, ((A, B), s) in enumerate(zip(data, S, strict=True)):
        for label, M, X in (("A", A, s.A), ("B", B, s.B)):
            for r, row in enumerate(M):
                for c, v in enumerate(row):
                    if v != float(X[r, c]):
                        return (f"system {i} ({names[i]!r}, {s.label!r} in SYSTEMS): {label}[{r}, {c}] is "
                                f"{float(v)!r} in the certificate but {float(X[r, c])!r} in SYSTEMS")
    return None


def run(args: argparse.Namespace) -> int:
    from ..certify import standalone as certcheck

    try:
        with open(args.certificate, encoding="utf-8") as f:
            doc = json.load(f)
    except json.JSONDecodeError as exc:
        print(f"error: {args.certificate}: malformed certificate: not JSON ({exc})", file=sys.stderr)
        return EXIT_DATA
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        print(f"error: cannot read {args.certificate}: {reason}", file=sys.stderr)
        return EXIT_FILE
    try:
        statement = certcheck.check_certificate(doc)
        other = None
        if args.systems is not None:
            from ._common import load_systems_arg

            other = mismatch(doc, load_systems_arg(args.systems))
    except certcheck.Malformed as exc:
        print(f"error: {args.certificate}: malformed certificate: {exc}", file=sys.stderr)
        return EXIT_DATA
    except certcheck.NotProved as exc:
        print(f"NOT PROVED: {exc}")
        return EXIT_REFUTED
    if other is not None:
        print(f"NOT PROVED for {args.systems}: {other}")
        return EXIT_REFUTED
    block = doc["systems"]
    about = f"{block.get('name') or 'systems'} ({len(block['items'])} systems, sha256 {block['sha256'][:12]})"
    same = f"; they are the systems of {args.systems}" if args.systems is not None else ""
    print(f"PROVED: {statement}")
    print(f"  about {about}{same}; checked exactly by lqr_meta_analysis/certify/standalone.py")
    return EXIT_OK
