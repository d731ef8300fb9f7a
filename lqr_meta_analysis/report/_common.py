"""Pieces shared by the report builders: tables from dicts, provenance, validation of inputs."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, TypeGuard

import numpy as np

from .._core import values as _values
from ..errors import FileFormatError
from ._format import fmt_value
from ._model import Cell, Code, Section, Table, num, text

__all__ = [
    "require_format",
    "is_number",
    "kv_table",
    "records_table",
    "scalar_items",
    "provenance_section",
    "ratio",
    "label_of",
]


def require_format(result: Any, expected: str, *, version: int = 1) -> Mapping[str, Any]:
    """Check ``result["format"] == expected`` and the schema version; raise FileFormatError if not."""
    if not isinstance(result, Mapping):
        raise FileFormatError(f"report input must be a JSON object (dict), got {type(result).__name__}")
    fmt = result.get("format")
    if fmt != expected:
        raise FileFormatError(f"report input has format {fmt!r}; expected {expected!r}")
    ver = result.get("version")
    if ver != version:
        raise FileFormatError(
            f"report input {expected!r} has version {ver!r}; this renderer reads version {version}"
        )
    return result


def is_number(v: Any) -> TypeGuard[int | float]:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def ratio(a: Any, b: Any) -> float | None:
    """:func:`lqr_meta_analysis._core.values.ratio` of two JSON values, ``None`` (shown as n/a) where
    it is undefined or a value is not a number."""
    q = _values.ratio(a, b) if is_number(a) and is_number(b) else math.nan
    return None if math.isnan(q) else q


_LABELS = {
    # shared vocabulary of labels for keys (unknown keys are shown by their own name)
    "verdict": "verdict",
    "decided_by": "decided by",
    "witness_method": "witness from",
    "n_systems": "number of systems",
    "eta": "inner step eta",
    "max_spectral_radius": "max_i rho(A_i - B_i K)",
    "decay_rate": "certified common contraction gamma",
    "margin": "margin",
    "seconds": "time (s)",
    "gradient_norm": "||grad L(K)||_F",
}


def label_of(key: str) -> str:
    return _LABELS.get(key, key.replace("_", " "))


def scalar_items(d: Mapping[str, Any], *, skip: Iterable[str] = ()) -> list[tuple[str, Any]]:
    """Items of ``d`` whose values are numbers, booleans, ``None`` or short strings, in order."""
    skip = set(skip)
    out = []
    for k, v in d.items():
        if k in skip:
            continue
        if v is None or isinstance(v, (bool, int, float)) or (isinstance(v, str) and len(v) <= 200):
            out.append((k, v))
    return out


def value_cell(v: Any, path: str | None) -> Cell:
    if isinstance(v, str):
        return text(v)
    if isinstance(v, bool):
        return text("yes" if v else "no")
    if v is None or is_number(v):
        return num(v, path)
    return text(fmt_value(v), code=True)


def kv_table(
    id: str, caption: str, rows: Sequence[tuple[str, Any, str | None]], *, note: str | None = None
) -> Table:
    """A two-column table ``quantity | value``; ``rows`` are ``(label, value, json_path)``."""
    return Table(
        id, caption, ("quantity", "value"), [(text(lbl), value_cell(v, p)) for lbl, v, p in rows], note
    )


def dict_table(
    id: str,
    caption: str,
    d: Mapping[str, Any] | None,
    base: str,
    *,
    skip: Iterable[str] = (),
    note: str | None = None,
) -> Table | None:
    """Every scalar entry of ``d`` (found at ``base`` in the result) as a key/value table."""
    if not d:
        return None
    rows: list[tuple[str, Any, str | None]] = [
        (label_of(k), v, f"{base}.{k}" if base else k) for k, v in scalar_items(d, skip=skip)
    ]
    for k, v in d.items():  # short numeric lists / matrices as text
        if k not in set(skip) and isinstance(v, list) and len(str(v)) <= 400:
            rows.append((label_of(k), v, None))
    return kv_table(id, caption, rows, note=note) if rows else None


def records_table(
    id: str,
    caption: str,
    records: Sequence[Mapping[str, Any]],
    base: str,
    columns: Sequence[tuple[str, str]],
    *,
    name_key: str = "name",
    extra: Sequence[tuple[str, Any]] = (),
    note: str | None = None,
) -> Table:
    """One row per record: ``columns`` are ``(key, header)``; dotted keys reach into sub-dicts.

    ``extra`` are ``(header, function(record, index) -> Cell)`` for derived columns.
    """
    headers = ["system", *(h for _, h in columns), *(h for h, _ in extra)]
    rows = []
    for i, rec in enumerate(records):
        row = [text(rec.get(name_key, f"#{i}"))]
        for key, _ in columns:
            cur: Any = rec
            found = True
            for part in key.split("."):
                found = found and isinstance(cur, Mapping) and part in cur
                cur = cur.get(part) if isinstance(cur, Mapping) else None
            # a missing entry shows n/a and names no JSON path (there is nothing to re-check)
            row.append(value_cell(cur, f"{base}.{i}.{key}" if found else None))
        row.extend(fn(rec, i) for _, fn in extra)
        rows.append(row)
    return Table(id, caption, headers, rows, note)


def matrix_table(
    id: str, caption: str, M: Sequence[Sequence[Any]], base: str, *, row_label: str = "row"
) -> Table:
    rows = [
        [text(f"{row_label} {i + 1}"), *(num(v, f"{base}.{i}.{j}") for j, v in enumerate(r))]
        for i, r in enumerate(M)
    ]
    headers = ["", *(f"col {j + 1}" for j in range(len(M[0]) if M else 0))]
    return Table(id, caption, headers, rows)


#: Largest k*d for which a gain is printed entry by entry.
MAX_GAIN_ENTRIES = 64


def add_gain(sec: Section, K: Any, id: str, caption: str, base: str, *, elsewhere: str) -> bool:
    """Add the gain ``K`` (JSON path ``base``) to ``sec``: a matrix table when it has at most
    :data:`MAX_GAIN_ENTRIES` entries, else a sentence pointing to ``elsewhere``. Returns
    ``False`` (adding nothing) when ``K`` is ``None``."""
    if isinstance(K, list) and K and np.size(K) <= MAX_GAIN_ENTRIES:
        sec.add(matrix_table(id, caption, K, base))
    elif K is not None:
        sec.para(f"K has {np.size(K)} entries; see {elsewhere}.")
    else:
        return False
    return True


def provenance_section(
    prov: Mapping[str, Any] | None,
    inputs: Mapping[str, Any] | None,
    *,
    reproduce_hint: str | None = None,
    base: str = "provenance",
    inputs_base: str = "inputs",
) -> Section:
    """Versions, inputs (with file hash), date, and the exact command to reproduce."""
    sec = Section("provenance", "Provenance and how to reproduce")
    prov = prov or {}
    inputs = inputs or {}
    rows: list[tuple[str, Any, str | None]] = []
    for k in ("package_version", "python", "date_utc", "git_revision"):
        if k in prov:
            rows.append((label_of(k), prov[k] if prov[k] is not None else "n/a", f"{base}.{k}"))
    for k, v in (prov.get("versions") or {}).items():
        rows.append((f"{k} version", v if v is not None else "n/a", f"{base}.versions.{k}"))
    for k, v in scalar_items(prov, skip=("package_version", "python", "date_utc", "git_revision", "command")):
        rows.append((label_of(k), v, f"{base}.{k}"))
    sec.add(kv_table("versions", "Software and date", rows))
    if inputs:
        in_rows = [(label_of(k), v, f"{inputs_base}.{k}") for k, v in scalar_items(inputs)]
        sec.add(
            Table(
                "inputs",
                "Inputs (sha256 is of the systems file, or of the canonical JSON of a bundled example)",
                ("quantity", "value"),
                [
                    (
                        text(lbl),
                        text("n/a" if v is None else v, code=True) if k_is_code(lbl) else value_cell(v, p),
                    )
                    for lbl, v, p in in_rows
                ],
            )
        )
    cmd = prov.get("command")
    if cmd:
        sec.para("The exact command that produced this result:")
        sec.add(Code(str(cmd)))
    if reproduce_hint:
        sec.para(reproduce_hint)
    if not prov:
        sec.para("The result carries no provenance record (no versions, date or command).")
    return sec


def k_is_code(label: str) -> bool:
    return label in ("sha256", "systems", "gain file")
