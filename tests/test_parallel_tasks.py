"""tasks.parallel: chunked rollouts on a process pool or Dask give the numbers of the local run.

Equality is exact (``array_equal``): the chunks and their streams depend only on ``N``, the chunk
size and the caller's ``rng``, so any executor computes the same floating-point operations.
The process-pool tests share one pool of 2 spawned workers (module fixture; its start-up,
a few seconds, is paid once); the tests that kill or restart it are marked slow.
"""

from __future__ import annotations

import os
import sys
import threading

import numpy as np
import pytest

from lqr_meta_analysis.errors import ShapeError, TaskError, ValidationError
from lqr_meta_analysis.learning.estimators import estimate_meta_gradient
from lqr_meta_analysis.systems import LQRSystem
from lqr_meta_analysis.tasks import parallel
from lqr_meta_analysis.tasks.adapters import StepFunctionTask
from lqr_meta_analysis.tasks.parallel import ChunkedTask, ChunkError, RolloutPool, distribute
from lqr_meta_analysis.tasks.protocol import RolloutCosts, SupportsCommonNoise, SupportsTrajectories
from lqr_meta_analysis.tasks.task_set import LQRTask, TaskSet, run_rollouts, task_model

A = np.array([[0.9, 0.2], [0.0, 0.7]])
B = np.array([[1.0], [0.5]])
#: A gain entry that makes the failing step function raise (far from any gain drawn below).
SENTINEL = 1e3
CHUNK = 16
N = 70  # 5 chunks of 16, the last of 6: an uneven tail


def _gains(n: int = N, seed: int = 0) -> np.ndarray:
    return 0.1 * np.random.default_rng(seed).standard_normal((n, 1, 2))


def _linear(name: str = "lin") -> StepFunctionTask:
    """A step function built from a lambda: needs cloudpickle to reach a worker process."""
    return StepFunctionTask(lambda x, u, rng: x @ A.T + u @ B.T, d=2, k=1, Psi=np.eye(2), name=name)


def _failing_step(x, u, rng):
    if np.any(np.abs(u) > SENTINEL / 10):
        raise ZeroDivisionError("the plant broke")
    return x @ A.T + u @ B.T


def _dying_step(x, u, rng):
    if np.any(np.abs(u) > SENTINEL / 10):
        os._exit(3)  # a worker crash (segfault-like): no exception, no result
    return x @ A.T + u @ B.T


def _bad_initial_state(rng, n):
    return np.zeros((n, 3))  # (d = 2 expected): the adapter's own ValidationError


class CountingTask:
    """Costs = how many times this process unpickled the task (1 if it is sent once per worker)."""

    loads = 0
    name, d, k = "counting", 2, 1

    def __init__(self):
        self.tag = "state"  # a non-empty state, so that unpickling calls __setstate__

    def __setstate__(self, state):
        CountingTask.loads += 1
        self.__dict__.update(state)

    def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):
        n = K.shape[0]
        c = np.full(n, float(CountingTask.loads))
        return RolloutCosts(c, np.zeros(n, dtype=bool), c, horizon)


SYSTEM = LQRSystem(A, B, name="lqr")


def _tasks() -> dict:
    """The test tasks by name (the Gymnasium pendulums too when gymnasium is installed)."""
    out = {
        "lin": _linear(),
        "failing": StepFunctionTask(_failing_step, d=2, k=1, Psi=np.eye(2), name="failing"),
        "dying": StepFunctionTask(_dying_step, d=2, k=1, Psi=np.eye(2), name="dying"),
        "bad_x0": StepFunctionTask(_failing_step, d=2, k=1, name="bad_x0", initial_state=_bad_initial_state),
        "counting": CountingTask(),
        "lqr": LQRTask(SYSTEM),
    }
    try:
        from lqr_meta_analysis.examples import pendulum

        out.update({p.name: pendulum.make_task(p, num_envs=5) for p in pendulum.TRAIN[:2]})
    except ImportError:
        pass
    return out


def _chunk(name: str) -> int:
    return 10 if name.startswith("P") else CHUNK  # pendulums: 2 batches of their 5 environments


@pytest.fixture(scope="module")
def procs():
    """Every test task on one pool of 2 worker processes (all registered before it starts)."""
    with RolloutPool("processes:2") as pool:
        yield {name: ChunkedTask(t, scheduler=pool, chunk=_chunk(name)) for name, t in _tasks().items()}


def _local(name: str) -> ChunkedTask:
    return ChunkedTask(_tasks()[name], chunk=_chunk(name))


def _same_costs(a: RolloutCosts, b: RolloutCosts) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f)) for f in ("costs", "diverged", "late_costs")
    ) and (a.horizon == b.horizon)


# ---------------------------------------------------------------- the local reference
def test_local_chunks_are_the_task_on_the_documented_streams():
    """Chunk c = the task's own rollout of K[16c : 16c + 16] on SeedSequence(e, spawn_key=(c,))."""
    task = _linear()
    K = _gains()
    out = ChunkedTask(task, chunk=CHUNK).rollout_costs(K, horizon=20, rng=np.random.default_rng(5))
    e = [int(x) for x in np.random.default_rng(5).integers(0, 2**63, size=4, dtype=np.int64)]
    ref = [
        task.rollout_costs(
            K[lo : lo + CHUNK],
            horizon=20,
            rng=np.random.default_rng(np.random.SeedSequence(e, spawn_key=(c,))),
        )
        for c, lo in enumerate(range(0, N, CHUNK))
    ]
    assert len(ref) == 5
    assert np.array_equal(out.costs, np.concatenate([r.costs for r in ref]))
    assert np.array_equal(out.late_costs, np.concatenate([r.late_costs for r in ref]))
    assert out.horizon == 20


def test_chunk_size_changes_the_numbers_but_not_their_law():
    """Different chunks are different streams (not a relabelling), with the same mean cost."""
    task = _linear()
    K = np.broadcast_to(np.array([[0.3, 0.1]]), (4000, 1, 2))
    a = ChunkedTask(task, chunk=100).rollout_costs(K, horizon=10, rng=1).costs
    b = ChunkedTask(task, chunk=1000).rollout_costs(K, horizon=10, rng=1).costs
    assert not np.array_equal(a, b)
    se = np.hypot(a.std(), b.std()) / np.sqrt(4000)
    assert abs(a.mean() - b.mean()) < 4 * se  # two independent samples of one law (4 se)


def test_default_chunk_is_a_multiple_of_the_vector_batch():
    task = _linear()
    assert ChunkedTask(task).chunk == parallel.DEFAULT_CHUNK
    task.num_envs = 30  # a vector environment's batch
    assert ChunkedTask(task).chunk == 30 * -(-parallel.DEFAULT_CHUNK // 30)


def test_common_noise_keeps_each_path_in_one_chunk():
    """Equal gains on one path have equal costs across what would be chunk boundaries; distinct
    paths differ. 40 paths of 3 rollouts, interleaved, in chunks of at most 16 gains."""
    T = ChunkedTask(SYSTEM, chunk=CHUNK)
    paths = np.tile(np.arange(40), 3)
    K = np.broadcast_to(np.array([[0.3, 0.1]]), (paths.size, 1, 2))
    out = T.common_noise_costs(K, paths=paths, horizon=15, rng=2)
    by_path = out.costs.reshape(3, 40)
    assert np.array_equal(by_path[0], by_path[1]) and np.array_equal(by_path[0], by_path[2])
    assert np.unique(by_path[0]).size == 40


def test_path_groups_are_whole_paths_filling_the_chunk():
    groups = parallel._path_groups(np.tile(np.arange(40), 3), CHUNK)
    assert [len(g) for g in groups] == [15] * 8  # 5 paths of 3 fit in 16, a sixth does not
    big = parallel._path_groups(np.r_[np.zeros(20, dtype=np.int64), np.arange(1, 6)], CHUNK)
    assert [len(g) for g in big] == [20, 5]  # a path larger than the chunk is a group of its own


def test_capabilities_follow_the_wrapped_task():
    step = ChunkedTask(_linear())
    assert isinstance(step, SupportsTrajectories) and not isinstance(step, SupportsCommonNoise)
    assert task_model(step) is None
    with pytest.raises(TaskError, match="'lin' cannot replay its noise"):
        run_rollouts(step, _gains(4), horizon=5, rng=0, paths=np.zeros(4, dtype=np.int64))
    lqr = ChunkedTask(SYSTEM)
    assert isinstance(lqr, SupportsTrajectories) and isinstance(lqr, SupportsCommonNoise)
    assert task_model(lqr) is SYSTEM


def test_distribute_keeps_the_set_and_leaves_the_compiled_kernel_alone():
    S = TaskSet([_linear("a"), _linear("b"), SYSTEM], weights=[1, 2, 1], name="mixed")
    T = distribute(S, "local", chunk=8)
    assert T.names == ["a", "b", "lqr"] and T.name == "mixed"
    assert np.array_equal(T.weights, S.weights)
    assert type(T[2]) is LQRTask
    assert isinstance(T[0], ChunkedTask) and T[0].pool is T[1].pool and T[0].chunk == 8


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("spec", ["processes:0", "processes:x", "threads", 3])
def test_bad_scheduler_is_one_line(spec):
    with pytest.raises(ValidationError, match="scheduler must be None, 'local'") as err:
        RolloutPool(spec)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("chunk", [0, -1, 2.5, True])
def test_bad_chunk_names_the_task(chunk):
    with pytest.raises(ValidationError, match="task 'lin': chunk must be a positive integer"):
        ChunkedTask(_linear(), chunk=chunk)


def test_bad_paths_name_the_task():
    with pytest.raises(ValidationError, match="task 'lqr': noise paths must be nonnegative"):
        ChunkedTask(SYSTEM).common_noise_costs(_gains(4), paths=np.array([0, 1, -1, 0]), horizon=5)


def test_a_chunk_of_the_wrong_shape_is_the_tasks_error():
    class Short(CountingTask):
        name = "short"

        def rollout_costs(self, K, *, horizon, rng, divergence_bound=1e12):
            n = K.shape[0] - 1
            return RolloutCosts(np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n), horizon)

    with pytest.raises(TaskError, match="task 'short': rollout_costs returned costs of shape \\(15,\\)"):
        ChunkedTask(Short(), chunk=CHUNK).rollout_costs(_gains(), horizon=5)


def test_without_cloudpickle_a_lambda_task_is_refused_by_name(monkeypatch):
    monkeypatch.setitem(sys.modules, "cloudpickle", None)  # `import cloudpickle` fails
    with pytest.raises(
        TaskError, match="task 'lin' .*cannot be sent to worker processes.*install cloudpickle"
    ):
        ChunkedTask(_linear(), scheduler="processes:1")  # refused before any worker starts


def test_an_unpicklable_task_is_refused_by_name():
    task = _linear("locked")
    task.lock = threading.Lock()
    with pytest.raises(TaskError, match="task 'locked' .*cannot be sent to worker processes"):
        ChunkedTask(task, scheduler="processes:1")


# ---------------------------------------------------------------- process pool = local
def test_processes_equal_local_for_every_capability(procs):
    K = _gains()
    for method in ("rollout_costs", "rollout_trajectories"):
        a = getattr(procs["lin"], method)(K, horizon=12, rng=3)
        b = getattr(_local("lin"), method)(K, horizon=12, rng=3)
        if method == "rollout_costs":
            assert _same_costs(a, b)
        else:
            assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("x", "u", "costs"))
    paths = np.random.default_rng(1).integers(0, 9, size=N)
    a = procs["lqr"].common_noise_costs(K, paths=paths, horizon=12, rng=4)
    assert _same_costs(a, _local("lqr").common_noise_costs(K, paths=paths, horizon=12, rng=4))


def test_meta_gradient_on_processes_equals_local(procs):
    """Algorithm 2 through the wrappers (D = 8, M = 6: 48 inner gains, 3 chunks per task)."""
    kw = dict(eta=0.01, num_meta_samples=8, num_inner_samples=6, radius=0.1, horizon=15, rng=9)
    K = np.array([[0.3, 0.1]])
    remote = estimate_meta_gradient([procs["lin"], procs["lqr"]], K, **kw)
    local = estimate_meta_gradient([_local("lin"), _local("lqr")], K, **kw)
    assert np.array_equal(remote.per_system, local.per_system) and remote.rollouts == local.rollouts
    kw["common_noise"] = 2
    remote = estimate_meta_gradient([procs["lqr"]], K, **kw)
    assert np.array_equal(remote.gradient, estimate_meta_gradient([_local("lqr")], K, **kw).gradient)


def test_the_task_reaches_each_worker_once(procs):
    """12 chunks on 2 workers: every chunk sees a task unpickled once in its process."""
    out = procs["counting"].rollout_costs(np.zeros((12 * CHUNK, 1, 2)), horizon=3, rng=0)
    assert np.all(out.costs == 1.0)
    assert CountingTask.loads == 0  # the parent never unpickled it


def test_a_worker_exception_is_one_line_naming_the_task_and_the_pool_survives(procs):
    K = _gains()
    K[2 * CHUNK + 3] = SENTINEL  # only chunk 2 fails
    with pytest.raises(TaskError) as err:
        run_rollouts(procs["failing"], K, horizon=10, rng=0)
    msg = str(err.value)
    assert "\n" not in msg and "task 'failing'" in msg
    assert "ZeroDivisionError: the plant broke (chunk 2 of 0..4, 16 rollouts, worker pid" in msg
    raised = err.value  # the pool's own error, not wrapped again by run_rollouts
    assert isinstance(raised, ChunkError) and raised.chunk == 2 and "_failing_step" in raised.remote_traceback
    # the pool is still there and right
    assert _same_costs(
        procs["failing"].rollout_costs(_gains(), horizon=10, rng=1),
        _local("failing").rollout_costs(_gains(), horizon=10, rng=1),
    )


def test_a_validation_error_in_a_worker_keeps_its_class(procs):
    with pytest.raises(ValidationError, match="task 'bad_x0': initial_state returned shape \\(16, 3\\)"):
        run_rollouts(procs["bad_x0"], _gains(), horizon=5, rng=0)


@pytest.mark.slow
def test_a_dead_worker_is_reported_and_the_pool_restarts(procs):
    K = _gains()
    K[5] = SENTINEL
    with pytest.raises(ChunkError, match="task 'dying': a worker process died during rollout_costs"):
        procs["dying"].rollout_costs(K, horizon=5, rng=0)
    assert _same_costs(
        procs["lin"].rollout_costs(K, horizon=5, rng=0), _local("lin").rollout_costs(K, horizon=5, rng=0)
    )


@pytest.mark.slow
def test_keyboard_interrupt_terminates_the_workers(procs, monkeypatch):
    """When the interrupt reaches the caller, every worker has exited and been reaped: no join
    here (the executor's manager thread reaps workers too; a join in this thread could return
    while is_alive() still read True, the race that once made this test flaky)."""
    procs["lin"].rollout_costs(_gains(), horizon=5, rng=0)  # workers up
    workers = list(procs["lin"].pool._res.executor._processes.values())
    assert workers and all(p.is_alive() for p in workers)

    def interrupted(futures):
        raise KeyboardInterrupt

    monkeypatch.setattr(parallel, "wait", interrupted)
    with pytest.raises(KeyboardInterrupt):
        procs["lin"].rollout_costs(_gains(), horizon=5, rng=0)
    assert not any(p.is_alive() for p in workers) and procs["lin"].pool._res.executor is None
    monkeypatch.undo()
    assert _same_costs(
        procs["lin"].rollout_costs(_gains(), horizon=5, rng=0),
        _local("lin").rollout_costs(_gains(), horizon=5, rng=0),
    )


# ---------------------------------------------------------------- Dask = local
@pytest.mark.slow
def test_dask_local_cluster_equals_local():
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        T = distribute([_linear(), SYSTEM], client, chunk=CHUNK)
        assert T[0].pool.workers == 2
        K = _gains()
        assert _same_costs(
            T[0].rollout_costs(K, horizon=12, rng=3), _local("lin").rollout_costs(K, horizon=12, rng=3)
        )
        kw = dict(eta=0.01, num_meta_samples=8, num_inner_samples=6, radius=0.1, horizon=15, rng=9)
        remote = estimate_meta_gradient(T[:1], np.array([[0.3, 0.1]]), **kw)
        local = estimate_meta_gradient([_local("lin")], np.array([[0.3, 0.1]]), **kw)
        assert np.array_equal(remote.gradient, local.gradient)
        K[40] = SENTINEL
        failing = distribute([StepFunctionTask(_failing_step, d=2, k=1, name="failing")], client, chunk=CHUNK)
        with pytest.raises(
            ChunkError, match="task 'failing': rollout_costs raised ZeroDivisionError.*chunk 2 of 0..4"
        ):
            failing[0].rollout_costs(K, horizon=5, rng=0)


def test_pendulum_family_on_processes_equals_local(procs):
    """The Gymnasium pendulums (vector environments of 5, chunks of 10) through Algorithm 2:
    D = 6, M = 5 gives 30 inner gains, 3 chunks per task."""
    pytest.importorskip("gymnasium")
    from lqr_meta_analysis.examples import pendulum

    names = [p.name for p in pendulum.TRAIN[:2]]
    kw = dict(eta=1e-4, num_meta_samples=6, num_inner_samples=5, radius=0.5, horizon=20, rng=4)
    K = np.array([[10.0, 3.0]])
    local = estimate_meta_gradient([_local(n) for n in names], K, **kw)
    remote = estimate_meta_gradient([procs[n] for n in names], K, **kw)
    assert np.array_equal(remote.per_system, local.per_system)
    assert local.diverged == 0 and np.all(np.isfinite(local.gradient))


def test_bad_gains_name_the_task():
    with pytest.raises(ShapeError, match="task 'lin': gains have shape"):
        ChunkedTask(_linear()).rollout_costs(np.zeros((3, 2, 2)), horizon=5)
