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

A :class:`RunFolder` without a path keeps the history in memory and only shows progress.
"""

from __future__ import annotations

import json
import math
import sys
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

__all__ = ["CHECKPOINT_FORMAT", "SUMMARY_FORMAT", "RunFolder"]

CHECKPOINT_FORMAT = "lqr-meta/checkpoint"
SUMMARY_FORMAT = "lqr-meta/train-summary"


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

    def read_checkpoint(self, k: int, d: int) -> tuple[NDArray[np.float64], int]:
        """``(K, iteration)`` of ``checkpoint.json``; loads the history rows before that iteration.

        Raises
        ------
        FileNotFoundError
            No checkpoint.
        FileFormatError
            Not a checkpoint file.
        ValidationError
            The configuration differs from the checkpoint's (other than ``iterations`` and
            ``checkpoint_every``), or ``K`` is not ``(k, d)``.
        """
        if self.path is None:
            raise ValidationError("resume=True needs out_dir")
        ck_path = self.path / "checkpoint.json"
        try:
            saved = json.loads(ck_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise FileFormatError(f"{ck_path}: not valid JSON ({exc.msg})") from None
        if not isinstance(saved, dict) or saved.get("format") != CHECKPOINT_FORMAT:
            raise FileFormatError(f"{ck_path}: not a {CHECKPOINT_FORMAT} file")
        mine = self.config.to_dict()
        # a field missing from an older checkpoint had its default value then
        theirs = TrainConfig().to_dict() | dict(saved.get("config", {}))
        skip = ("iterations", "checkpoint_every")
        diff = sorted(key for key in mine if key not in skip and theirs.get(key) != mine[key])
        if diff:
            raise ValidationError(
                f"{ck_path}: cannot resume, the configuration differs from the checkpoint in {diff} "
                "(only iterations and checkpoint_every may change)"
            )
        start = int(saved["iteration"])
        K = as_gain(saved["K"], k, d, system=str(ck_path))
        hist_path = self.path / "history.jsonl"
        if hist_path.exists():
            rows = [json.loads(line) for line in hist_path.read_text(encoding="utf-8").splitlines() if line]
            self.history = [r for r in rows if r["iteration"] < start]
        self.start = start
        return K, start

    def write_checkpoint(self, K: NDArray[np.float64], iteration: int) -> None:
        """``history.jsonl`` (the rows so far) and ``checkpoint.json`` at ``iteration``."""
        if self.path is None:
            return
        lines = "".join(json.dumps(to_jsonable(row), allow_nan=False) + "\n" for row in self.history)
        _atomic.write_text(self.path / "history.jsonl", lines)
        _atomic.write_json(
            self.path / "checkpoint.json",
            {
                "format": CHECKPOINT_FORMAT,
                "version": 1,
                "iteration": iteration,
                "K": K.tolist(),
                "config": self.config.to_dict(),
            },
        )

    def write_final(self, K: NDArray[np.float64], iteration: int, summary: dict[str, Any]) -> None:
        """Checkpoint and history, ``final_gain.json`` and ``summary.json``."""
        if self.path is None:
            return
        from ..io import save_gain

        self.write_checkpoint(K, iteration)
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

    def advance(self, K: NDArray[np.float64], iteration: int) -> None:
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
            self.write_checkpoint(K, iteration)
