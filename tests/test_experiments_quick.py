"""Every experiment's ``--quick`` run, in-process, with its JSON checked against the package.

Each test runs ``main(["--quick", "--out", tmp])`` and recomputes a few plotted numbers from the
package (exact meta-gradients, certificates re-verified in numpy, adapted costs), so a script
that plots something other than what it claims fails here. All quick runs together take about
a minute or two on 2 cores (they are marked slow; they still run in CI).
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.append(str(REPO))  # for `experiments` only: the installed lqr_meta_analysis stays first

pytestmark = pytest.mark.slow

RTOL = 1e-9  # numbers recomputed by the same package calls agree to rounding


def run(name: str, tmp_path: Path, seed: int = 0) -> dict:
    mod = importlib.import_module(f"experiments.{name}")
    assert mod.main(["--quick", "--out", str(tmp_path), "--seed", str(seed)]) == 0
    png, js = tmp_path / f"{name}.png", tmp_path / f"{name}.json"
    assert png.stat().st_size > 10_000  # a real image, not an empty canvas
    rec = json.loads(js.read_text())
    assert rec["format"] == "lqr-meta/figure" and rec["figure"] == name and rec["quick"] is True
    assert rec["seeds"]["root_seed"] == seed
    prov = rec["provenance"]
    assert prov["versions"]["numpy"] == np.__version__
    assert "git_revision" in prov and prov["command"].startswith(f"python experiments/{name}.py")
    return rec


def task_rng(mod, config: dict, *, seed_index: int = 0, root_seed: int = 0, scheme: str = "common"):
    """The generator the sweep gave the task (same derivation as lqr_meta_analysis.sweep)."""
    from lqr_meta_analysis.sweep import make_tasks

    (t,) = [
        t
        for t in make_tasks([config], seeds=seed_index + 1, root_seed=root_seed, seed_scheme=scheme)
        if t.seed_index == seed_index
    ]
    return t.rng()


def test_bias_variance_matches_exact_meta_gradient(tmp_path):
    from experiments import fig_bias_variance as mod
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.learning.estimators import estimate_meta_gradient
    from lqr_meta_analysis.maml import meta_gradient

    rec = run("fig_bias_variance", tmp_path)
    cfg, data = rec["config"], rec["data"]
    S = examples.load(cfg["systems"])
    G = meta_gradient(S, np.zeros((S.k, S.d)), cfg["eta"])
    np.testing.assert_allclose(data["exact_meta_gradient"], G.ravel(), rtol=RTOL)
    for row in data["rows"]:
        X = np.array(row["samples"])
        assert X.shape == (cfg["n_rep"], S.k * S.d)
        bias = np.linalg.norm(X.mean(axis=0) - G.ravel()) / np.linalg.norm(G)
        assert row["rel_bias"] == pytest.approx(bias, rel=RTOL)
    # one sample re-drawn with the task's own seed: the stored estimate is the package's
    row = data["rows"][0]
    config = {
        k: row[k]
        for k in (
            "systems",
            "eta",
            "num_meta_samples",
            "num_inner_samples",
            "radius",
            "horizon",
            "oracle",
            "varied",
        )
    }
    est = estimate_meta_gradient(
        S,
        np.zeros((S.k, S.d)),
        eta=row["eta"],
        num_meta_samples=row["num_meta_samples"],
        num_inner_samples=row["num_inner_samples"],
        radius=row["radius"],
        horizon=row["horizon"],
        oracle=row["oracle"],
        rng=task_rng(mod, config),
    )
    np.testing.assert_allclose(row["samples"][0], est.gradient.ravel(), rtol=RTOL)
    # the ergodic oracle has no rollout noise: its spread is below that of the rollout oracle
    by = {(r["varied"], r[r["varied"]], r["oracle"]): r for r in data["rows"]}
    key = ("radius", cfg["base"]["radius"])
    assert by[(*key, "ergodic")]["rel_std"] < by[(*key, "rollout")]["rel_std"]


def test_phase_diagram_fractions_and_witnesses(tmp_path):
    from experiments import fig_phase_diagram as mod
    from lqr_meta_analysis.certify.stabilizer import certify_common_stabilizer, verify_common_stabilizer

    rec = run("fig_phase_diagram", tmp_path)
    cfg, data = rec["config"], rec["data"]
    assert len(data["cells"]) == len(cfg["dims"]) * len(cfg["spreads"])
    for cell in data["cells"]:
        assert sum(cell["counts"].values()) == cfg["n_sets"]
        # every refutation was re-checked from the data alone, and passed
        assert len(cell["refutations_rechecked"]) == cell["counts"]["refuted"]
        assert all(r["ok"] for r in cell["refutations_rechecked"])
        assert len(cell["seconds"]) == cfg["n_sets"]
        # every decided set of the quick grid is proved by the exact step (standalone checker)
        assert cell["proved_exactly"] == cell["counts"]["certified"] + cell["counts"]["refuted"]
        i, j = cfg["dims"].index([cell["d"], cell["k"]]), cfg["spreads"].index(cell["spread"])
        for v, n in cell["counts"].items():
            assert data["fractions"][v][i][j] == pytest.approx(n / cfg["n_sets"])
    # rebuild the first set of a certified and of a refuted cell from the task's seed, recertify,
    # and recheck the witness in numpy (or that a refutation certificate is present)
    seen = set()
    for cell in data["cells"]:
        status = max(cell["counts"], key=cell["counts"].get)
        if status in seen or cell["counts"][status] != cfg["n_sets"]:
            continue
        seen.add(status)
        config = {
            "d": cell["d"],
            "k": cell["k"],
            "spread": cell["spread"],
            "n_sets": cfg["n_sets"],
            "n_systems": cfg["n_systems"],
            "rho_open": cfg["rho_open"],
        }
        g_set, g_cert = task_rng(mod, config).spawn(cfg["n_sets"])[0].spawn(2)
        S = mod.unstable_similar_set(
            cell["d"], cell["k"], cfg["n_systems"], cell["spread"], cfg["rho_open"], g_set
        )
        assert abs(np.max(np.abs(np.linalg.eigvals(S[0].A))) - cfg["rho_open"]) < 1e-12  # unstable nominal
        # the variants are the paper's N(A0, spread) draws, not rescaled: open-loop unstable here
        assert min(np.max(np.abs(np.linalg.eigvals(s.A))) for s in S) > 1
        cert = certify_common_stabilizer(S, rng=g_cert)
        assert cert.status == status
        if status == "certified":
            check = verify_common_stabilizer(S, cert.K)
            assert check.ok and check.max_rho < 1
            assert cell["max_rho_at_witness"][0] == pytest.approx(check.max_rho, rel=1e-6)
        elif status == "refuted":
            assert cert.refutation is not None
    assert seen == {"certified", "refuted"}  # the quick grid spans both phases


def test_bound_tightness_recomputes_from_package(tmp_path):
    from experiments import fig_bound_tightness as mod
    from lqr_meta_analysis.certify.hessian_bounds import lemma3_check
    from lqr_meta_analysis.generate import similar_systems
    from lqr_meta_analysis.lqr import hessian_norm, optimal_gain

    rec = run("fig_bound_tightness", tmp_path)
    cfg, data = rec["config"], rec["data"]
    rows = data["rows"]
    assert len(rows) == 2 * cfg["systems_per_dim"] * len(cfg["dims"])
    d, k = cfg["dims"][0]
    config = {"d": d, "k": k, "systems_per_dim": cfg["systems_per_dim"], "spread": cfg["spread"]}
    S = similar_systems(
        d,
        k,
        cfg["systems_per_dim"],
        spread=cfg["spread"],
        include_nominal=False,
        rng=task_rng(mod, config, scheme="per_task"),
    )
    s = S[0]
    K = optimal_gain(s)[0]
    (row,) = [r for r in rows if r["system"] == s.label and r["at"] == "K*" and r["d"] == d]
    assert row["lemma3"]["exact"] == pytest.approx(hessian_norm(s, K), rel=1e-8)
    assert row["lemma3"]["ratio"] == pytest.approx(lemma3_check(s, K).ratio, rel=RTOL)
    # the plotted ratios are the rows' ratios
    assert data["lemma3_exact_over_bound"]["bound"] == [r["lemma3"]["ratio"] for r in rows]
    n_viol = sum(1 for r in rows if r["lemma3"]["holds"] is False)
    assert data["lemma3_violations"].get("bound", 0) == n_viol


#: Time budget (s) of the exact meta-gradient descents inside the quick runs: the tests check
#: that the plotted numbers are the package's values at the gains found, not how far they got.
TEST_BUDGET = 0.3


def test_fig1_curves_are_the_package_cost_ratios(tmp_path, monkeypatch):
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify import stationary
    from lqr_meta_analysis.maml import average_cost_ratio

    descent = stationary.check_stationary_point
    monkeypatch.setattr(
        stationary,
        "check_stationary_point",
        lambda *a, time_budget, **kw: descent(*a, time_budget=min(time_budget, TEST_BUDGET), **kw),
    )
    rec = run("fig1_learning_curves", tmp_path)
    cfg, curves = rec["config"], rec["data"]["curves"]
    assert sorted((c["config"]["systems"], c["config"]["alpha"]) for c in curves.values()) == sorted(
        (c[0], c[1]) for c in cfg["cases"]
    )
    for cur in curves.values():
        name = cur["config"]["systems"]
        S = examples.load(name)
        runs = cur["runs"]
        assert len(runs) == cfg["seeds"]
        for r in runs:
            # K_0 = 0 and the final gain: the plotted ends are the exact metric of those gains
            assert r["cost_ratio"][0] == pytest.approx(average_cost_ratio(S, np.zeros((S.k, S.d))), rel=RTOL)
            assert r["cost_ratio"][-1] == pytest.approx(
                average_cost_ratio(S, np.array(r["K_final"])), rel=RTOL
            )
            assert len(r["cost_ratio"]) == r["iterations"] + 1
        # the plotted median is the median over seeds, index by index
        n0 = min(len(r["cost_ratio"]) for r in runs)
        for j in range(n0):
            assert cur["q50"][j] == pytest.approx(np.median([r["cost_ratio"][j] for r in runs]), rel=RTOL)
        floor = rec["data"]["exact_maml_floor"][name]
        assert floor["cost_ratio"] == pytest.approx(average_cost_ratio(S, np.array(floor["K"])), rel=RTOL)


def test_estimators_exact_methods_reproduce_and_count_no_rollouts(tmp_path):
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.learning.trainer import TrainConfig, train

    rec = run("fig_estimators", tmp_path)
    cfg, series = rec["config"], rec["data"]["series"]
    assert set(series) == {"zo", "zo2", "maml", "fomaml", "baseline"}
    S = examples.load(cfg["systems"])
    r = series["maml"]["runs"][0]
    again = train(
        S,
        TrainConfig(
            method="maml",
            iterations=cfg["iterations"],
            alpha=cfg["alpha"],
            eta=cfg["eta"],
            seed=r["train_seed"],
        ),
        progress=False,
    )
    np.testing.assert_allclose(r["K_final"], again.K, rtol=RTOL, atol=1e-15)
    for m in ("maml", "fomaml", "baseline"):
        assert all(x == 0 for run_ in series[m]["cum_rollouts"] for x in run_)
    for m in ("zo", "zo2"):
        for run_, n in zip(series[m]["runs"], series[m]["cum_rollouts"], strict=True):
            assert n[-1] == sum(run_["rollouts"]) > 0
    # two-point queries cost more per iteration than one-point (4DM + 2D vs DM + D per system)
    assert series["zo2"]["runs"][0]["rollouts"][0] > series["zo"]["runs"][0]["rollouts"][0]


def test_heldout_recomputes_adaptation(tmp_path, monkeypatch):
    from experiments import fig_heldout as mod
    from lqr_meta_analysis.learning.evaluate import evaluate_adaptation
    from lqr_meta_analysis.maml import meta_gradient
    from lqr_meta_analysis.systems import SystemSet

    monkeypatch.setitem(mod.QUICK, "time_budget", TEST_BUDGET)
    rec = run("fig_heldout", tmp_path)
    cfg, results = rec["config"], rec["data"]["results"]
    for name in cfg["sets"]:
        r = results[name]
        S, H = mod.train_and_heldout(name, cfg["n_heldout"])
        assert len(H) == cfg["n_heldout"] and not set(H.names) & set(S.names)
        K = np.array(r["meta"]["K"])
        ev = evaluate_adaptation(H, K, eta=r["eta"], steps=tuple(cfg["steps"]))
        np.testing.assert_allclose(r["meta"]["heldout"]["cost_ratio"], ev.cost_ratio, rtol=RTOL)
        both = SystemSet([s for s in H if s.label in set(r["heldout_stabilized_by_both"])])
        common = evaluate_adaptation(both, K, eta=r["eta"], steps=tuple(cfg["steps"]))
        np.testing.assert_allclose(r["meta"]["heldout_common"]["cost_ratio"], common.cost_ratio, rtol=RTOL)
        g = np.linalg.norm(meta_gradient(S, K, r["eta"]))
        assert r["meta"]["grad_norm"] == pytest.approx(g, rel=1e-6)
        assert r["eta"] <= r["eta_one_over_L"] * (1 + RTOL)


def test_pendulum_recomputes_linearized_checks(tmp_path):
    """The plotted linearized ratios, closed-loop radii and small-gain margins, recomputed."""
    pytest.importorskip("gymnasium")
    from lqr_meta_analysis import lqr
    from lqr_meta_analysis.examples import pendulum as pd, pendulum_study as st

    rec = run("fig_pendulum", tmp_path)
    data = rec["data"]
    Ks = [np.array(K) for K in data["iterates"]]
    held = [pd.PendulumParams(**p) for p in data["heldout_params"]]
    train = [pd.PendulumParams(**p) for p in data["train_params"]]
    assert held == pd.HELDOUT[: len(held)] and train == pd.TRAIN[: len(train)]
    R = st.linearized_ratios(held, Ks)
    plotted = np.array([[np.inf if v is None else v for v in row] for row in data["curves"]["heldout"]])
    np.testing.assert_allclose(plotted, R, rtol=RTOL)
    K = np.array(data["K_meta"])
    np.testing.assert_array_equal(K, Ks[-1])
    for h, p in zip(data["heldout"], held, strict=True):
        s = pd.linearized(p)
        assert h["rho_lin"]["meta"] == pytest.approx(lqr.spectral_radius(s, K), rel=RTOL)
        np.testing.assert_allclose(h["K_lqr"], lqr.optimal_gain(s)[0], rtol=RTOL)
        idn = h["identification"]
        if idn["hinf"] is not None:
            assert idn["margin"] == pytest.approx(1 - idn["eps"] * idn["hinf"], rel=RTOL)


def test_identify_coverage_counts(tmp_path):
    """Exceedances within the binomial allowance, and the looseness plotted is eps / error >= 1."""
    rec = run("identify_coverage", tmp_path)
    rows = rec["data"]["rows"]
    assert len(rows) == 2 * 2 * len(rec["config"]["designs"])
    for r in rows:
        assert r["exceedances"] <= r["allowance"] and r["median_looseness"] >= 1


def test_estimator_table_recomputes_errors_from_the_package(tmp_path):
    from experiments import fig_estimator_table as mod
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.learning.estimators import estimate_meta_gradient
    from lqr_meta_analysis.maml import meta_gradient

    rec = run("fig_estimator_table", tmp_path)
    keys = ("systems", "eta", "radius", "horizon", "estimator", "budget_n", "alloc", "D", "M")
    for table in rec["data"]["tables"]:
        S = examples.load(table["systems"])
        K = np.zeros((S.k, S.d))
        G = meta_gradient(S, K, table["eta"])
        np.testing.assert_allclose(table["exact_meta_gradient"], G.ravel(), rtol=RTOL)
        assert {r["estimator"] for r in table["rows"]} == set(mod.ESTIMATORS)
        for row in table["rows"]:
            assert len(row["runs"]) == table["seeds"]
            Gr = meta_gradient(S, K, row["eta"]) if row["eta"] != table["eta"] else G
            errs = [
                np.linalg.norm(np.array(r["gradient"]) - Gr.ravel()) / np.linalg.norm(Gr) for r in row["runs"]
            ]
            assert row["rel_error"]["median"] == pytest.approx(np.median(errs), rel=RTOL)
            # the budget is the one-point cost n (n + 1) per system (up to the minimum D = 2)
            assert row["rollouts"] == len(S) * mod.rollouts_per_system(
                mod.ESTIMATORS[row["estimator"]], row["D"], row["M"]
            )
        # one estimate per table re-drawn with the task's own seed
        row = table["rows"][-1]
        est = estimate_meta_gradient(
            S,
            K,
            eta=row["eta"],
            num_meta_samples=row["D"],
            num_inner_samples=row["M"],
            radius=row["radius"],
            horizon=row["horizon"],
            rng=task_rng(mod, {k: row[k] for k in keys}),
            **mod.ESTIMATORS[row["estimator"]],
        )
        np.testing.assert_allclose(row["runs"][0]["gradient"], est.gradient.ravel(), rtol=RTOL)


def test_fig1_20x10_steps_are_certified_and_curves_are_exact_ratios(tmp_path):
    import json

    from experiments import fig1_20x10 as mod
    from lqr_meta_analysis import examples
    from lqr_meta_analysis.certify import safe_step_sizes
    from lqr_meta_analysis.maml import average_cost_ratio

    rec = run("fig1_20x10", tmp_path)
    cfg = rec["config"]
    S = examples.load(cfg["systems"])
    steps = safe_step_sizes(S, np.zeros((S.k, S.d)), eta=cfg["paper_eta"])
    assert cfg["steps"]["alpha"] == pytest.approx(steps.alpha, rel=RTOL)
    assert cfg["steps"]["eta"] == pytest.approx(steps.eta, rel=RTOL)
    zo = cfg["train_configs"]["zo"]
    assert zo["radius"] == pytest.approx(steps.r, rel=RTOL) and zo["baseline"] and zo["common_noise"] > 0
    runs = rec["data"]["curves"]["zo"]["runs"]
    assert len(runs) == cfg["seeds"]
    for r in runs:
        assert r["cost_ratio"][0] == pytest.approx(average_cost_ratio(S, np.zeros((S.k, S.d))), rel=RTOL)
        folder = tmp_path / "runs" / mod.NAME / f"zo-seed{r['seed']}"
        K = np.array(json.loads((folder / "final_gain.json").read_text())["K"])
        assert r["final_cost_ratio"] == pytest.approx(average_cost_ratio(S, K), rel=RTOL)


def test_meta_benefit_rows_are_the_package_adaptation_ratios(tmp_path):
    from experiments.fig_heldout import train_and_heldout
    from experiments.fig_meta_benefit import start_gain
    from lqr_meta_analysis.certify import safe_step_sizes
    from lqr_meta_analysis.learning.evaluate import evaluate_adaptation
    from lqr_meta_analysis.systems import SystemSet

    rec = run("fig_meta_benefit", tmp_path)
    for t in rec["data"]["table"]:
        S, H = train_and_heldout(t["systems"], rec["config"]["n_heldout"])
        K0 = start_gain(S)  # check's recommended start, the same for every seed
        for r in t["runs"]:
            np.testing.assert_array_equal(np.array(r["K0"]), K0)
        rs = safe_step_sizes(S, K0, eta=rec["config"]["paper_eta"])
        if t["eta_choice"] == "half_exact_limit":
            assert t["eta"] == pytest.approx(0.5 * rs.eta_max_at_K, rel=RTOL)
        Hc = SystemSet([s for s in H if s.label in t["heldout_common"]])
        for label, row in t["rows"].items():
            for r, vals in zip(t["runs"], row["per_seed"], strict=True):
                again = evaluate_adaptation(Hc, np.array(r["gains"][label]), eta=t["eta"], steps=t["steps"])
                np.testing.assert_allclose(vals, again.cost_ratio, rtol=RTOL)


def test_data_certificate_bench_decisions_are_the_package_certificates(tmp_path):
    """Fractions and T50 re-derived from the rows; one draw re-run from its task seed gives the same
    decisions; every certified gain stabilizes every true system (spectral radius recomputed)."""
    from experiments import bench_data_certificate as mod
    from lqr_meta_analysis import lqr

    rec = run("bench_data_certificate", tmp_path)
    cfg, data = rec["config"], rec["data"]
    grid = cfg["transitions"]
    for name in cfg["families"]:
        fam = data["families"][name]
        S, _, K0 = mod.family(name)
        np.testing.assert_allclose(fam["K0"], K0, rtol=RTOL)
        assert min(fam["open_loop_rho"]) > 1 and max(fam["closed_loop_rho_K0"]) < 1
        rows = fam["rows"]
        assert len(rows) == len(grid) * cfg["draws"]
        for key, _ in mod.METHODS:
            fr = [np.mean([r[key]["certified"] for r in rows if r["T"] == T]) for T in grid]
            assert fam["fraction"][key] == pytest.approx(fr)
            assert fam["T50"][key] == next((T for T, v in zip(grid, fr, strict=True) if v >= 0.5), None)
            for r in rows:
                if r[key]["certified"]:
                    rho = max(lqr.spectral_radius(s, np.array(r[key]["K"])) for s in S)
                    assert rho == pytest.approx(r[key]["true_rho"], rel=RTOL) and rho < 1
        assert fam["violations"] == []
        assert fam["timing_certify_gain_from_data"]["prove"]["median_seconds"] > 0
        # the ellipsoid decides from fewer transitions than the small-gain test on this family
        assert fam["T50"]["ellipsoid_any"] is not None
        assert fam["T50"]["small_gain"] is None or fam["T50"]["ellipsoid_any"] <= fam["T50"]["small_gain"]
        # re-run the first draw at the largest T from its task seed
        config = {"family": name, "T": grid[-1]}
        config.update({k: cfg[k] for k in ("horizon", "input_noise", "joint_delta")})
        again = mod.task(config, task_rng(mod, config, scheme="per_task"))
        first = next(r for r in rows if r["T"] == grid[-1])
        np.testing.assert_allclose(again["eps"], first["eps"], rtol=RTOL)
        for key, _ in mod.METHODS:
            assert again[key]["certified"] == first[key]["certified"], key


def test_data_coverage_counts_and_gains(tmp_path):
    """Counts re-derived from the per-draw results, within the binomial allowance; the analysed gains
    have the stated true radii (the bad one destabilizes a true system); one draw re-run from its seed."""
    from experiments import data_coverage as mod
    from lqr_meta_analysis import lqr

    rec = run("data_coverage", tmp_path)
    cfg, data = rec["config"], rec["data"]
    S, _ = mod.systems(cfg)
    for label, target in cfg["rho_targets"].items():
        rho = max(lqr.spectral_radius(s, np.array(data["gains"][label])) for s in S)
        assert rho == pytest.approx(target, abs=1e-9)
    results = data["draw_results"]
    assert len(results) == cfg["draws"]
    for row in data["rows"]:
        rs = [r[str(row["delta"])] for r in results]
        assert row["synthesis_certified"] == sum(r["synthesis"]["certified"] for r in rs)
        assert row["analysis"]["bad"]["certified"] == sum(r["analysis"]["bad"]["certified"] for r in rs)
        for key in ("synthesis_destabilizing", "ellipsoid_missed_synthesis_data"):
            assert row[key] <= row["allowance"]
        assert row["ellipsoid_missed_analysis_data"] <= row["allowance"]
        assert row["analysis"]["bad"]["destabilizing_certified"] <= row["allowance"]
        assert 0 < row["synthesis_certified"]  # non-vacuous: the synthesis certifies at this T
        for r in rs:
            if r["synthesis"]["certified"]:
                rho = max(lqr.spectral_radius(s, np.array(r["synthesis"]["K"])) for s in S)
                assert rho == pytest.approx(r["synthesis"]["true_rho"], rel=RTOL)
    config = {k: cfg[k] for k in ("family", "n_tasks", "deltas", "T_synthesis", "T_analysis", "rho_targets",
                                  "horizon", "input_noise")}
    config["gains"] = data["gains"]
    again = mod.task(config, task_rng(mod, config))
    for delta in cfg["deltas"]:
        a, b = again[str(delta)], results[0][str(delta)]
        assert a["synthesis"]["certified"] == b["synthesis"]["certified"]
        assert {k: v["certified"] for k, v in a["analysis"].items()} == {
            k: v["certified"] for k, v in b["analysis"].items()
        }


def test_bench_steps_curves_are_exact_maml_at_the_recommended_steps(tmp_path):
    """bench_steps: each plotted L_n is the exact meta-objective of exact MAML run from the
    witness with the recommended (alpha, eta), and 'decreased every iteration' is what the curve
    shows."""
    from lqr_meta_analysis import examples, maml

    rec = run("bench_steps", tmp_path)
    rows = {r["set"]: r for r in rec["data"]["rows"]}
    row = rows["paper-2x2"]
    S = examples.load("paper-2x2")
    alpha, eta = row["recommended"]["alpha"], row["recommended"]["eta"]
    K = np.array(row["witness_gain"])
    L = []
    for _ in range(5):
        L.append(maml.meta_objective(S, K, eta))
        K = K - alpha * maml.meta_gradient(S, K, eta)
    np.testing.assert_allclose(row["new"]["objective"][:5], L, rtol=RTOL)
    curve = row["new"]["objective"]
    descends = all(b < a for a, b in zip(curve, curve[1:], strict=False))
    assert row["new"]["decreased_every_iteration"] == descends
    assert row["recommended"]["alpha"] < row["recommended"]["alpha_limit"]
