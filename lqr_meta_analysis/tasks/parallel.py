"""Rollouts on a process pool or a Dask cluster, with the numbers of an in-process run.

A Gymnasium or Python step-function task is about 100x slower per rollout step than the
compiled LQR kernel, and one iteration of Algorithm 2 queries ``D (M + 1)`` rollouts per task.
:class:`ChunkedTask` wraps a task so that each call of ``rollout_costs`` (and of
``rollout_trajectories`` / ``common_noise_costs`` when the wrapped task has them) is split into
chunks of a *fixed* size, the chunks run on a :class:`RolloutPool` and the results are put back
in order. :func:`distribute` wraps every task of a set on one shared pool.

Random streams. A call with generator ``rng`` draws its entropy once,
``e = rng.integers(0, 2**63, size=4)``, and chunk ``c`` rolls out with
``numpy.random.default_rng(SeedSequence(e, spawn_key=(c,)))``. The chunks are the gains
``K[c * chunk : (c + 1) * chunk]``, a function of ``N`` and ``chunk`` only; with ``paths``
(common random numbers) they are consecutive groups of whole noise paths in increasing path
order, each as large as fits in ``chunk`` gains (a path of more gains alone), so that rollouts
sharing a path stay in one call and keep sharing their noise (paths renumbered ``0, 1, ...``
within the chunk).
Nothing depends on the executor or on how many workers it has: the numbers of ``"local"``,
``"processes:N"`` and a Dask cluster are the same, bit for bit, provided the task's rollouts
depend only on ``K`` and ``rng`` (the contract of :mod:`~lqr_meta_analysis.tasks.protocol`) and
the workers run the same numpy / BLAS build on the same kind of CPU (a heterogeneous cluster
agrees up to rounding). They differ from the unwrapped task's own (which draws all ``N``
rollouts from one stream), and they depend on ``chunk``.

Executors (``scheduler``):

``None`` or ``"local"``
    in this process, chunk after chunk (the reference run; no pickling).
``"processes:N"`` (``"processes"``: one per core)
    a :class:`~concurrent.futures.ProcessPoolExecutor` of ``N`` spawned workers, BLAS limited
    to one thread each. Every registered task is pickled once (``cloudpickle`` when installed,
    which tasks built from lambdas or local functions need; ``pickle`` otherwise) and handed to
    each worker by the pool's initializer; a chunk carries only the gains and its seed.
``"tcp://host:port"`` (any Dask address) or a ``distributed.Client``
    a Dask cluster (the ``dask`` extra). Each task is scattered once to every worker
    (``broadcast``) as its pickle; each worker thread unpickles its own copy once (a task with
    an environment is not shared between threads).

An exception in a worker comes back as one line naming the task, the chunk and the worker
(:class:`ChunkError`, a :class:`~lqr_meta_analysis.errors.TaskError`; the remote traceback is
its ``remote_traceback``); a :class:`~lqr_meta_analysis.errors.ValidationError` of the task's
own checks is raised again with its class and message. All chunks of a call finish (or are
cancelled) before it returns or raises, so nothing is left running. A pool is shut down by
:meth:`RolloutPool.close` (or leaving its ``with`` block), at interpreter exit, and, on a
``KeyboardInterrupt`` during a call, a process pool's workers are terminated at once and
reaped before the interrupt propagates (a later call starts new ones), and a Dask cluster's
chunks are cancelled. This layer prints nothing: progress is the trainer's business.
"""

from __future__ import annotations

import os
import pickle
import platform
import sys
import threading
import traceback
import weakref
from collections.abc import Iterable
from concurrent.futures import Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TaskError, ValidationError
from ..systems import LQRSystem
from .protocol import (
    DIVERGENCE_BOUND,
    RngLike,
    RolloutCosts,
    SupportsCommonNoise,
    SupportsTrajectories,
    Task,
    Trajectories,
    check_gains,
    check_horizon,
)
from .task_set import LQRTask, TaskSet, as_task, as_task_set, task_model

__all__ = [
    "DEFAULT_CHUNK",
    "ChunkError",
    "ChunkedTask",
    "RolloutPool",
    "check_scheduler",
    "distribute",
    "one_blas_thread",
]

#: Default number of gains per chunk (rounded up to a multiple of a task's ``num_envs``, the
#: batch of a vector environment, so that no chunk pads a batch).
DEFAULT_CHUNK = 50
#: Seconds a terminating process pool waits for its manager thread and for each worker to exit
#: (SIGTERM ends a worker within milliseconds; the margin is for a loaded machine).
_STOP_TIMEOUT = 10.0


class ChunkError(TaskError):
    """A chunk of a :class:`ChunkedTask` call failed in a worker (or the worker died).

    Attributes
    ----------
    task : str
        Name of the task.
    chunk : int or None
        Index of the (first) failed chunk.
    remote_traceback : str
        The worker's traceback ("" when the worker died).
    """

    def __init__(self, message: str, *, task: str, chunk: int | None = None, remote_traceback: str = ""):
        super().__init__(message, task=task)
        self.chunk = chunk
        self.remote_traceback = remote_traceback


def one_blas_thread() -> None:
    """Limit BLAS/LAPACK to one thread in this process (a pool worker: the workers already
    occupy the cores, nested threads only oversubscribe them). Without ``threadpoolctl``, nothing."""
    try:
        import scipy.linalg  # noqa: F401  (load scipy's BLAS before limiting it)
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
        return
    threadpool_limits(limits=1)


# --------------------------------------------------------------------------------------------
# Worker side (module level: the process pool and Dask import it by name)

#: Pickled tasks handed to a process-pool worker by its initializer, by token.
_PAYLOADS: dict[str, bytes] = {}
#: Per-thread cache of unpickled tasks (a Dask worker runs chunks on several threads).
_LOCAL = threading.local()


@dataclass(frozen=True)
class _Failure:
    """An exception of a chunk, as plain data (the exception itself may not pickle)."""

    validation: type[ValidationError] | None
    kind: str
    message: str
    traceback: str
    where: str


def _init_worker(payloads: dict[str, bytes]) -> None:
    one_blas_thread()
    _PAYLOADS.update(payloads)


def _worker_task(token: str, payload: bytes | None) -> Any:
    """The task of ``token`` in this thread, unpickled on first use."""
    cache: dict[str, Any] = _LOCAL.__dict__.setdefault("tasks", {})
    if token not in cache:
        cache[token] = pickle.loads(payload if payload is not None else _PAYLOADS[token])
    return cache[token]


def _attempt(task: Any, method: str, K: NDArray[np.float64], kwargs: dict[str, Any], where: str) -> Any:
    """``task.<method>(K, rng=default_rng(seed), **rest)``, or a :class:`_Failure`."""
    try:
        kw = dict(kwargs, rng=np.random.default_rng(kwargs["rng"]))
        return getattr(task, method)(K, **kw)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises
        lines = str(exc).strip().splitlines()
        return _Failure(
            type(exc) if isinstance(exc, ValidationError) else None,
            type(exc).__name__,
            lines[0] if lines else "",
            traceback.format_exc(),
            where,
        )


def _run_chunk(
    token: str, payload: bytes | None, method: str, K: NDArray[np.float64], kwargs: dict[str, Any]
) -> Any:
    """One chunk in a worker (process pool: ``payload`` None, the initializer has it)."""
    where = f"worker pid {os.getpid()} on {platform.node()}"
    try:
        task = _worker_task(token, payload)
    except Exception as exc:  # noqa: BLE001 - an unpickling failure is the task's too
        return _Failure(
            None, type(exc).__name__, f"cannot unpickle the task: {exc}", traceback.format_exc(), where
        )
    return _attempt(task, method, K, kwargs, where)


# --------------------------------------------------------------------------------------------
# Parent side


def _dumps(task: Task) -> bytes:
    """``task`` pickled for the workers (cloudpickle when installed); a clear error otherwise."""
    try:
        import cloudpickle
    except ImportError:
        cloudpickle = None
    try:
        return cloudpickle.dumps(task) if cloudpickle is not None else pickle.dumps(task)
    except Exception as exc:  # noqa: BLE001 - any pickling failure means the same to the user
        hint = (
            "install cloudpickle (tasks built from lambdas or local functions need it) or"
            if cloudpickle is None
            else "build it from"
        )
        raise TaskError(
            f"task {task.name!r} ({type(task).__name__}) cannot be sent to worker processes: "
            f"{type(exc).__name__}: {exc}; {hint} module-level functions and picklable objects, "
            "or use scheduler='local'",
            task=task.name,
        ) from exc


def check_scheduler(scheduler: Any) -> tuple[str, int]:
    """``(kind, processes)`` of a scheduler value: ``("local", 1)``, ``("processes", N)`` or
    ``("dask", 0)``; nothing is started (the check a configuration can make up front).

    Raises
    ------
    ValidationError
        ``scheduler`` is not one of the values of :class:`RolloutPool` (the message lists them).

    Examples
    --------
    >>> check_scheduler("processes:4"), check_scheduler(None), check_scheduler("tcp://head:8786")
    (('processes', 4), ('local', 1), ('dask', 0))
    """
    if scheduler is None or scheduler == "local":
        return "local", 1
    if isinstance(scheduler, str):
        if scheduler == "processes":
            return "processes", os.cpu_count() or 1
        head, _, n = scheduler.partition(":")
        if head == "processes" and n.isdigit() and int(n) >= 1:
            return "processes", int(n)
        if "://" in scheduler:
            return "dask", 0
    else:
        dist = sys.modules.get("distributed")  # a Client exists only if distributed is imported
        if dist is not None and isinstance(scheduler, dist.Client):
            return "dask", 0
    raise ValidationError(
        f"scheduler must be None, 'local', 'processes', 'processes:N' (N >= 1), a Dask address "
        f"('tcp://host:8786') or a distributed.Client, got {scheduler!r}"
    )


class _Resources:
    """What a :class:`RolloutPool` must release (held apart from it for ``weakref.finalize``)."""

    def __init__(self) -> None:
        self.executor: ProcessPoolExecutor | None = None
        self.client: Any = None
        self.own_client = False
        self.scattered: dict[str, Any] = {}

    def stop_executor(self, *, terminate: bool = False) -> None:
        """Shut the process pool down; with ``terminate``, stop busy workers at once and wait
        (at most ``_STOP_TIMEOUT`` s per wait) until every worker has been reaped.

        The executor's manager thread reaps the workers too (``os.waitpid`` in its own
        ``Process.join``): a worker it has reaped but whose exit code it has not yet stored
        reads as alive in this thread (our ``waitpid`` fails, ``is_alive()`` is True). So the
        manager thread is joined first; it ends after it has joined every worker.
        """
        ex, self.executor = self.executor, None
        if ex is None:
            return
        if not terminate:
            ex.shutdown(wait=True, cancel_futures=True)
            return
        procs = list((getattr(ex, "_processes", None) or {}).values())
        manager = getattr(ex, "_executor_manager_thread", None)
        if hasattr(ex, "terminate_workers"):  # Python >= 3.14
            ex.terminate_workers()
        else:  # before 3.14 there is no public way to stop busy workers
            ex.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                p.terminate()
        if manager is not None:
            manager.join(timeout=_STOP_TIMEOUT)
        for p in procs:
            p.join(timeout=_STOP_TIMEOUT)

    def close(self) -> None:
        self.stop_executor()
        self.scattered.clear()
        if self.own_client and self.client is not None:  # a client given by the caller stays open
            self.client.close()
            self.client = None


class RolloutPool:
    """Where the chunks of :class:`ChunkedTask` calls run (module docstring: ``scheduler``).

    Parameters
    ----------
    scheduler : None, str or distributed.Client
        ``None`` / ``"local"``, ``"processes:N"`` (``"processes"``: ``os.cpu_count()``), a Dask
        address ``"tcp://host:port"`` or a ``distributed.Client`` (not closed by the pool).

    Notes
    -----
    Workers start at the first call that needs them; a process pool hands them every task
    registered so far (one registered later restarts the pool at the next call). Use it as a
    context manager, or call :meth:`close`; it is closed at interpreter exit in any case.

    Raises
    ------
    ValidationError
        ``scheduler`` is none of the above.
    """

    def __init__(self, scheduler: Any = None) -> None:
        self.kind, self._processes = check_scheduler(scheduler)
        self.scheduler = scheduler
        self._tasks: dict[str, Task] = {}
        self._payloads: dict[str, bytes] = {}
        self._started_with: frozenset[str] = frozenset()
        self._res = _Resources()
        if self.kind == "dask" and not isinstance(scheduler, str):
            self._res.client = scheduler
        self._finalizer = weakref.finalize(self, self._res.close)

    def __repr__(self) -> str:
        return f"RolloutPool({self.scheduler!r})"

    def __enter__(self) -> RolloutPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Shut the workers down (a process pool) or close the client this pool opened."""
        self._res.close()

    @property
    def workers(self) -> int:
        """Worker processes (``"processes:N"``), Dask worker threads, or 1 (``"local"``)."""
        if self.kind == "dask":
            return sum(self._client().nthreads().values())
        return self._processes

    def register(self, task: Task) -> str:
        """Keep ``task`` for the workers (pickled now, unless local); returns its token.

        Raises
        ------
        TaskError
            The task cannot be pickled (the message names it and says what to do).
        """
        token = f"{id(task):x}-{len(self._tasks)}"
        if self.kind != "local":
            self._payloads[token] = _dumps(task)
        self._tasks[token] = task
        return token

    # ---------------------------------------------------------------- executors
    def _client(self) -> Any:
        if self._res.client is None:
            try:
                import distributed
            except ImportError as exc:  # pragma: no cover - depends on the environment
                raise ImportError(
                    "a Dask scheduler needs the 'dask' extra: pip install 'lqr-meta-analysis[dask]'"
                ) from exc
            self._res.client = distributed.Client(self.scheduler)
            self._res.own_client = True
        return self._res.client

    def _executor(self) -> ProcessPoolExecutor:
        if self._res.executor is not None and self._started_with != frozenset(self._payloads):
            self._res.stop_executor()  # a task registered after the start: the workers lack it
        if self._res.executor is None:
            import multiprocessing

            self._res.executor = ProcessPoolExecutor(
                max_workers=self._processes,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(dict(self._payloads),),
            )
            self._started_with = frozenset(self._payloads)
        return self._res.executor

    def run(
        self, token: str, method: str, jobs: list[tuple[NDArray[np.float64], dict[str, Any]]]
    ) -> list[Any]:
        """``task.<method>(K, **kwargs)`` for every job ``(K, kwargs)`` (``kwargs["rng"]`` a
        ``SeedSequence``); the results in job order, a :class:`_Failure` for a job that raised.

        Raises
        ------
        ChunkError
            A worker died or the cluster lost a job (the pool restarts at the next call).
        """
        task = self._tasks[token]
        if self.kind == "local":
            out = []
            for K, kw in jobs:
                out.append(_attempt(task, method, K, kw, "in process"))
                if isinstance(out[-1], _Failure):
                    break
            return out
        if self.kind == "processes":
            return self._run_processes(task, token, method, jobs)
        return self._run_dask(task, token, method, jobs)

    def _run_processes(self, task: Task, token: str, method: str, jobs: list[Any]) -> list[Any]:
        ex = self._executor()
        futures: list[Future[Any]] = []
        try:
            futures = [ex.submit(_run_chunk, token, None, method, K, kw) for K, kw in jobs]
            wait(futures)
            return [f.result() for f in futures]
        except BrokenProcessPool as exc:
            self._res.stop_executor(terminate=True)
            raise ChunkError(
                f"task {task.name!r}: a worker process died during {method} ({exc}); "
                "the pool starts anew at the next call",
                task=task.name,
            ) from exc
        except BaseException:  # KeyboardInterrupt included: stop the workers, leave nothing running
            for f in futures:
                f.cancel()
            self._res.stop_executor(terminate=True)
            raise

    def _run_dask(self, task: Task, token: str, method: str, jobs: list[Any]) -> list[Any]:
        client = self._client()
        if token not in self._res.scattered:
            self._res.scattered[token] = client.scatter(self._payloads[token], broadcast=True, hash=False)
        payload = self._res.scattered[token]
        futures = []
        try:
            futures = [client.submit(_run_chunk, token, payload, method, K, kw, pure=False) for K, kw in jobs]
            import distributed

            distributed.wait(futures)
            return [f.result() for f in futures]
        except Exception as exc:
            client.cancel(futures)
            raise ChunkError(
                f"task {task.name!r}: {method} failed on the Dask cluster: {type(exc).__name__}: {exc}",
                task=task.name,
            ) from exc
        except BaseException:
            client.cancel(futures)
            raise


def _chunk_size(chunk: int | None, task: Task) -> int:
    """``chunk`` checked, or :data:`DEFAULT_CHUNK` rounded up to a multiple of ``task.num_envs``."""
    if chunk is None:
        per = getattr(task, "num_envs", 1)
        per = int(per) if isinstance(per, int | np.integer) and per >= 1 else 1
        return -(-DEFAULT_CHUNK // per) * per
    if isinstance(chunk, bool) or not isinstance(chunk, int | np.integer) or chunk < 1:
        raise ValidationError(f"task {task.name!r}: chunk must be a positive integer, got {chunk!r}")
    return int(chunk)


def _gain_groups(N: int, chunk: int) -> list[NDArray[np.intp]]:
    """Indices of the gains ``K[c * chunk : (c + 1) * chunk]`` of each chunk ``c`` (one empty
    chunk when ``N = 0``)."""
    return [np.arange(lo, min(lo + chunk, N)) for lo in range(0, max(N, 1), chunk)]


def _path_groups(paths: NDArray[np.int64], chunk: int) -> list[NDArray[np.intp]]:
    """Indices of consecutive groups of whole paths (increasing path order), each of at most
    ``chunk`` gains (a single path of more gains is a group of its own)."""
    order = np.argsort(paths, kind="stable")
    p = paths[order]
    starts = np.flatnonzero(np.r_[True, p[1:] != p[:-1]]) if p.size else np.zeros(1, dtype=np.intp)
    ends = np.r_[starts[1:], p.size]
    cuts = [0]
    for s, e in zip(starts, ends, strict=True):
        if e - cuts[-1] > chunk and s > cuts[-1]:  # path [s, e) does not fit: it opens a group
            cuts.append(int(s))
    cuts.append(p.size)
    return [order[a:b] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def _seeds(rng: RngLike, n: int) -> list[np.random.SeedSequence]:
    """``SeedSequence(e, spawn_key=(c,))``, ``c < n``, with ``e`` drawn once from ``rng``."""
    gen = np.random.default_rng(rng)
    entropy = [int(x) for x in gen.integers(0, 2**63, size=4, dtype=np.int64)]
    return [np.random.SeedSequence(entropy, spawn_key=(c,)) for c in range(n)]


class ChunkedTask:
    """``task`` with its rollouts split into chunks of fixed size run on a :class:`RolloutPool`.

    Parameters
    ----------
    task : Task or LQRSystem
    scheduler : RolloutPool, None, str or distributed.Client
        A pool (shared with other tasks, closed by its owner), or what :class:`RolloutPool`
        takes (a pool of this task's own is then opened, closed at exit or by ``self.pool.close()``).
    chunk : int, optional
        Gains per chunk (default :data:`DEFAULT_CHUNK`, rounded up to a multiple of the task's
        ``num_envs``). The numbers depend on it, not on the scheduler.

    Notes
    -----
    ``name``, ``d``, ``k`` and ``model`` (:func:`~lqr_meta_analysis.tasks.task_model`) are the
    task's. ``rollout_trajectories`` and ``common_noise_costs`` exist exactly when the task has
    them (``isinstance`` with :class:`~lqr_meta_analysis.tasks.SupportsTrajectories` /
    :class:`~lqr_meta_analysis.tasks.SupportsCommonNoise` agrees). Streams: module docstring.

    Raises
    ------
    TaskError
        The pool is not local and the task cannot be pickled.
    ValidationError
        Bad ``chunk`` or ``scheduler``.

    Examples
    --------
    Chunk ``c`` is the task's own rollout with the stream ``SeedSequence(e, spawn_key=(c,))``:

    >>> from lqr_meta_analysis.systems import LQRSystem
    >>> s = LQRSystem([[0.5]], [[1.0]], name="S")
    >>> T = ChunkedTask(s, chunk=2)
    >>> K = np.zeros((3, 1, 1))
    >>> e = [int(x) for x in np.random.default_rng(7).integers(0, 2**63, size=4, dtype=np.int64)]
    >>> own = [T.task.rollout_costs(K[lo:lo + 2], horizon=5,
    ...        rng=np.random.default_rng(np.random.SeedSequence(e, spawn_key=(c,)))).costs
    ...        for c, lo in enumerate((0, 2))]
    >>> bool(np.array_equal(T.rollout_costs(K, horizon=5, rng=7).costs, np.concatenate(own)))
    True
    """

    def __init__(self, task: Task | LQRSystem, *, scheduler: Any = None, chunk: int | None = None) -> None:
        self.task: Task = as_task(task)
        self.name, self.d, self.k = self.task.name, int(self.task.d), int(self.task.k)
        self.chunk = _chunk_size(chunk, self.task)
        self.pool = scheduler if isinstance(scheduler, RolloutPool) else RolloutPool(scheduler)
        self._token = self.pool.register(self.task)

    def __repr__(self) -> str:
        return f"ChunkedTask({self.task!r}, chunk={self.chunk}, scheduler={self.pool.scheduler!r})"

    @property
    def model(self) -> LQRSystem | None:
        """The wrapped task's model (None for a model-free task)."""
        return task_model(self.task)

    # ---------------------------------------------------------------- running chunks
    def _run(
        self,
        method: str,
        K: NDArray[np.float64],
        groups: list[Any],
        rng: RngLike,
        kw: dict[str, Any],
        paths: NDArray[np.int64] | None = None,
    ) -> list[Any]:
        seeds = _seeds(rng, len(groups))
        jobs = []
        for g, seed in zip(groups, seeds, strict=True):
            extra = (
                {} if paths is None else {"paths": np.unique(paths[g], return_inverse=True)[1].reshape(-1)}
            )
            jobs.append((K[g], dict(kw, rng=seed, **extra)))
        results = self.pool.run(self._token, method, jobs)
        failed = [(c, r) for c, r in enumerate(results) if isinstance(r, _Failure)]
        if failed:
            c, f = failed[0]
            if f.validation is not None:  # the task's own check of its data: as the task raised it
                try:
                    err: Exception = f.validation(f.message)
                except Exception:  # noqa: BLE001 - a subclass with another signature
                    err = ValidationError(f.message)
                raise err
            more = f" and {len(failed) - 1} more" if len(failed) > 1 else ""
            raise ChunkError(
                f"task {self.name!r}: {method} raised {f.kind}: {f.message} (chunk {c}{more} of "
                f"0..{len(groups) - 1}, {len(groups[c])} rollouts, {f.where})",
                task=self.name,
                chunk=c,
                remote_traceback=f.traceback,
            )
        return results

    def _checked(self, out: Any, cls: type, fields: tuple[str, ...], m: int, method: str, c: int) -> Any:
        if not isinstance(out, cls):
            raise TaskError(
                f"task {self.name!r}: {method} returned {type(out).__name__} for chunk {c}, "
                f"expected a {cls.__name__}",
                task=self.name,
            )
        for field in fields:
            shape = np.shape(getattr(out, field))
            if shape[:1] != (m,) or (cls is RolloutCosts and shape != (m,)):
                raise TaskError(
                    f"task {self.name!r}: {method} returned {field} of shape {shape} for chunk {c} "
                    f"of {m} gains",
                    task=self.name,
                )
        return out

    def _costs(
        self,
        method: str,
        K: ArrayLike,
        horizon: int,
        rng: RngLike,
        divergence_bound: float,
        paths: NDArray[np.int64] | None,
    ) -> RolloutCosts:
        Kn = check_gains(K, self.k, self.d, name=self.name)
        l = check_horizon(horizon)
        N = Kn.shape[0]
        if paths is None:
            groups = _gain_groups(N, self.chunk)
        else:
            paths = np.asarray(paths)
            if paths.shape != (N,) or not np.issubdtype(paths.dtype, np.integer) or (N and paths.min() < 0):
                raise ValidationError(
                    f"task {self.name!r}: noise paths must be nonnegative integers of shape ({N},), "
                    f"got {paths.dtype} of shape {paths.shape}"
                )
            groups = _path_groups(paths.astype(np.int64), self.chunk)
        kw = {"horizon": l, "divergence_bound": divergence_bound}
        parts = self._run(method, Kn, groups, rng, kw, paths)
        costs, late = np.empty(N), np.empty(N)
        diverged = np.empty(N, dtype=bool)
        fields = ("costs", "diverged", "late_costs")
        for c, (g, r) in enumerate(zip(groups, parts, strict=True)):
            self._checked(r, RolloutCosts, fields, len(g), method, c)
            costs[g], diverged[g], late[g] = r.costs, r.diverged, r.late_costs
        return RolloutCosts(costs, diverged, late, parts[0].horizon)

    # ---------------------------------------------------------------- the protocol
    def rollout_costs(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        """The task's ``rollout_costs``, chunk by chunk on the pool (streams: module docstring)."""
        return self._costs("rollout_costs", K, horizon, rng, divergence_bound, None)

    @property
    def common_noise_costs(self) -> Any:
        """The task's ``common_noise_costs`` on the pool; whole paths stay in one chunk.

        An ``AttributeError`` (so ``hasattr`` is False) when the task cannot replay its noise.
        """
        if not isinstance(self.task, SupportsCommonNoise):
            raise AttributeError(f"task {self.name!r} has no common_noise_costs (it cannot replay its noise)")
        return self._common_noise_costs

    def _common_noise_costs(
        self,
        K: NDArray[np.float64],
        *,
        paths: NDArray[np.int64],
        horizon: int,
        rng: RngLike = None,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> RolloutCosts:
        return self._costs("common_noise_costs", K, horizon, rng, divergence_bound, paths)

    @property
    def rollout_trajectories(self) -> Any:
        """The task's ``rollout_trajectories`` on the pool (chunks as ``rollout_costs``).

        An ``AttributeError`` (so ``hasattr`` is False) when the task has none.
        """
        if not isinstance(self.task, SupportsTrajectories):
            raise AttributeError(f"task {self.name!r} has no rollout_trajectories")
        return self._rollout_trajectories

    def _rollout_trajectories(
        self,
        K: NDArray[np.float64],
        *,
        horizon: int,
        rng: RngLike = None,
        input_noise: float = 0.0,
    ) -> Trajectories:
        Kn = check_gains(K, self.k, self.d, name=self.name)
        groups = _gain_groups(Kn.shape[0], self.chunk)
        kw = {"horizon": check_horizon(horizon), "input_noise": float(input_noise)}
        parts = self._run("rollout_trajectories", Kn, groups, rng, kw)
        for c, (g, r) in enumerate(zip(groups, parts, strict=True)):
            self._checked(r, Trajectories, ("x", "u", "costs"), len(g), "rollout_trajectories", c)
        return Trajectories(*(np.concatenate([getattr(r, f) for r in parts]) for f in ("x", "u", "costs")))


def distribute(
    tasks: Iterable[Task | LQRSystem] | TaskSet | Any, scheduler: Any = None, *, chunk: int | None = None
) -> TaskSet:
    """The task set with every task a :class:`ChunkedTask` on one shared :class:`RolloutPool`.

    Tasks that are ``LQRSystem`` / :class:`~lqr_meta_analysis.tasks.LQRTask` stay as they are:
    the compiled kernel is faster in process than any pool, and keeps its ``precision``.
    Names, weights and the set's name are kept.

    Parameters
    ----------
    tasks : TaskSet, SystemSet, or anything :func:`~lqr_meta_analysis.tasks.as_task_set` takes
    scheduler : RolloutPool, None, str or distributed.Client
        A pool (closed by its owner: ``with RolloutPool(spec) as pool: T = distribute(S, pool)``)
        or a spec for a new one (closed at interpreter exit, or by ``T[i].pool.close()``).
    chunk : int, optional
        See :class:`ChunkedTask`.

    Returns
    -------
    TaskSet

    Raises
    ------
    TaskError
        A task cannot be pickled for a non-local pool (the message names it).
    ValidationError
        Bad ``scheduler`` or ``chunk``.
    """
    S = as_task_set(tasks)
    pool = scheduler if isinstance(scheduler, RolloutPool) else RolloutPool(scheduler)
    wrapped = [t if type(t) is LQRTask else ChunkedTask(t, scheduler=pool, chunk=chunk) for t in S]
    return TaskSet(wrapped, S.weights, name=S.name)
