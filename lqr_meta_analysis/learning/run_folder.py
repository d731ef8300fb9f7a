"""The folder of a training run: configuration, history, checkpoints, final gain, summary and progress.

Files (all written atomically):

``config.toml``, ``config.json``
    the :class:`~lqr_meta_analysis.learning.config.TrainConfig` used
``history.jsonl``
    one JSON object per iteration (``learner.HISTORY_FIELDS``)
``checkpoint.json``
    ``{"format": "lqr-meta/checkpoint", "version": 1, "iteration", "K", "config"}``, every
    ``checkpoint_every`` iterations and at the end
``final_gain.json``
    ``lqr-meta/gain``
``summary.json``
    ``lqr-meta/train-summary`` (``learner.run_summary``)
``steps.json``
    ``{"format": "lqr-meta/steps", "version": 1, "choice": ...}``: what ``steps = "auto"`` chose
    and why (:meth:`~lqr_meta_analysis.learning.steps.StepChoice.to_dict`); absent otherwise

A :class:`RunFolder` without a path keeps the history in memory and only shows progress.

Reading: :meth:`RunFolder.load` is the one reader of a run folder (used by ``train(resume=True)``,
``lqr-meta train --resume``, ``lqr-meta report RUN_DIR`` and
:func:`lqr_meta_analysis.report.render_run`). It reads every file above that exists with the
strict JSON reader of :mod:`lqr_meta_analysis.io` (no NaN, UTF-8, the ``format`` and ``version``
of each document checked) into one :class:`RunContents` value, and reports a malformed file or
history line as one :class:`~lqr_meta_analysis.errors.FileFormatError` naming the file (and the
line). Folders written by version 0.1 read the same.

A torn last line of ``history.jsonl`` (not valid JSON and without its final newline) is an error
too, except for resuming (``torn_tail="drop"``): this writer replaces ``history.jsonl``
atomically, so it never leaves a torn line itself, but a copy or sync cut short, or a writer that
appends, does. The line can only be the newest row, and resuming rewrites the history at its
next checkpoint, so it is dropped with a :class:`RuntimeWarning` naming the file and line, and
only if the rows before it still hold every iteration before the checkpoint (otherwise the
error). Any other unreadable line stops the resume with the error.
"""

from __future__ import annotations

import json
import math
import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._core import atomic as _atomic
from .._core.validation import as_gain
from .._core.values import to_jsonable
from ..errors import FileFormatError, ValidationError
from .config import TrainConfig

__all__ = ["CHECKPOINT_FORMAT", "SUMMARY_FORMAT", "TORN_TAIL", "Checkpoint", "RunContents", "RunFolder"]

CHECKPOINT_FORMAT = "lqr-meta/checkpoint"
SUMMARY_FORMAT = "lqr-meta/train-summary"
STEPS_FORMAT = "lqr-meta/steps"
#: What :meth:`RunFolder.load` does with a torn last line of ``history.jsonl``.
TORN_TAIL = ("error", "drop")


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """``checkpoint.json``: the iterate ``K`` after ``iteration`` steps and the configuration.

    Attributes
    ----------
    iteration : int
    K : ndarray, shape (k, d)
    config : dict
        The :class:`TrainConfig` fields as written (a folder of an older version may lack the
        fields added since; they had their defaults then).
    ledger : dict or None
        ``iterate_check = "data"``: the data ledger at ``iteration``
        (:meth:`~lqr_meta_analysis.learning.iterate_check.DataLedger.to_dict`).
    """

    iteration: int
    K: NDArray[np.float64]
    config: dict[str, Any]
    ledger: dict[str, Any] | None = None


@dataclass(frozen=True, eq=False)
class RunContents:
    """The files of a run folder (:meth:`RunFolder.load`); None for a file that is absent.

    Attributes
    ----------
    path : Path or None
        The folder; None for contents made in memory (the notebook view of a ``TrainResult``).
    config : dict or None
        ``config.json`` (the :class:`TrainConfig` fields).
    history : tuple of dict or None
        The rows of ``history.jsonl`` (keys ``trainer.HISTORY_FIELDS``; ``null`` for non-finite
        numbers), in file order.
    checkpoint : Checkpoint or None
    final_gain : ndarray or None
        ``final_gain.json`` (``lqr-meta/gain``).
    summary : dict or None
        ``summary.json`` (``lqr-meta/train-summary``).
    steps : dict or None
        The ``choice`` of ``steps.json`` (``lqr-meta/steps``): what ``steps = "auto"`` chose.
    dropped_line : int or None
        The torn last line of ``history.jsonl`` left out (``torn_tail="drop"``), if any.
    """

    path: Path | None
    config: dict[str, Any] | None
    history: tuple[dict[str, Any], ...] | None
    checkpoint: Checkpoint | None
    final_gain: NDArray[np.float64] | None
    summary: dict[str, Any] | None
    dropped_line: int | None = None
    steps: dict[str, Any] | None = None

    def train_config(self) -> TrainConfig | None:
        """The :class:`TrainConfig` to resume with: ``config.toml`` when it exists (the copy a
        person may edit; read now, with :meth:`TrainConfig.from_toml`), else ``config.json``;
        None without either."""
        if self.path is not None and (self.path / "config.toml").is_file():
            return TrainConfig.from_toml(self.path / "config.toml")
        if self.config is None:
            return None
        where = "config" if self.path is None else str(self.path / "config.json")
        return TrainConfig.from_dict(self.config, source=where)


def _json_object(doc: Any, where: Path | str, what: str) -> dict[str, Any]:
    if not isinstance(doc, dict):
        raise FileFormatError(f"{where}: expected a JSON object ({what}), got {type(doc).__name__}")
    return doc


def _check_format(doc: dict[str, Any], path: Path, fmt: str) -> None:
    if doc.get("format") != fmt:
        raise FileFormatError(f"{path}: not a {fmt} file (format {doc.get('format')!r})")
    version = doc.get("version")
    if not (isinstance(version, int) and not isinstance(version, bool) and version == 1):
        raise FileFormatError(f"{path}: {fmt} version {version!r} is not supported (expected 1)")


def _read_checkpoint(path: Path) -> Checkpoint:
    from ..io import _json_matrix, _read_json

    doc = _json_object(_read_json(path), path, CHECKPOINT_FORMAT)
    _check_format(doc, path, CHECKPOINT_FORMAT)
    it = doc.get("iteration")
    if isinstance(it, bool) or not isinstance(it, int) or it < 0:
        raise FileFormatError(f"{path}: iteration: expected an integer >= 0, got {it!r}")
    if "K" not in doc:
        raise FileFormatError(f"{path}: missing required key 'K'")
    K = _json_matrix(doc["K"], f"{path}: K")
    config = _json_object(doc.get("config", {}), f"{path}: config", "the TrainConfig fields")
    ledger = doc.get("ledger")
    if ledger is not None:
        ledger = _json_object(ledger, f"{path}: ledger", "a data ledger")
    return Checkpoint(iteration=it, K=K, config=config, ledger=ledger)


def _read_history(path: Path, torn_tail: str) -> tuple[tuple[dict[str, Any], ...], int | None]:
    from ..io import read_json_lines

    lines, dropped = read_json_lines(path, drop_torn_tail=torn_tail == "drop")
    rows = []
    for lineno, row in lines:
        where = f"{path}:{lineno}"
        if not isinstance(row, dict):
            raise FileFormatError(f"{where}: expected a JSON object per line, got {type(row).__name__}")
        it = row.get("iteration")
        if isinstance(it, bool) or not isinstance(it, int):
            raise FileFormatError(f"{where}: iteration: expected an integer, got {it!r}")
        rows.append(row)
    return tuple(rows), dropped


class RunFolder:
    """Owns the files and the progress bar of one training run.

    Parameters
    ----------
    path : path or None
        The run folder (created); None: nothing is written.
    config : TrainConfig
    progress : bool or None
        Show a tqdm bar (rate, ETA); None: when stderr is a terminal.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     folder = RunFolder(tmp, TrainConfig(iterations=3), progress=False)
    ...     folder.write_config()
    ...     folder.write_checkpoint(np.zeros((1, 1)), 0)
    ...     folder.read_checkpoint(1, 1)
    (array([[0.]]), 0)
    """

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, torn_tail: str = "error") -> RunContents:
        """Read the run folder ``path`` into one :class:`RunContents` (module docstring).

        Parameters
        ----------
        path : path
        torn_tail : {"error", "drop"}
            A torn last line of ``history.jsonl``: a FileFormatError (default), or left out
            (``RunContents.dropped_line`` says which; the caller warns).

        Raises
        ------
        FileNotFoundError
            ``path`` is not a directory.
        FileFormatError
            A file of the folder is not valid JSON, not an object of its format or version, or
            a history line is not a JSON object with an integer ``iteration`` (the message
            names the file, and the line).
        ValidationError
            ``final_gain.json`` holds a non-finite gain.
        """
        from ..io import _read_json, load_gain

        if torn_tail not in TORN_TAIL:
            raise ValueError(f"torn_tail must be one of {list(TORN_TAIL)}, got {torn_tail!r}")
        d = Path(path)
        if not d.is_dir():
            raise FileNotFoundError(2, "not a run directory", str(d))
        files = {name: d / name for name in ("config.json", "history.jsonl", "checkpoint.json",
                                              "final_gain.json", "summary.json", "steps.json")}
        present = {name: p for name, p in files.items() if p.is_file()}
        config = summary = None
        if "config.json" in present:
            config = _json_object(_read_json(present["config.json"]), present["config.json"],
                                  "the TrainConfig fields")
        if "summary.json" in present:
            summary = _json_object(_read_json(present["summary.json"]), present["summary.json"],
                                   SUMMARY_FORMAT)
            _check_format(summary, present["summary.json"], SUMMARY_FORMAT)
        steps = None
        if "steps.json" in present:
            doc = _json_object(_read_json(present["steps.json"]), present["steps.json"], STEPS_FORMAT)
            _check_format(doc, present["steps.json"], STEPS_FORMAT)
            steps = _json_object(doc.get("choice"), present["steps.json"], "a step choice")
        history, dropped = None, None
        if "history.jsonl" in present:
            history, dropped = _read_history(present["history.jsonl"], torn_tail)
        checkpoint = _read_checkpoint(present["checkpoint.json"]) if "checkpoint.json" in present else None
        final_gain = load_gain(present["final_gain.json"]) if "final_gain.json" in present else None
        return RunContents(path=d, config=config, history=history, checkpoint=checkpoint,
                           final_gain=final_gain, summary=summary, dropped_line=dropped, steps=steps)

    def __init__(self, path: str | Path | None, config: TrainConfig, *, progress: bool | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.config = config
        self.history: list[dict[str, Any]] = []
        self.start = 0  # the iteration the run starts (or resumes) at
        self._show = sys.stderr.isatty() if progress is None else bool(progress)
        self._bar: Any = None

    # ------------------------------------------------------------------ files
    def write_config(self) -> None:
        """``config.toml`` and ``config.json``."""
        if self.path is not None:
            _atomic.write_text(self.path / "config.toml", self.config.to_toml())
            _atomic.write_json(self.path / "config.json", self.config.to_dict())

    def write_steps(self, choice: dict[str, Any]) -> None:
        """``steps.json``: the step choice of ``steps = "auto"`` (JSON-able)."""
        if self.path is not None:
            _atomic.write_json(self.path / "steps.json",
                               {"format": STEPS_FORMAT, "version": 1, "choice": to_jsonable(choice)})

    def read_steps(self) -> dict[str, Any]:
        """The choice of ``steps.json`` (``{}`` without the file or a folder)."""
        if self.path is None:
            return {}
        return dict(RunFolder.load(self.path, torn_tail="drop").steps or {})

    def read_checkpoint(self, k: int, d: int) -> tuple[NDArray[np.float64], int]:
        """``(K, iteration)`` of ``checkpoint.json``; loads the history rows before that iteration.

        The folder is read by :meth:`load` with ``torn_tail="drop"`` (module docstring: a torn
        last history line is dropped with a :class:`RuntimeWarning` when the rows before the
        checkpoint are all there).

        Raises
        ------
        FileNotFoundError
            No checkpoint.
        FileFormatError
            A file of the folder is malformed (not a checkpoint file, a history line that is
            not valid JSON, ...), or a torn history line hides rows before the checkpoint.
        ValidationError
            The configuration differs from the checkpoint's (other than ``iterations``,
            ``checkpoint_every``, and ``scheduler`` between two values that are not absent: they
            give the same numbers), or ``K`` is not ``(k, d)``.
        """
        if self.path is None:
            raise ValidationError("resume=True needs out_dir")
        ck_path = self.path / "checkpoint.json"
        run = RunFolder.load(self.path, torn_tail="drop")
        saved = run.checkpoint
        if saved is None:
            raise FileNotFoundError(2, "No such file or directory", str(ck_path))
        mine = self.config.to_dict()
        # a field missing from an older checkpoint had its default value then
        theirs = TrainConfig().to_dict() | dict(saved.config)
        skip = ["iterations", "checkpoint_every"]
        if mine.get("scheduler") is not None and theirs.get("scheduler") is not None:
            skip.append("scheduler")  # every scheduler but none gives the same numbers
        diff = sorted(key for key in mine if key not in skip and theirs.get(key) != mine[key])
        if diff:
            raise ValidationError(
                f"{ck_path}: cannot resume, the configuration differs from the checkpoint in {diff} "
                "(only iterations and checkpoint_every may change)"
            )
        start = saved.iteration
        K = as_gain(saved.K, k, d, system=str(ck_path))
        if run.history is not None:
            rows = [dict(r) for r in run.history if r["iteration"] < start]
            if run.dropped_line is not None:
                hist_path = self.path / "history.jsonl"
                if [r["iteration"] for r in rows] != list(range(start)):
                    raise FileFormatError(
                        f"{hist_path}:{run.dropped_line}: the last line is cut off (not valid JSON, no "
                        f"final newline), and the rows before it do not hold every iteration before "
                        f"the checkpoint ({start}); cannot resume"
                    )
                warnings.warn(
                    f"{hist_path}:{run.dropped_line}: dropped the torn last line (not valid JSON, no "
                    f"final newline); every row before the checkpoint (iteration {start}) is there, "
                    "and the history is rewritten at the next checkpoint",
                    RuntimeWarning,
                    stacklevel=2,
                )
            self.history = rows
        self.start = start
        return K, start

    def write_checkpoint(self, K: NDArray[np.float64], iteration: int, *, ledger: Any = None) -> None:
        """``history.jsonl`` (the rows so far) and ``checkpoint.json`` at ``iteration`` (with the
        data ledger, a :class:`~lqr_meta_analysis.learning.iterate_check.DataLedger`, if given)."""
        if self.path is None:
            return
        lines = "".join(json.dumps(to_jsonable(row), allow_nan=False) + "\n" for row in self.history)
        _atomic.write_text(self.path / "history.jsonl", lines)
        doc = {
            "format": CHECKPOINT_FORMAT,
            "version": 1,
            "iteration": iteration,
            "K": K.tolist(),
            "config": self.config.to_dict(),
        }
        if ledger is not None:
            doc["ledger"] = ledger.to_dict()
        _atomic.write_json(self.path / "checkpoint.json", doc)

    def read_ledger(self) -> Any:
        """The data ledger of ``checkpoint.json``
        (:class:`~lqr_meta_analysis.learning.iterate_check.DataLedger`).

        Raises
        ------
        FileFormatError
            The checkpoint holds no ledger (a run without ``iterate_check = "data"``), or a
            malformed one.
        """
        from .iterate_check import DataLedger

        assert self.path is not None, "resume needs a folder"
        path = self.path / "checkpoint.json"
        saved = _read_checkpoint(path)
        if saved.ledger is None:
            raise FileFormatError(f"{path}: no data ledger to resume iterate_check = 'data' with")
        try:
            return DataLedger.from_dict(saved.ledger)
        except FileFormatError as exc:
            raise FileFormatError(f"{path}: {exc}") from None

    def write_final(
        self, K: NDArray[np.float64], iteration: int, summary: dict[str, Any], *, ledger: Any = None
    ) -> None:
        """Checkpoint and history, ``final_gain.json`` and ``summary.json``."""
        if self.path is None:
            return
        from ..io import save_gain

        self.write_checkpoint(K, iteration, ledger=ledger)
        save_gain(K, self.path / "final_gain.json", name=f"{self.config.method} after {iteration} iterations")
        _atomic.write_json(self.path / "summary.json", to_jsonable(summary))

    # ------------------------------------------------------------------ progress
    def __enter__(self) -> RunFolder:
        from tqdm import tqdm

        self._bar = tqdm(
            total=self.config.iterations,
            initial=min(self.start, self.config.iterations),
            disable=not self._show,
            desc=f"lqr-meta train ({self.config.method})",
            unit="it",
            dynamic_ncols=True,
        )
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def append(self, row: dict[str, Any]) -> None:
        """Add one history row."""
        self.history.append(row)

    def advance(self, K: NDArray[np.float64], iteration: int, *, ledger: Any = None) -> None:
        """An iteration was completed (``iteration`` steps so far): progress, and a checkpoint when due."""
        if self._bar is not None:
            self._bar.update(1)
            row = self.history[-1] if self.history else {}
            ratio = row.get("cost_ratio")
            post = {"grad": f"{row.get('grad_norm', float('nan')):.3g}"}
            if isinstance(ratio, float) and math.isfinite(ratio):
                post = {"ratio": f"{ratio:.4g}"} | post
            self._bar.set_postfix(post, refresh=False)
        if iteration % self.config.checkpoint_every == 0:
            self.write_checkpoint(K, iteration, ledger=ledger)
