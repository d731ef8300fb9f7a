"""Tests of the sweep runner (lqr_meta_analysis.sweep): seeds, resume, executors agree."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lqr_meta_analysis import sweep
from lqr_meta_analysis.sweep import SweepError, grid, make_tasks, read_results, run_sweep


def noisy_task(config, rng):
    """Depends on the config and on the task's stream: any seed mix-up changes the numbers."""
    return {"value": config["scale"] * rng.standard_normal(3) + config["shift"], "tag": config["tag"]}


def failing_after_task(config, rng):
    """Raises for config shift == 2 (simulates a crash in the middle of a sweep)."""
    if config["shift"] == 2 and config.get("fail", True):
        raise RuntimeError("boom")
    return noisy_task(config, rng)


def blas_threads_task(config, rng):
    """The BLAS thread limits seen inside the task (threadpoolctl)."""
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS)
    from threadpoolctl import threadpool_info

    return {"threads": sorted({p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"})}


CONFIGS = grid(scale=[1.0, 10.0], shift=[0, 1, 2], tag=["a"])


def expected(config, seed_index, root):
    rng = np.random.default_rng(np.random.SeedSequence(root).spawn(seed_index + 1)[seed_index])
    return (config["scale"] * rng.standard_normal(3) + config["shift"]).tolist()


def test_grid_is_cartesian_last_axis_fastest():
    g = grid(a=[1, 2], b=["x", "y", "z"])
    assert g == [{"a": a, "b": b} for a in (1, 2) for b in ("x", "y", "z")]


def test_grid_rejects_empty_axis():
    with pytest.raises(ValueError, match="axis 'b' is empty"):
        grid(a=[1], b=[])


def test_task_seeds_are_the_spawned_children():
    """Task (c, s) uses exactly SeedSequence(root).spawn(n)[s] (common random numbers)."""
    tasks = make_tasks(CONFIGS, seeds=4, root_seed=123)
    children = np.random.SeedSequence(123).spawn(4)
    for t in tasks:
        a = t.rng().standard_normal(5)
        b = np.random.default_rng(children[t.seed_index]).standard_normal(5)
        np.testing.assert_array_equal(a, b)
    assert len({t.task_id for t in tasks}) == len(tasks) == 24


def test_per_task_scheme_gives_distinct_streams():
    tasks = make_tasks(CONFIGS, seeds=2, root_seed=1, seed_scheme="per_task")
    draws = {tuple(t.rng().integers(0, 2**62, size=2)) for t in tasks}
    assert len(draws) == len(tasks)


def test_task_id_is_stable_and_sensitive():
    a = sweep.task_id({"x": 1, "y": 2.5}, 0, root_seed=0)
    assert a == sweep.task_id({"y": 2.5, "x": 1}, 0, root_seed=0)  # key order does not matter
    assert a != sweep.task_id({"x": 1, "y": 2.5}, 1, root_seed=0)
    assert a != sweep.task_id({"x": 1, "y": 2.5}, 0, root_seed=1)
    assert a != sweep.task_id({"x": 1, "y": 2.6}, 0, root_seed=0)


def test_make_tasks_rejects_duplicate_configs():
    with pytest.raises(ValueError, match="identical"):
        make_tasks([{"a": 1}, {"a": 1}], seeds=1, root_seed=0)


def test_make_tasks_rejects_bad_seeds_and_scheme():
    with pytest.raises(ValueError, match="seeds must be >= 1"):
        make_tasks([{"a": 1}], seeds=0, root_seed=0)
    with pytest.raises(ValueError, match="root_seed"):
        make_tasks([{"a": 1}], seeds=1, root_seed=-1)
    with pytest.raises(ValueError, match="seed_scheme"):
        make_tasks([{"a": 1}], seeds=1, root_seed=0, seed_scheme="nope")


def test_non_json_config_is_rejected():
    with pytest.raises(ValueError, match="not JSON-serializable"):
        make_tasks([{"a": object()}], seeds=1, root_seed=0)


def test_serial_results_match_closed_form(tmp_path):
    res = run_sweep(
        noisy_task, CONFIGS, seeds=3, root_seed=7, out=tmp_path, executor="serial", progress=False
    )
    for t, r in zip(res.tasks, res.results(), strict=True):
        assert r["value"] == expected(t.config, t.seed_index, 7)
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert len(lines) == 18
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["root_seed"] == 7 and manifest["configs"] == CONFIGS
    assert manifest["task_ids"] == [t.task_id for t in res.tasks]
    assert manifest["provenance"]["versions"]["numpy"] == np.__version__


@pytest.mark.slow
def test_process_pool_equals_serial(tmp_path):
    serial = run_sweep(noisy_task, CONFIGS, seeds=2, root_seed=3, executor="serial", progress=False)
    pool = run_sweep(noisy_task, CONFIGS, seeds=2, root_seed=3, out=tmp_path, max_workers=2, progress=False)
    assert pool.results() == serial.results()
    assert sorted(pool.ran) == sorted(t.task_id for t in pool.tasks)
    threads = run_sweep(blas_threads_task, CONFIGS[:2], max_workers=2, progress=False).results()
    assert [r["threads"] for r in threads] == [[1], [1]]


def test_resume_after_crash_reruns_only_missing(tmp_path):
    """A task raises: the finished tasks are saved; the rerun runs only the rest."""
    with pytest.raises(SweepError, match="failed: RuntimeError: boom") as info:
        run_sweep(
            failing_after_task, CONFIGS, seeds=2, root_seed=5, out=tmp_path, executor="serial", progress=False
        )
    assert info.value.task.config["shift"] == 2
    saved = read_results(tmp_path / "results.jsonl")
    ok_before = {k for k, v in saved.items() if v["status"] == "ok"}
    assert len(ok_before) == 4  # (scale 1: shift 0, 1) x 2 seeds ran before the crash
    # rerun with the failure fixed: same function name, so the same task ids
    fixed = [dict(c, fail=False) if c["shift"] == 2 else c for c in CONFIGS]
    res = run_sweep(
        failing_after_task, fixed, seeds=2, root_seed=5, out=tmp_path, executor="serial", progress=False
    )
    ran_configs = [r["config"] for r in res.records if r["task_id"] in set(res.ran)]
    assert not set(res.ran) & ok_before
    assert len(res.ran) == 12 - 4 and all(c in fixed for c in ran_configs)
    for t, r in zip(res.tasks, res.results(), strict=True):
        assert r["value"] == expected(t.config, t.seed_index, 5)


def test_resume_after_truncated_file(tmp_path):
    """Cut the results file in the middle of a line: the partial task is rerun, the rest is not."""
    full = run_sweep(
        noisy_task, CONFIGS, seeds=2, root_seed=9, out=tmp_path, executor="serial", progress=False
    )
    path = tmp_path / "results.jsonl"
    data = path.read_bytes()
    lines = data.splitlines(keepends=True)
    keep = b"".join(lines[:5]) + lines[5][: len(lines[5]) // 2]  # 5 whole lines + half a line
    path.write_bytes(keep)
    again = run_sweep(
        noisy_task, CONFIGS, seeds=2, root_seed=9, out=tmp_path, executor="serial", progress=False
    )
    assert len(again.ran) == 12 - 5
    assert again.results() == full.results()
    # the file is whole again: every line parses and every task appears once
    recs = [json.loads(x) for x in path.read_text().splitlines()]
    assert sorted(r["task_id"] for r in recs) == sorted(t.task_id for t in full.tasks)


def test_record_mode_keeps_going_and_retries_failures(tmp_path):
    def sweep():
        return run_sweep(
            failing_after_task,
            CONFIGS,
            seeds=1,
            root_seed=0,
            out=tmp_path,
            executor="serial",
            on_error="record",
            progress=False,
        )

    res = sweep()
    assert [r is None for r in res.results()] == [c["shift"] == 2 for c in CONFIGS]
    assert len(res.errors) == 2 and "boom" in res.errors[0]["error"]
    again = sweep()
    assert len(again.ran) == 2  # only the failed tasks are retried


def test_corrupt_middle_line_is_an_error(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text('{"task_id": "a"}\nnot json\n{"task_id": "b"}\n')
    with pytest.raises(ValueError, match="line 2 is not valid JSON"):
        read_results(path)


def test_bad_on_error_and_executor():
    with pytest.raises(ValueError, match="on_error"):
        run_sweep(noisy_task, CONFIGS, on_error="ignore")
    with pytest.raises(ValueError, match="executor"):
        run_sweep(noisy_task, CONFIGS, executor="threads")


def test_to_jsonable_converts_nan_and_arrays():
    out = sweep.to_jsonable({"a": np.array([1.0, np.nan]), "b": (np.int64(3), np.float32(np.inf)), "c": True})
    assert out == {"a": [1.0, None], "b": [3, None], "c": True}
    with pytest.raises(TypeError, match="cannot convert"):
        sweep.to_jsonable({"x": object()})


@pytest.mark.slow
def test_dask_local_cluster_equals_local_run(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = run_sweep(noisy_task, CONFIGS, seeds=2, root_seed=11, executor="serial", progress=False)
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        res = run_sweep(
            noisy_task, CONFIGS, seeds=2, root_seed=11, out=tmp_path, scheduler=client, progress=False
        )
        assert res.results() == local.results()
        # resume on the cluster: nothing left to run
        again = run_sweep(
            noisy_task, CONFIGS, seeds=2, root_seed=11, out=tmp_path, scheduler=client, progress=False
        )
        assert again.ran == () and again.results() == local.results()


def test_compact_results_keeps_one_record_per_current_task(tmp_path):
    """Two runs of an old grid and a duplicate line: compaction keeps the current grid's tasks once."""
    run_sweep(noisy_task, CONFIGS[:2], seeds=1, root_seed=1, out=tmp_path, executor="serial", progress=False)
    res = run_sweep(
        noisy_task, CONFIGS[1:], seeds=1, root_seed=1, out=tmp_path, executor="serial", progress=False
    )
    path = tmp_path / "results.jsonl"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines + lines[-1:]) + "\n")  # a duplicate of the last record
    assert sweep.compact_results(tmp_path) == 2  # the old-grid task and the duplicate
    recs = [json.loads(x) for x in path.read_text().splitlines()]
    assert [r["task_id"] for r in recs] == [t.task_id for t in res.tasks]
    again = run_sweep(
        noisy_task, CONFIGS[1:], seeds=1, root_seed=1, out=tmp_path, executor="serial", progress=False
    )
    assert again.ran == () and again.results() == res.results()
