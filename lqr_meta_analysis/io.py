"""Reading and writing system sets and gains (JSON, NPZ, MATLAB ``.mat``), and python-control.

Formats (chosen by the file suffix, ``.json`` / ``.npz`` / ``.mat``):

**JSON systems file** (the reference format; bundled examples use it)::

    {"format": "lqr-meta/systems", "version": 1, "name": "my-set",
     "systems": [{"name": "S0", "A": [[0.9, 0.1], [0.0, 0.8]], "B": [[1.0], [0.5]],
                  "Q": [[1, 0], [0, 1]], "R": [[1]], "Psi": [[1, 0], [0, 1]],
                  "Sigma0": [[1, 0], [0, 1]], "weight": 0.5}, ...]}

``format``, ``version`` and ``systems`` are required, ``name`` optional. In each system ``A``
and ``B`` are required; ``name``, ``Q``, ``R``, ``Psi``, ``Sigma0`` (default identity),
``weight`` (default: equal weights; if given, given for every system; normalized to sum 1)
and ``identification`` are optional (``null`` means the default). Matrices are lists of rows
(a 1 x 1 matrix is ``[[x]]``). No other keys are allowed.

``identification`` (written by ``lqr-meta identify``; read by :func:`load_identified`, ignored
by the other readers) records how an identified system's ``A, B`` were estimated::

    {"eps": 0.031, "confidence": 0.99, "samples": 2000, "noise_known": false,
     "noise_cov": [[...]], "gram_min_eig": 812.5,
     "diagnostics": {"flagged": false, "message": "", "whiteness_pvalue": 0.41,
                     "max_autocorrelation": 0.02, "nonlinearity_pvalue": 0.62,
                     "nonlinear_fraction": 0.003,
                     "noise_ratio": null, "noise_pvalue": null}}

``metric`` (``(d + k) x (d + k)``) and ``gamma`` (>= 0), written since 0.2.0, describe the matrix
ellipsoid ``E metric E^T <= gamma I`` of the error ``E = [A_hat - A, B_hat - B]`` (same
confidence; :mod:`lqr_meta_analysis.certify.ellipsoid`).

``eps`` (>= 0), ``confidence`` (in (0, 1)) and ``samples`` (a positive integer) are required:
``||[A_hat - A, B_hat - B]||_2 <= eps`` with probability ``confidence``
(:mod:`lqr_meta_analysis.sysid.least_squares`). The others are optional; numbers in ``diagnostics`` may be
``null`` (not computed). Unknown keys are errors here too. Numbers are written as Python's shortest round-trip
``repr`` (up to 17 significant digits), so a round trip is bit-exact.

**NPZ / MAT systems file** (stacked arrays, systems along the first axis)::

    A (n, d, d)   B (n, d, k)   [Q (n, d, d)  R (n, k, k)  Psi (n, d, d)  Sigma0 (n, d, d)]
    [weights (n,)]  [names (n,) strings]  [format "lqr-meta/systems"]  [version 1]  [name "..."]

Only ``A`` and ``B`` are required. ``save_systems`` writes all of them. In ``.mat`` files,
``names`` is a cell array of strings (a char matrix is accepted too) and trailing singleton
dimensions dropped by MATLAB (an ``n x 1 x 1`` array saved by MATLAB reads back as ``n x 1``)
are restored. NPZ files are read with ``allow_pickle=False``.

**Gain files**: JSON ``{"format": "lqr-meta/gain", "version": 1, "K": [[...]]}`` (optional
keys ``name``, ``metadata``, ``provenance``), ``.npy`` (one 2-D array), ``.npz`` (array ``K``)
or ``.mat`` (variable ``K``).

Errors: a missing file raises :class:`FileNotFoundError`; a malformed file raises
:class:`~lqr_meta_analysis.errors.FileFormatError` naming the path and the field, e.g.
``systems.json: systems[2].B: ragged rows (row 0 has 2 entries, row 1 has 3)``. A well-formed
file whose matrices fail validation (not symmetric, not positive definite, inconsistent
shapes ...) raises the same :class:`~lqr_meta_analysis.errors.ValidationError` subclass as
:class:`~lqr_meta_analysis.systems.LQRSystem`, with the message prefixed by
``"<path>: systems[i]: "``. All of these are :class:`ValueError`. Every write is atomic
(temporary file + rename).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._core.atomic import atomic_path, write_text
from .errors import FileFormatError, NonFiniteError, ShapeError, ValidationError
from .sysid.least_squares import IdentificationRecord, ResidualDiagnostics
from .systems import LQRSystem, SystemSet, as_system_set

__all__ = [
    "SYSTEMS_FORMAT",
    "GAIN_FORMAT",
    "load_systems",
    "save_systems",
    "systems_to_dict",
    "systems_from_dict",
    "identified_from_dict",
    "load_identified",
    "identification_to_dict",
    "read_json_lines",
    "load_gain",
    "save_gain",
    "to_statespace",
    "from_statespace",
]

SYSTEMS_FORMAT = "lqr-meta/systems"
GAIN_FORMAT = "lqr-meta/gain"
VERSION = 1

_MATRICES = ("A", "B", "Q", "R", "Psi", "Sigma0")
_SYSTEM_KEYS = frozenset(("name", *_MATRICES, "weight", "identification"))
_ID_KEYS = frozenset(
    ("eps", "confidence", "samples", "noise_cov", "noise_known", "gram_min_eig", "diagnostics", "metric",
     "gamma", "row_gamma")
)
_DIAG_KEYS = frozenset(ResidualDiagnostics.__dataclass_fields__)
_TOP_KEYS = frozenset(("format", "version", "name", "systems"))
_ARRAY_KEYS = frozenset((*_MATRICES, "weights", "names", "format", "version", "name"))
_GAIN_KEYS = frozenset(("format", "version", "K", "name", "metadata", "provenance"))
_SUFFIXES = (".json", ".npz", ".mat")
_GAIN_SUFFIXES = (".json", ".npy", ".npz", ".mat")

PathLike = str | os.PathLike[str]


# ----------------------------------------------------------------------------- helpers


def _suffix(path: Path, allowed: tuple[str, ...], what: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in allowed:
        raise FileFormatError(
            f"{path}: unknown {what} file type {suffix or '(no suffix)'!r}; "
            f"expected one of {', '.join(allowed)}"
        )
    return suffix


def _require_file(path: Path) -> None:
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    if path.is_dir():
        raise IsADirectoryError(21, "Is a directory", str(path))


def _reject_constant(name: str) -> float:
    raise FileFormatError(f"non-finite number {name} (JSON has no NaN or Infinity)")


def _read_text(path: Path) -> str:
    _require_file(path)
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def _parse_json(text: str, where: str, *, one_line: bool = False) -> Any:
    """Strict ``json.loads`` (no NaN / Infinity); a FileFormatError naming ``where`` otherwise."""
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        at = f"column {exc.colno}" if one_line else f"line {exc.lineno}, column {exc.colno}"
        raise FileFormatError(f"{where}: not valid JSON: {exc.msg} ({at})") from None
    except FileFormatError as exc:
        raise FileFormatError(f"{where}: {exc}") from None
    except RecursionError:
        raise FileFormatError(f"{where}: JSON nested too deeply") from None


def _read_json(path: Path) -> Any:
    return _parse_json(_read_text(path), str(path))


def read_json_lines(
    path: PathLike, *, drop_torn_tail: bool = False
) -> tuple[list[tuple[int, Any]], int | None]:
    """Read a JSON-lines file strictly (one JSON value per ``\\n``-terminated line; blank lines
    are skipped).

    Returns ``(rows, dropped)``: ``rows`` the ``(line number, value)`` of every line, and
    ``dropped`` the number of a torn last line that was left out (None if there was none). A
    torn last line (not valid JSON and without its final newline: what a writer that appends
    leaves when it stops mid-line) is dropped only with ``drop_torn_tail``; otherwise it is an
    error like any other.

    Raises
    ------
    FileNotFoundError
    FileFormatError
        A line that is not valid JSON (or a file that is not UTF-8), naming the file and the
        line: ``"<path>:<line>: not valid JSON: ..."``.
    """
    path = Path(path)
    text = _read_text(path)
    lines = text.split("\n")
    complete = lines[-1] == ""  # the text ends with a newline (or is empty)
    if complete:
        lines.pop()
    rows: list[tuple[int, Any]] = []
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rows.append((lineno, _parse_json(line, f"{path}:{lineno}", one_line=True)))
        except FileFormatError as exc:
            if lineno == len(lines) and not complete:
                if drop_torn_tail:
                    return rows, lineno
                raise FileFormatError(f"{exc}; the line is cut off (no final newline)") from None
            raise
    return rows, None


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _json_matrix(value: Any, where: str) -> NDArray[np.float64]:
    """A JSON list of rows of numbers as a float64 array; FileFormatError naming ``where``."""
    if not isinstance(value, list):
        raise FileFormatError(f"{where}: expected a matrix (list of rows), got {type(value).__name__}")
    if not value:
        raise FileFormatError(f"{where}: empty matrix (no rows)")
    rows = []
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise FileFormatError(
                f"{where}: row {i} is {type(row).__name__}, expected a list of numbers "
                f"(a matrix is a list of rows; write a 1 x 1 matrix as [[x]])"
            )
        rows.append(row)
    n = len(rows[0])
    if n == 0:
        raise FileFormatError(f"{where}: empty matrix (row 0 has no entries)")
    for i, row in enumerate(rows):
        if len(row) != n:
            raise FileFormatError(f"{where}: ragged rows (row 0 has {n} entries, row {i} has {len(row)})")
    out = np.empty((len(rows), n))
    for i, row in enumerate(rows):
        for j, x in enumerate(row):
            if not _is_number(x):
                raise FileFormatError(f"{where}: entry [{i}][{j}] is {type(x).__name__}, expected a number")
            try:
                out[i, j] = float(x)
            except OverflowError:
                raise FileFormatError(f"{where}: entry [{i}][{j}] is too large for a float") from None
            if not math.isfinite(out[i, j]):  # pragma: no cover - json floats are finite here
                raise FileFormatError(f"{where}: entry [{i}][{j}] is not finite")
    return out


def _check_header(
    doc: Any,
    path: Any,
    *,
    allowed: frozenset[str],
    data_key: str,
    fmt: str,
    unknown_what: str,
    version_note: str = "",
) -> None:
    """The checks every JSON document of ours gets: a JSON object with only ``allowed`` keys,
    ``format`` (= ``fmt``), ``version`` (= :data:`VERSION`) and ``data_key`` present."""
    if not isinstance(doc, dict):
        raise FileFormatError(f"{path}: expected a JSON object at the top level, got {type(doc).__name__}")
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise FileFormatError(f"{path}: {unknown_what} {unknown}; allowed: {sorted(allowed)}")
    for key in ("format", "version", data_key):
        if key not in doc:
            raise FileFormatError(f"{path}: missing required key {key!r}")
    if doc["format"] != fmt:
        raise FileFormatError(f"{path}: format: expected {fmt!r}, got {doc['format']!r}")
    version = doc["version"]
    if not (isinstance(version, int) and not isinstance(version, bool) and version == VERSION):
        raise FileFormatError(f"{path}: version: expected {VERSION}, got {version!r}{version_note}")


def _prefixed(exc: ValidationError, prefix: str) -> ValidationError:
    """The same exception type with ``prefix`` (the path and field) before its message."""
    return type(exc)(f"{prefix}{exc}")


def _build_set(
    path: Path,
    entries: list[dict[str, Any]],
    weights: ArrayLike | None,
    name: str | None,
) -> SystemSet:
    systems = []
    for i, fields in enumerate(entries):
        if fields.get("name") is None:  # SystemSet's default name, given here so that errors name it
            fields = {**fields, "name": f"S{i}"}
        try:
            systems.append(LQRSystem(**fields))
        except ValidationError as exc:
            raise _prefixed(exc, f"{path}: systems[{i}]: ") from None
    try:
        return SystemSet(systems, weights, name=name)
    except ValidationError as exc:
        raise _prefixed(exc, f"{path}: ") from None


# ----------------------------------------------------------------------------- JSON


def _json_number(value: Any, where: str, *, nullable: bool = False) -> float:
    if value is None and nullable:
        return math.nan
    if not _is_number(value):
        expected = "a number or null" if nullable else "a number"
        raise FileFormatError(f"{where}: expected {expected}, got {type(value).__name__}")
    try:
        return float(value)
    except OverflowError:
        raise FileFormatError(f"{where}: too large for a float") from None


def _json_bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise FileFormatError(f"{where}: expected true or false, got {type(value).__name__}")
    return value


def _identification_from_json(value: Any, where: str, d: int) -> IdentificationRecord:
    if not isinstance(value, dict):
        raise FileFormatError(f"{where}: expected an object, got {type(value).__name__}")
    unknown = sorted(set(value) - _ID_KEYS)
    if unknown:
        raise FileFormatError(f"{where}: unknown keys {unknown}; allowed: {sorted(_ID_KEYS)}")
    for key in ("eps", "confidence", "samples"):
        if key not in value:
            raise FileFormatError(f"{where}: missing required key {key!r}")
    eps = _json_number(value["eps"], f"{where}.eps")
    if not (eps >= 0 and math.isfinite(eps)):
        raise FileFormatError(f"{where}.eps: must be finite and >= 0, got {eps!r}")
    conf = _json_number(value["confidence"], f"{where}.confidence")
    if not 0 < conf < 1:
        raise FileFormatError(f"{where}.confidence: must be in (0, 1), got {conf!r}")
    samples = value["samples"]
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise FileFormatError(f"{where}.samples: expected a positive integer, got {samples!r}")
    noise_cov = None
    if value.get("noise_cov") is not None:
        noise_cov = _json_matrix(value["noise_cov"], f"{where}.noise_cov")
        if noise_cov.shape != (d, d):
            raise FileFormatError(f"{where}.noise_cov: shape {noise_cov.shape}, expected ({d}, {d})")
    metric = None
    if value.get("metric") is not None:
        metric = _json_matrix(value["metric"], f"{where}.metric")
        if metric.shape[0] != metric.shape[1] or metric.shape[0] <= d:
            raise FileFormatError(f"{where}.metric: shape {metric.shape}, expected (d + k, d + k)")
    gamma = _json_number(value.get("gamma"), f"{where}.gamma", nullable=True)
    if not (math.isnan(gamma) or gamma >= 0):
        raise FileFormatError(f"{where}.gamma: must be >= 0, got {gamma!r}")
    row_gamma = None
    if value.get("row_gamma") is not None:
        row_gamma = _json_matrix([value["row_gamma"]], f"{where}.row_gamma")[0]
        if row_gamma.shape != (d,) or not np.all(row_gamma >= 0):
            raise FileFormatError(f"{where}.row_gamma: expected {d} numbers >= 0, got {value['row_gamma']!r}")
    diagnostics = None
    diag = value.get("diagnostics")
    if diag is not None:
        dw = f"{where}.diagnostics"
        if not isinstance(diag, dict):
            raise FileFormatError(f"{dw}: expected an object, got {type(diag).__name__}")
        unknown = sorted(set(diag) - _DIAG_KEYS)
        missing = sorted(_DIAG_KEYS - set(diag))
        if unknown or missing:
            raise FileFormatError(
                f"{dw}: unknown keys {unknown}, missing keys {missing}; expected {sorted(_DIAG_KEYS)}"
            )
        if not isinstance(diag["message"], str):
            raise FileFormatError(f"{dw}.message: expected a string, got {type(diag['message']).__name__}")
        numbers = {
            key: _json_number(diag[key], f"{dw}.{key}", nullable=True)
            for key in _DIAG_KEYS - {"flagged", "message"}
        }
        diagnostics = ResidualDiagnostics(
            flagged=_json_bool(diag["flagged"], f"{dw}.flagged"), message=diag["message"], **numbers
        )
    return IdentificationRecord(
        eps=eps,
        confidence=conf,
        samples=samples,
        noise_cov=noise_cov,
        noise_known=_json_bool(value.get("noise_known", False), f"{where}.noise_known"),
        gram_min_eig=_json_number(value.get("gram_min_eig"), f"{where}.gram_min_eig", nullable=True),
        diagnostics=diagnostics,
        metric=metric,
        gamma=gamma,
        row_gamma=row_gamma,
    )


def identification_to_dict(record: IdentificationRecord) -> dict[str, Any]:
    """The JSON object of an :class:`~lqr_meta_analysis.sysid.IdentificationRecord` (NaN -> null)."""

    def num(x: float) -> float | None:
        return None if not math.isfinite(x) else float(x)

    out: dict[str, Any] = {
        "eps": float(record.eps),
        "confidence": float(record.confidence),
        "samples": int(record.samples),
        "noise_known": bool(record.noise_known),
        "noise_cov": None if record.noise_cov is None else np.asarray(record.noise_cov).tolist(),
        "gram_min_eig": num(record.gram_min_eig),
        "diagnostics": None,
    }
    if record.metric is not None:  # the matrix ellipsoid (additive keys, written since 0.2.0)
        out["metric"] = np.asarray(record.metric).tolist()
        out["gamma"] = num(record.gamma)
        if record.row_gamma is not None:  # the row bounds (additive key, written since 0.3.0)
            out["row_gamma"] = np.asarray(record.row_gamma).tolist()
    dg = record.diagnostics
    if dg is not None:
        out["diagnostics"] = {
            key: (getattr(dg, key) if key in ("flagged", "message") else num(getattr(dg, key)))
            for key in ResidualDiagnostics.__dataclass_fields__
        }
    return out


def systems_from_dict(doc: Any, *, source: str = "<dict>") -> SystemSet:
    """Parse a decoded JSON systems document (see the module docstring for the format).

    Parameters
    ----------
    doc : object
        The decoded JSON value.
    source : str, optional
        How to name the document in error messages (the path).

    Raises
    ------
    FileFormatError
        Wrong structure, keys, types, format or version.
    ValidationError
        Matrices that fail :class:`LQRSystem` validation (message prefixed by ``source``).
    """
    return identified_from_dict(doc, source=source)[0]


def identified_from_dict(
    doc: Any, *, source: str = "<dict>"
) -> tuple[SystemSet, tuple[IdentificationRecord | None, ...]]:
    """:func:`systems_from_dict` and each system's ``identification`` record (None if absent)."""
    path = source
    _check_header(
        doc,
        path,
        allowed=_TOP_KEYS,
        data_key="systems",
        fmt=SYSTEMS_FORMAT,
        unknown_what="unknown top-level keys",
        version_note=" (this reader knows version 1)",
    )
    name = doc.get("name")
    if name is not None and not isinstance(name, str):
        raise FileFormatError(f"{path}: name: expected a string or null, got {type(name).__name__}")
    items = doc["systems"]
    if not isinstance(items, list):
        raise FileFormatError(f"{path}: systems: expected a list of systems, got {type(items).__name__}")
    if not items:
        raise FileFormatError(f"{path}: systems: empty list; expected at least one system")
    entries: list[dict[str, Any]] = []
    weights: list[float] = []
    records: list[IdentificationRecord | None] = []
    for i, item in enumerate(items):
        where = f"{path}: systems[{i}]"
        if not isinstance(item, dict):
            raise FileFormatError(f"{where}: expected an object, got {type(item).__name__}")
        unknown = sorted(set(item) - _SYSTEM_KEYS)
        if unknown:
            raise FileFormatError(f"{where}: unknown keys {unknown}; allowed: {sorted(_SYSTEM_KEYS)}")
        fields: dict[str, Any] = {}
        for key in ("A", "B"):
            if key not in item:
                raise FileFormatError(f"{where}: missing required key {key!r}")
        for key in _MATRICES:
            if key in item and (item[key] is not None or key in ("A", "B")):
                fields[key] = _json_matrix(item[key], f"{where}.{key}")
        sname = item.get("name")
        if sname is not None and not isinstance(sname, str):
            raise FileFormatError(f"{where}.name: expected a string or null, got {type(sname).__name__}")
        fields["name"] = sname
        if "weight" in item and item["weight"] is not None:
            w = item["weight"]
            if not _is_number(w):
                raise FileFormatError(f"{where}.weight: expected a number, got {type(w).__name__}")
            try:
                wf = float(w)
            except OverflowError:
                raise FileFormatError(f"{where}.weight: too large for a float") from None
            if wf < 0:
                raise FileFormatError(f"{where}.weight: must be >= 0, got {wf!r}")
            weights.append(wf)
        ident = item.get("identification")
        d = fields["A"].shape[0]
        where_id = f"{where}.identification"
        records.append(None if ident is None else _identification_from_json(ident, where_id, d))
        entries.append(fields)
    if weights and len(weights) != len(entries):
        raise FileFormatError(
            f"{path}: systems: weight given for {len(weights)} of {len(entries)} systems; "
            "give it for all or none"
        )
    return _build_set(Path(path), entries, weights or None, name), tuple(records)


def _records(S: SystemSet, identification: Sequence[IdentificationRecord | None] | None):
    if identification is None:
        return [None] * len(S)
    recs = list(identification)
    if len(recs) != len(S):
        raise ShapeError(f"{len(recs)} identification records for {len(S)} systems")
    return recs


def systems_to_dict(
    systems: SystemSet | LQRSystem | Iterable[LQRSystem],
    *,
    identification: Sequence[IdentificationRecord | None] | None = None,
) -> dict[str, Any]:
    """The JSON document (a dict of lists and floats) for a system set; all fields explicit,
    plus each system's ``identification`` record where one is given."""
    S = as_system_set(systems)
    items = []
    for s, w, rec in zip(S, S.weights, _records(S, identification), strict=True):
        item: dict[str, Any] = {"name": s.name, **{key: getattr(s, key).tolist() for key in _MATRICES}}
        item["weight"] = float(w)
        if rec is not None:
            item["identification"] = identification_to_dict(rec)
        items.append(item)
    return {"format": SYSTEMS_FORMAT, "version": VERSION, "name": S.name, "systems": items}


def _format_json(doc: dict[str, Any]) -> str:
    """JSON text with one matrix row per line (numbers via ``repr``: exact round trip)."""

    def matrix(M: list[list[float]], pad: str) -> str:
        rows = ",\n".join(f"{pad}  {json.dumps(row, allow_nan=False)}" for row in M)
        return f"[\n{rows}\n{pad}]"

    lines = ["{"]
    lines.append(f'  "format": {json.dumps(doc["format"])},')
    lines.append(f'  "version": {json.dumps(doc["version"])},')
    lines.append(f'  "name": {json.dumps(doc["name"])},')
    lines.append('  "systems": [')
    blocks = []
    for item in doc["systems"]:
        parts = [f'      "name": {json.dumps(item["name"])}']
        for key in _MATRICES:
            parts.append(f'      "{key}": {matrix(item[key], "      ")}')
        parts.append(f'      "weight": {json.dumps(item["weight"], allow_nan=False)}')
        if "identification" in item:
            fields = []
            for key, value in item["identification"].items():
                if key == "noise_cov" and value is not None:
                    text = matrix(value, "        ")
                else:
                    text = json.dumps(value, allow_nan=False)
                fields.append(f'        "{key}": {text}')
            parts.append('      "identification": {\n' + ",\n".join(fields) + "\n      }")
        blocks.append("    {\n" + ",\n".join(parts) + "\n    }")
    lines.append(",\n".join(blocks))
    lines.append("  ]")
    lines.append("}")
    return "\n".join(lines) + "\n"


def dumps_systems(
    systems: SystemSet | LQRSystem | Iterable[LQRSystem],
    *,
    identification: Sequence[IdentificationRecord | None] | None = None,
) -> str:
    """The JSON text :func:`save_systems` writes for a ``.json`` path."""
    return _format_json(systems_to_dict(systems, identification=identification))


# ----------------------------------------------------------------------------- arrays


def _text_value(value: Any, where: str) -> str:
    arr = np.asarray(value)
    if arr.dtype.kind != "U":
        raise FileFormatError(f"{where}: expected a string, got an array of dtype {arr.dtype}")
    if arr.size == 0:  # MATLAB stores '' as an empty char array
        return ""
    if arr.size != 1:
        raise FileFormatError(f"{where}: expected one string, got {arr.size}")
    return str(arr.reshape(-1)[0])


def _int_value(value: Any, where: str) -> int:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf" or arr.size != 1:
        raise FileFormatError(f"{where}: expected one integer, got {arr.dtype} of shape {arr.shape}")
    v = arr.reshape(-1)[0]
    if not float(v).is_integer():
        raise FileFormatError(f"{where}: expected an integer, got {v!r}")
    return int(v)


def _names_value(value: Any, n: int, where: str) -> list[str]:
    arr = np.asarray(value)
    if arr.dtype.kind == "U":  # NPZ string array, or MATLAB char matrix (rows read as strings)
        names = [str(x) for x in arr.reshape(-1)]
    elif arr.dtype.kind == "O":  # MATLAB cell array of strings
        names = []
        for x in arr.reshape(-1):
            x = np.asarray(x)
            if x.dtype.kind != "U":
                raise FileFormatError(f"{where}: cell entries must be strings, got {x.dtype}")
            names.append(str(x.reshape(-1)[0]) if x.size else "")
    else:
        raise FileFormatError(f"{where}: expected strings, got an array of dtype {arr.dtype}")
    if len(names) != n:
        raise FileFormatError(f"{where}: {len(names)} names for {n} systems")
    return names


def _real_array(value: Any, where: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf":
        raise FileFormatError(f"{where}: expected a real numeric array, got dtype {arr.dtype}")
    return arr


def _stacked(value: Any, where: str, *, matlab: bool) -> NDArray[np.float64]:
    arr = _real_array(value, where)
    if matlab and 1 <= arr.ndim < 3:
        arr = arr.reshape(arr.shape + (1,) * (3 - arr.ndim))  # MATLAB drops trailing singletons
    if arr.ndim != 3:
        raise FileFormatError(f"{where}: expected a 3-D array (n_systems, rows, cols), got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0 or arr.shape[2] == 0:
        raise FileFormatError(f"{where}: empty array of shape {arr.shape}")
    return arr.astype(np.float64)


def _systems_from_arrays(path: Path, data: Mapping[str, Any], *, matlab: bool) -> SystemSet:
    unknown = sorted(set(data) - _ARRAY_KEYS)
    if unknown:
        raise FileFormatError(f"{path}: unknown arrays {unknown}; allowed: {sorted(_ARRAY_KEYS)}")
    for key in ("A", "B"):
        if key not in data:
            raise FileFormatError(f"{path}: missing required array {key!r}")
    if "format" in data and _text_value(data["format"], f"{path}: format") != SYSTEMS_FORMAT:
        raise FileFormatError(
            f"{path}: format: expected {SYSTEMS_FORMAT!r}, got {_text_value(data['format'], '')!r}"
        )
    if "version" in data and _int_value(data["version"], f"{path}: version") != VERSION:
        raise FileFormatError(f"{path}: version: expected {VERSION}, got {_int_value(data['version'], '')}")
    name = _text_value(data["name"], f"{path}: name") if "name" in data else None
    mats = {key: _stacked(data[key], f"{path}: {key}", matlab=matlab) for key in _MATRICES if key in data}
    n = mats["A"].shape[0]
    for key, M in mats.items():
        if M.shape[0] != n:
            raise FileFormatError(f"{path}: {key}: {M.shape[0]} systems along axis 0 but A has {n}")
    names: list[str | None] = [None] * n
    if "names" in data:
        names = list(_names_value(data["names"], n, f"{path}: names"))
    weights = None
    if "weights" in data:
        w = np.asarray(data["weights"])
        if w.dtype.kind not in "iuf":
            raise FileFormatError(f"{path}: weights: expected numbers, got dtype {w.dtype}")
        w = w.astype(np.float64).reshape(-1)
        if w.size != n:
            raise FileFormatError(f"{path}: weights: {w.size} weights for {n} systems")
        weights = w
    entries = [{**{key: M[i] for key, M in mats.items()}, "name": names[i]} for i in range(n)]
    return _build_set(path, entries, weights, name)


def _arrays_of(S: SystemSet) -> dict[str, Any]:
    out: dict[str, Any] = {key: np.stack([getattr(s, key) for s in S]) for key in _MATRICES}
    out["weights"] = np.asarray(S.weights, dtype=np.float64)
    out["names"] = np.array([s.label for s in S], dtype=np.str_)
    out["format"] = np.array(SYSTEMS_FORMAT)
    out["version"] = np.array(VERSION)
    if S.name is not None:
        out["name"] = np.array(S.name)
    return out


def _load_npz(path: Path) -> dict[str, Any]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):  # pragma: no cover - .npz suffix but .npy content
                raise FileFormatError(f"{path}: not an NPZ archive")
            return {key: z[key] for key in z.files}
    except FileFormatError:
        raise
    except (ValueError, OSError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise FileFormatError(f"{path}: not a readable NPZ archive ({type(exc).__name__}: {exc})") from None


def _load_mat(path: Path) -> dict[str, Any]:
    import scipy.io

    try:
        data = scipy.io.loadmat(path, squeeze_me=False, chars_as_strings=True)
    except Exception as exc:  # noqa: BLE001 - scipy raises many types for a corrupt file
        raise FileFormatError(
            f"{path}: not a readable MATLAB .mat file ({type(exc).__name__}: {exc})"
        ) from None
    return {key: value for key, value in data.items() if not key.startswith("__")}


# ----------------------------------------------------------------------------- public


def load_systems(path: PathLike) -> SystemSet:
    """Read a system set from ``path`` (``.json``, ``.npz`` or ``.mat``; see the module docstring).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    FileFormatError
        Malformed file (message names the path and the field).
    ValidationError
        Matrices that fail :class:`LQRSystem` validation (message prefixed by the path).

    Examples
    --------
    >>> import tempfile, os
    >>> S = SystemSet([LQRSystem([[0.5]], [[1.0]], name="a")])
    >>> p = os.path.join(tempfile.mkdtemp(), "s.json"); save_systems(S, p)
    >>> load_systems(p)["a"].A.tolist()
    [[0.5]]
    """
    path = Path(path)
    _require_file(path)
    suffix = _suffix(path, _SUFFIXES, "systems")
    if suffix == ".json":
        return systems_from_dict(_read_json(path), source=str(path))
    if suffix == ".npz":
        return _systems_from_arrays(path, _load_npz(path), matlab=False)
    return _systems_from_arrays(path, _load_mat(path), matlab=True)


def load_identified(path: PathLike) -> tuple[SystemSet, tuple[IdentificationRecord | None, ...]]:
    """:func:`load_systems` and each system's ``identification`` record (JSON files only; the
    records of an NPZ / MAT file are all None)."""
    path = Path(path)
    _require_file(path)
    if _suffix(path, _SUFFIXES, "systems") == ".json":
        return identified_from_dict(_read_json(path), source=str(path))
    S = load_systems(path)
    return S, (None,) * len(S)


def save_systems(
    systems: SystemSet | LQRSystem | Iterable[LQRSystem],
    path: PathLike,
    *,
    identification: Sequence[IdentificationRecord | None] | None = None,
) -> None:
    """Write a system set to ``path`` atomically; the format is chosen by the suffix.

    ``identification`` records (one per system, or None) are stored in JSON files only.
    """
    path = Path(path)
    suffix = _suffix(path, _SUFFIXES, "systems")
    S = as_system_set(systems)
    recs = _records(S, identification)
    if suffix == ".json":
        write_text(path, dumps_systems(S, identification=recs))
        return
    if any(r is not None for r in recs):
        raise FileFormatError(f"{path}: identification records are stored in JSON systems files only")
    arrays = _arrays_of(S)
    with atomic_path(path) as tmp:
        if suffix == ".npz":
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
        else:
            import scipy.io

            arrays["names"] = np.array([s.label for s in S], dtype=object)
            arrays["version"] = np.array([[VERSION]], dtype=np.float64)
            scipy.io.savemat(tmp, arrays, do_compression=True, oned_as="row")


def load_gain(path: PathLike, k: int | None = None, d: int | None = None) -> NDArray[np.float64]:
    """Read a gain ``K`` (shape ``(k, d)``, ``u = -K x``) from JSON, ``.npy``, ``.npz`` or ``.mat``.

    Parameters
    ----------
    path : path-like
    k, d : int, optional
        Expected shape; a mismatch raises :class:`ShapeError` naming the path.

    Raises
    ------
    FileNotFoundError, FileFormatError, ShapeError, NonFiniteError
    """
    path = Path(path)
    _require_file(path)
    suffix = _suffix(path, _GAIN_SUFFIXES, "gain")
    if suffix == ".json":
        doc = _read_json(path)
        _check_header(
            doc, path, allowed=_GAIN_KEYS, data_key="K", fmt=GAIN_FORMAT, unknown_what="unknown keys"
        )
        K = _json_matrix(doc["K"], f"{path}: K")
    elif suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise FileFormatError(f"{path}: not a readable .npy file ({type(exc).__name__}: {exc})") from None
        if not isinstance(arr, np.ndarray):  # pragma: no cover
            raise FileFormatError(f"{path}: expected one array")
        K = _gain_array(arr, f"{path}: K")
    else:
        data = _load_npz(path) if suffix == ".npz" else _load_mat(path)
        if "K" not in data:
            raise FileFormatError(f"{path}: missing array 'K' (found {sorted(data)})")
        K = _gain_array(data["K"], f"{path}: K")
    if not np.all(np.isfinite(K)):
        raise NonFiniteError(f"{path}: K (shape {K.shape}) contains NaN or Inf")
    if k is not None and d is not None and K.shape != (k, d):
        raise ShapeError(f"{path}: gain K has shape {K.shape}, expected (k, d) = ({k}, {d})")
    return K


def _gain_array(value: Any, where: str) -> NDArray[np.float64]:
    arr = _real_array(value, where)
    if arr.ndim != 2 or arr.size == 0:
        raise FileFormatError(f"{where}: expected a non-empty 2-D array (k, d), got shape {arr.shape}")
    return arr.astype(np.float64)


def save_gain(K: ArrayLike, path: PathLike, *, name: str | None = None) -> None:
    """Write a gain atomically: ``.json`` (lqr-meta/gain), ``.npy``, ``.npz`` or ``.mat``."""
    path = Path(path)
    suffix = _suffix(path, _GAIN_SUFFIXES, "gain")
    M = np.asarray(K, dtype=np.float64)
    if M.ndim != 2 or not np.all(np.isfinite(M)):
        raise ShapeError(f"gain K must be a finite 2-D array, got shape {M.shape}")
    if suffix == ".json":
        doc: dict[str, Any] = {"format": GAIN_FORMAT, "version": VERSION}
        if name is not None:
            doc["name"] = name
        rows = ",\n".join(f"    {json.dumps(row)}" for row in M.tolist())
        head = ",\n".join(f"  {json.dumps(key)}: {json.dumps(value)}" for key, value in doc.items())
        write_text(path, f'{{\n{head},\n  "K": [\n{rows}\n  ]\n}}\n')
        return
    with atomic_path(path) as tmp:
        if suffix == ".npy":
            with open(tmp, "wb") as fh:
                np.save(fh, M)
        elif suffix == ".npz":
            with open(tmp, "wb") as fh:
                np.savez(fh, K=M)
        else:
            import scipy.io

            scipy.io.savemat(tmp, {"K": M})


def to_statespace(system: LQRSystem, dt: float = 1.0) -> Any:
    """A python-control discrete-time ``StateSpace(A, B, I, 0, dt)`` (full state output).

    ``Q, R, Psi, Sigma0`` are not part of a ``StateSpace``; keep them with the system or pass
    them back to :func:`from_statespace`.
    """
    import control

    if dt is True:
        pass
    elif not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive sampling time (discrete time), got {dt!r}")
    d, k = system.d, system.k
    return control.ss(system.A, system.B, np.eye(d), np.zeros((d, k)), dt)


def from_statespace(
    ss: Any,
    *,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    Psi: ArrayLike | None = None,
    Sigma0: ArrayLike | None = None,
    name: str | None = None,
) -> LQRSystem:
    """An :class:`LQRSystem` from the ``(A, B)`` of a discrete-time python-control ``StateSpace``.

    ``C`` and ``D`` are ignored (the policy is state feedback). Continuous-time systems
    (``dt == 0``) and systems with unspecified timebase (``dt is None``) are rejected:
    discretize first (``control.sample_system``).

    Raises
    ------
    ValueError
        For a continuous-time (or unspecified-timebase) system; a non-StateSpace object.
    """
    import control

    if not isinstance(ss, control.StateSpace):
        raise ValueError(f"expected a control.StateSpace, got {type(ss).__name__}")
    if not ss.isdtime(strict=True):
        raise ValueError(
            f"StateSpace has dt = {ss.dt!r}: a continuous-time (or unspecified timebase) system; "
            "this package needs discrete time x_(t+1) = A x_t + B u_t (use control.sample_system first)"
        )
    return LQRSystem(np.asarray(ss.A), np.asarray(ss.B), Q, R, Psi, Sigma0, name=name)
