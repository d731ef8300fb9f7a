"""Sweeps: a grid of configurations x seeds, run on a process pool or a Dask cluster.

A *task* is one ``(config, seed index)`` pair. The task function is called as
``fn(config, rng)`` with ``rng`` a :class:`numpy.random.Generator` built from
``SeedSequence(root_seed, spawn_key=(seed_index,))`` -- exactly the ``seed_index``-th child of
``SeedSequence(root_seed).spawn(seeds)`` -- so a task's random stream depends only on the root
seed and its seed index, never on the executor, the number of workers or the completion order.
By default every configuration sees the same streams for the same seed index (common random
numbers, which makes differences between configurations less noisy); ``seed_scheme="per_task"``
gives every task its own stream (``spawn_key=(seed_index, h)`` with ``h`` a 32-bit hash of the
config's canonical JSON).

Results stream to ``results.jsonl`` (one JSON line per finished task, appended, flushed and
fsynced by the parent process), so a crash loses only the tasks in flight. A rerun with the same
file skips every task whose id is already there; the task id is a SHA-256 of the canonical JSON of
(function name, config, seed index, root seed, seed scheme). A partial last line (a crash while
writing) is cut off before appending. ``manifest.json`` beside the results records the grid, the
root seed and the package versions.

Dask is optional (extra ``dask``): pass ``scheduler="tcp://host:8786"`` (or a
``distributed.Client``) to run there; otherwise a :class:`concurrent.futures.ProcessPoolExecutor`
is used (``executor="serial"`` runs in-process, for debugging and tiny grids); its worker
processes limit BLAS/LAPACK to one thread each.

This module does no mathematics; it is the layer that experiments and the CLI use to run many
independent calls of the package.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import platform
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._core.atomic import write_json
from ._core.values import to_jsonable
from .tasks.parallel import one_blas_thread as _one_blas_thread

__all__ = [
    "SweepTask",
    "SweepError",
    "SweepResult",
    "grid",
    "make_tasks",
    "task_id",
    "read_results",
    "compact_results",
    "run_sweep",
    "to_jsonable",
]

RESULTS_NAME = "results.jsonl"
MANIFEST_NAME = "manifest.json"
SEED_SCHEMES = ("common", "per_task")
EXECUTORS = ("process", "serial")

TaskFunction = Callable[[dict[str, Any], np.random.Generator], Any]


class SweepError(RuntimeError):
    """A task raised (with ``on_error="raise"``); finished tasks are already on disk."""

    def __init__(self, message: str, *, task: SweepTask, remote_traceback: str) -> None:
        super().__init__(message)
        self.task = task
        self.remote_traceback = remote_traceback


# --------------------------------------------------------------------------------------------
# JSON helpers


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


# --------------------------------------------------------------------------------------------
# Tasks


@dataclass(frozen=True)
class SweepTask:
    """One ``(config, seed index)`` pair of a sweep.

    Attributes
    ----------
    index : int
        Position in the sweep (configs outer, seeds inner).
    config : dict
        JSON-able configuration passed to the task function.
    seed_index : int
    root_seed : int
    spawn_key : tuple of int
        ``SeedSequence(root_seed, spawn_key=spawn_key)`` is the task's seed.
    task_id : str
        Stable hex id (SHA-256 prefix) used to skip finished tasks on a rerun.
    """

    index: int
    config: dict[str, Any]
    seed_index: int
    root_seed: int
    spawn_key: tuple[int, ...]
    task_id: str

    def seed_sequence(self) -> np.random.SeedSequence:
        return np.random.SeedSequence(self.root_seed, spawn_key=self.spawn_key)

    def rng(self) -> np.random.Generator:
        return np.random.default_rng(self.seed_sequence())


def grid(**axes: Iterable[Any]) -> list[dict[str, Any]]:
    """Cartesian product of keyword axes, last axis fastest.

    >>> grid(D=[10, 100], r=[0.05])
    [{'D': 10, 'r': 0.05}, {'D': 100, 'r': 0.05}]
    """
    names = list(axes)
    values = [list(v) for v in axes.values()]
    for name, vals in zip(names, values, strict=True):
        if not vals:
            raise ValueError(f"sweep grid: axis {name!r} is empty")
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*values)]


def _function_name(fn: Callable[..., Any]) -> str:
    """``module:qualname``; a script's ``__main__`` is replaced by the script's file stem so that
    ``python script.py`` and ``import script`` give the same task ids."""
    module = getattr(fn, "__module__", "?")
    if module in ("__main__", "__mp_main__"):
        main_file = getattr(sys.modules.get("__main__"), "__file__", None)
        module = Path(main_file).stem if main_file else module
    return f"{module.rsplit('.', 1)[-1]}:{getattr(fn, '__qualname__', repr(fn))}"


def task_id(
    config: Mapping[str, Any],
    seed_index: int,
    *,
    root_seed: int,
    function: str = "",
    seed_scheme: str = "common",
) -> str:
    """Stable id of a task: SHA-256 (first 20 hex digits) of the canonical JSON of
    ``(function, config, seed_index, root_seed, seed_scheme)``."""
    try:
        blob = _canonical(
            {
                "function": function,
                "config": config,
                "seed_index": int(seed_index),
                "root_seed": int(root_seed),
                "seed_scheme": seed_scheme,
            }
        )
    except (TypeError, ValueError) as exc:
        raise ValueError(f"sweep: config {config!r} is not JSON-serializable ({exc})") from exc
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _config_key(config: Mapping[str, Any]) -> int:
    """A 32-bit integer from the canonical JSON of ``config`` (the per-task spawn key)."""
    return int(hashlib.sha256(_canonical(config).encode()).hexdigest()[:8], 16)


def make_tasks(
    configs: Sequence[Mapping[str, Any]],
    *,
    seeds: int,
    root_seed: int,
    function: str = "",
    seed_scheme: str = "common",
) -> list[SweepTask]:
    """All tasks of a sweep, configs outer and seeds inner.

    Raises
    ------
    ValueError
        If ``seeds < 1``, ``root_seed < 0``, the scheme is unknown, a config is not JSON-able or
        two configs are identical (they would share task ids).
    """
    if int(seeds) < 1:
        raise ValueError(f"sweep: seeds must be >= 1, got {seeds!r}")
    if int(root_seed) < 0:
        raise ValueError(f"sweep: root_seed must be a non-negative integer, got {root_seed!r}")
    if seed_scheme not in SEED_SCHEMES:
        raise ValueError(f"sweep: seed_scheme must be one of {SEED_SCHEMES}, got {seed_scheme!r}")
    tasks: list[SweepTask] = []
    seen: dict[str, int] = {}
    for c, config in enumerate(configs):
        config = dict(config)
        for s in range(int(seeds)):
            tid = task_id(config, s, root_seed=root_seed, function=function, seed_scheme=seed_scheme)
            if tid in seen:
                first = seen[tid] // int(seeds)
                raise ValueError(f"sweep: configs {first} and {c} are identical: {config!r}")
            seen[tid] = len(tasks)
            key = (s,) if seed_scheme == "common" else (s, _config_key(config))
            tasks.append(SweepTask(len(tasks), config, s, int(root_seed), key, tid))
    return tasks


def _execute(fn: TaskFunction, task: SweepTask) -> dict[str, Any]:
    """Run one task (in a worker): returns the record written to ``results.jsonl``."""
    t0 = time.perf_counter()
    try:
        result = to_jsonable(fn(dict(task.config), task.rng()))
        status, error = "ok", None
    except Exception as exc:  # reported back to the parent, which decides
        result, status = None, "error"
        error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"
    return {
        "task_id": task.task_id,
        "index": task.index,
        "config": task.config,
        "seed_index": task.seed_index,
        "seed": {"entropy": task.root_seed, "spawn_key": list(task.spawn_key)},
        "status": status,
        "result": result,
        "error": error,
        "seconds": time.perf_counter() - t0,
        "host": platform.node(),
        "pid": os.getpid(),
    }


# --------------------------------------------------------------------------------------------
# Results file


def read_results(path: str | os.PathLike[str], *, repair: bool = False) -> dict[str, dict[str, Any]]:
    """Records of ``results.jsonl`` keyed by task id (later lines win).

    A partial last line (no trailing newline: the process died while writing) is ignored; with
    ``repair=True`` it is cut off the file so that appending starts on a fresh line. A corrupt
    line elsewhere raises :class:`ValueError` naming the line.
    """
    path = Path(path)
    if not path.exists():
        return {}
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data) and repair:
        with open(path, "r+b") as fh:
            fh.truncate(end)
            fh.flush()
            os.fsync(fh.fileno())
    records: dict[str, dict[str, Any]] = {}
    for n, line in enumerate(data[:end].splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"sweep: {path}: line {n} is not valid JSON ({exc.msg})") from exc
        records[rec["task_id"]] = rec
    return records


def compact_results(out: str | os.PathLike[str]) -> int:
    """Rewrite ``<out>/results.jsonl`` (atomically) keeping one record per task of the manifest,
    in task order: drops duplicates (two runs of the same sweep at once), failed attempts that
    were retried, and tasks of earlier grids. Returns the number of records dropped.

    Raises
    ------
    FileNotFoundError
        If ``out`` has no ``manifest.json``.
    """
    out = Path(out)
    manifest = json.loads((out / MANIFEST_NAME).read_text(encoding="utf-8"))
    path = out / RESULTS_NAME
    n_lines = sum(1 for line in path.read_bytes().splitlines() if line.strip()) if path.exists() else 0
    records = read_results(path)
    keep = [records[t] for t in manifest["task_ids"] if t in records]
    text = "".join(_jsonl_line(r) for r in keep)
    from ._core.atomic import write_text

    write_text(path, text)
    return n_lines - len(keep)


def _jsonl_line(record: dict[str, Any]) -> str:
    """One line of ``results.jsonl``: sorted keys, no NaN, newline-terminated."""
    return json.dumps(record, allow_nan=False, sort_keys=True) + "\n"


class _Appender:
    def __init__(self, path: Path) -> None:
        self.fh = open(path, "a", encoding="utf-8")

    def write(self, record: dict[str, Any]) -> None:
        self.fh.write(_jsonl_line(record))
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


@dataclass(frozen=True)
class SweepResult:
    """Outcome of :func:`run_sweep`.

    Attributes
    ----------
    tasks : tuple of SweepTask
    records : tuple of dict
        One record per task, in task order (``None`` never appears: unfinished tasks raise).
    ran : tuple of str
        Ids of the tasks run by this call (the others were read from disk).
    out : Path or None
    """

    tasks: tuple[SweepTask, ...]
    records: tuple[dict[str, Any], ...]
    ran: tuple[str, ...] = ()
    out: Path | None = None
    seconds: float = 0.0
    errors: tuple[dict[str, Any], ...] = field(default=())

    def results(self) -> list[Any]:
        """SweepTask results (``None`` for failed tasks), in task order."""
        return [r["result"] for r in self.records]

    def by_config(self) -> list[tuple[dict[str, Any], list[Any]]]:
        """``[(config, [result per seed]), ...]`` in grid order."""
        out: dict[str, tuple[dict[str, Any], list[Any]]] = {}
        for t, r in zip(self.tasks, self.records, strict=True):
            key = _canonical(t.config)
            out.setdefault(key, (t.config, []))[1].append(r["result"])
        return list(out.values())


# --------------------------------------------------------------------------------------------
# Provenance


def provenance() -> dict[str, Any]:
    """Package versions, git revision, UTC date and command line
    (:func:`lqr_meta_analysis.provenance.collect`), plus the Dask versions."""
    from . import provenance as _prov

    info = _prov.collect()
    info["versions"].update(_prov.versions(("dask", "distributed", "tqdm")))
    return to_jsonable(info)


# --------------------------------------------------------------------------------------------
# Runner


def _progress_bar(total: int, initial: int, progress: bool | None, desc: str) -> Any:
    from tqdm.auto import tqdm

    disable = (not sys.stderr.isatty()) if progress is None else (not progress)
    return tqdm(
        total=total,
        initial=initial,
        disable=disable,
        desc=desc,
        unit="task",
        dynamic_ncols=True,
        smoothing=0.1,
    )


def run_sweep(
    fn: TaskFunction,
    configs: Sequence[Mapping[str, Any]],
    *,
    seeds: int = 1,
    root_seed: int = 0,
    out: str | os.PathLike[str] | None = None,
    scheduler: Any = None,
    executor: str = "process",
    max_workers: int | None = None,
    mp_context: str | None = "spawn",
    seed_scheme: str = "common",
    on_error: str = "raise",
    progress: bool | None = None,
    desc: str = "sweep",
) -> SweepResult:
    """Run ``fn(config, rng)`` for every config and seed index; stream results to ``out``.

    Parameters
    ----------
    fn : callable
        ``fn(config: dict, rng: numpy.random.Generator) -> JSON-able``; must be importable
        (module-level) for the process pool and Dask.
    configs : sequence of dict
        JSON-able configurations (e.g. from :func:`grid`).
    seeds : int
        Seed indices per configuration.
    root_seed : int
        Entropy of the root :class:`numpy.random.SeedSequence`.
    out : path, optional
        Folder for ``results.jsonl`` and ``manifest.json``. Without it nothing is written and
        nothing is resumed.
    scheduler : str or distributed.Client, optional
        Dask scheduler address (or a client); requires the ``dask`` extra.
    executor : {"process", "serial"}
        Local executor when no scheduler is given.
    max_workers : int, optional
        Process-pool size (default ``os.cpu_count()``).
    mp_context : str, optional
        Multiprocessing start method for the pool ("spawn" by default: safe when the parent has
        threads, e.g. a Dask client).
    seed_scheme : {"common", "per_task"}
        See the module docstring.
    on_error : {"raise", "record"}
        ``"raise"``: at the first failing task stop submitting, wait for the tasks in flight
        (their results are saved) and raise :class:`SweepError`. ``"record"``: save the failure
        (``status = "error"``) and go on; failed tasks are retried by the next run.
    progress : bool, optional
        tqdm progress bar with rate and ETA; default: on when stderr is a terminal.

    Returns
    -------
    SweepResult

    Raises
    ------
    ValueError
        Bad arguments or configs.
    SweepError
        A task raised and ``on_error="raise"``.
    """
    if on_error not in ("raise", "record"):
        raise ValueError(f"sweep: on_error must be 'raise' or 'record', got {on_error!r}")
    if scheduler is None and executor not in EXECUTORS:
        raise ValueError(f"sweep: executor must be one of {EXECUTORS}, got {executor!r}")
    fname = _function_name(fn)
    tasks = make_tasks(configs, seeds=seeds, root_seed=root_seed, function=fname, seed_scheme=seed_scheme)
    t0 = time.perf_counter()

    done: dict[str, dict[str, Any]] = {}
    appender: _Appender | None = None
    out_dir = None if out is None else Path(out)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        ids = {t.task_id for t in tasks}
        done = {
            k: v
            for k, v in read_results(out_dir / RESULTS_NAME, repair=True).items()
            if k in ids and v.get("status") == "ok"
        }
        write_json(
            out_dir / MANIFEST_NAME,
            {
                "format": "lqr-meta/sweep",
                "version": 1,
                "function": fname,
                "root_seed": int(root_seed),
                "seeds": int(seeds),
                "seed_scheme": seed_scheme,
                "configs": to_jsonable(list(configs)),
                "task_ids": [t.task_id for t in tasks],
                "results": RESULTS_NAME,
                "provenance": provenance(),
            },
        )
        appender = _Appender(out_dir / RESULTS_NAME)

    todo = [t for t in tasks if t.task_id not in done]
    ran: list[str] = []
    errors: list[dict[str, Any]] = []
    bar = _progress_bar(len(tasks), len(tasks) - len(todo), progress, desc)
    failure: dict[str, Any] | None = None

    def accept(record: dict[str, Any]) -> None:
        nonlocal failure
        if appender is not None:
            appender.write(record)
        done[record["task_id"]] = record
        ran.append(record["task_id"])
        bar.update(1)
        if record["status"] != "ok":
            errors.append(record)
            if on_error == "raise" and failure is None:
                failure = record

    try:
        if not todo:
            pass
        elif scheduler is not None:
            _run_dask(fn, todo, scheduler, accept, lambda: failure is not None)
        elif executor == "serial":
            for t in todo:
                accept(_execute(fn, t))
                if failure is not None:
                    break
        else:
            _run_pool(fn, todo, max_workers, mp_context, accept, lambda: failure is not None)
    finally:
        bar.close()
        if appender is not None:
            appender.close()

    if failure is not None:
        task = next(t for t in tasks if t.task_id == failure["task_id"])
        first = failure["error"].splitlines()[0]
        n_ok = sum(r["status"] == "ok" for r in done.values())
        raise SweepError(
            f"sweep: task {task.index} (config {task.config}, seed {task.seed_index}) failed: "
            f"{first}; {n_ok} of {len(tasks)} tasks finished"
            + (f" (saved in {out_dir / RESULTS_NAME})" if out_dir else ""),
            task=task,
            remote_traceback=failure["error"],
        )
    records = tuple(done[t.task_id] for t in tasks)
    return SweepResult(tuple(tasks), records, tuple(ran), out_dir, time.perf_counter() - t0, tuple(errors))


def _run_pool(
    fn: TaskFunction,
    todo: list[SweepTask],
    max_workers: int | None,
    mp_context: str | None,
    accept: Callable[[dict[str, Any]], None],
    failed: Callable[[], bool],
) -> None:
    import multiprocessing

    ctx = multiprocessing.get_context(mp_context) if mp_context else None
    workers = max(1, min(max_workers or os.cpu_count() or 1, len(todo)))
    pending = iter(todo)
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_one_blas_thread) as pool:
        inflight: set[Future[dict[str, Any]]] = set()
        # keep the queue short (2 per worker) so that a failure stops quickly
        for t in itertools.islice(pending, 2 * workers):
            inflight.add(pool.submit(_execute, fn, t))
        while inflight:
            finished, inflight = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in finished:
                accept(fut.result())
            if not failed():
                for t in itertools.islice(pending, len(finished)):
                    inflight.add(pool.submit(_execute, fn, t))


def _run_dask(
    fn: TaskFunction,
    todo: list[SweepTask],
    scheduler: Any,
    accept: Callable[[dict[str, Any]], None],
    failed: Callable[[], bool],
) -> None:
    try:
        import distributed
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "sweep: a Dask scheduler needs the 'dask' extra: pip install 'lqr-meta-analysis[dask]'"
        ) from exc
    own = not isinstance(scheduler, distributed.Client)
    client = distributed.Client(scheduler) if own else scheduler
    try:
        futures = [client.submit(_execute, fn, t, key=f"lqr-meta-{t.task_id}", pure=False) for t in todo]
        ac = distributed.as_completed(futures)
        for fut in ac:
            accept(fut.result())
            if failed():
                # cancel what has not finished; what finished is already saved
                for other in futures:
                    if not other.done():
                        other.cancel()
                break
    finally:
        if own:
            client.close()


def __getattr__(name: str) -> Any:
    if name == "Task":  # renamed in 0.2.0: not to be confused with lqr_meta_analysis.tasks.Task
        import warnings

        warnings.warn(
            "lqr_meta_analysis.sweep.Task is deprecated since 0.2.0 and will be removed in 0.3.0; "
            "use lqr_meta_analysis.sweep.SweepTask",
            DeprecationWarning,
            stacklevel=2,
        )
        return SweepTask
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
