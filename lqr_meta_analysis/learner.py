"""The meta-learner, Algorithm 3 of the paper, with exact reference trainers beside it.

Algorithm 3 iterates ``K_{n+1} = K_n - alpha grad_hat L(K_n)`` with the Algorithm 2 estimate.
The paper prints the loop condition as ``while ||grad_hat L(K)|| <= epsilon``, which would stop
at once (or never start) for any sensible ``epsilon``; we implement the evident intent,
**``while ||grad_hat L(K_n)|| > epsilon``** (and at most ``iterations`` iterations).

Methods (``TrainConfig.method``), all on one interface:

``zo``       Algorithm 2, one-point, model-free (only rollouts decide the iterates);
``zo2``      Algorithm 2 with the two-point (antithetic) estimators;
``maml``     exact meta-gradient :func:`~lqr_meta_analysis.maml.meta_gradient`;
``fomaml``   exact first-order MAML (Hessian term dropped);
``baseline`` exact gradient descent on ``sum_i p_i J_i(K)`` (no adaptation);
``authors``  the update of the authors' public code (clipped perturbed-point ZO gradients of
             two sampled systems, :func:`~lqr_meta_analysis.estimators.estimate_authors_direction`).

Reliability: before accepting ``K_{n+1}`` the ZO methods run a *model-free* stability probe
(:func:`probe_stability`: rollouts only). If it flags a system, ``on_divergence="backtrack"``
halves the step (up to ``max_backtracks`` times, then stops) and ``"stop"`` stops at once; the
reason is in :attr:`TrainResult.stop_reason` / ``message``. The exact methods check
``rho(A_i - B_i K) < 1`` (they are model-based anyway).

Every iteration records exact diagnostics (never used by the ZO iterates); see
:data:`HISTORY_FIELDS`.

Reproducibility: iteration ``n`` draws from ``SeedSequence(seed, spawn_key=(n,))`` only, so a
run resumed from a checkpoint reaches the same ``K`` bit for bit.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _atomic
from ._linalg import spectral_radius_of
from ._validation import as_gain
from .config import MODEL_FREE_METHODS, TrainConfig
from .errors import NotStabilizingError, ValidationError
from .estimators import estimate_authors_direction, estimate_meta_gradient
from .lqr import _hvp, evaluate
from .maml import optimal_costs
from .simulate import rollout_costs
from .systems import LQRSystem, SystemSet, as_system_set

__all__ = [
    "HISTORY_FIELDS",
    "TrainConfig",
    "TrainResult",
    "StabilityProbe",
    "initial_gain",
    "exact_diagnostics",
    "probe_stability",
    "train",
    "run_summary",
    "evaluate_adaptation",
]

CHECKPOINT_FORMAT = "lqr-meta/checkpoint"
SUMMARY_FORMAT = "lqr-meta/train-summary"

#: Keys of each history row (one per iteration, describing the iterate ``K_n`` and the step).
HISTORY_FIELDS = (
    "iteration",  # n
    "cost_ratio",  # sum p_i (J_i(K_n) - J_i*) / sum p_i J_i*  (paper's metric)
    "adapted_cost_ratio",  # same at K_n - eta grad J_i(K_n) (one exact adaptation step)
    "meta_objective",  # L(K_n) = sum p_i J_i(K_n - eta grad J_i(K_n))
    "grad_norm",  # ||direction used|| (estimated for zo/zo2)
    "exact_grad_norm",  # ||grad L(K_n)|| (exact)
    "cosine",  # cos(direction, exact grad L)
    "max_rho",  # max_i rho(A_i - B_i K_n)
    "step_size",  # alpha actually used (after backtracking), 0 if no step
    "backtracks",
    "rollouts",  # rollouts this iteration (estimator + probes)
    "diverged",  # diverged rollouts inside the estimator
    "seconds",  # wall time of the iteration (estimate + probe + step), diagnostics excluded
    "diagnostic_seconds",  # wall time of the exact diagnostics of the row
)


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def initial_gain(systems: SystemSet, K0: ArrayLike | None = None) -> NDArray[np.float64]:
    """``K0`` if given (checked to stabilize every system), else ``0`` when every system is
    open-loop stable.

    Raises
    ------
    NotStabilizingError
        If ``K0`` does not stabilize some system, or ``K0`` is None and some ``A_i`` is unstable
        (the message says to pass a gain or run ``lqr-meta check``).
    """
    S = systems
    if K0 is not None:
        K = as_gain(K0, S.k, S.d)
        for s in S:
            rho = spectral_radius_of(s.A - s.B @ K)
            if not rho < 1.0:
                raise NotStabilizingError(
                    f"system {s.label!r}: the initial gain is not stabilizing, "
                    f"rho(A - B K0) = {rho:.6g} >= 1",
                    system=s.name,
                    rho=rho,
                )
        return K
    for s in S:
        rho = spectral_radius_of(s.A)
        if not rho < 1.0:
            raise NotStabilizingError(
                f"system {s.label!r} is open-loop unstable (rho(A) = {rho:.6g}), so K = 0 is not a "
                "feasible start: pass an initial gain (K0 / --gain FILE) or run `lqr-meta check` "
                "to find a common stabilizer",
                system=s.name,
                rho=rho,
            )
    return np.zeros((S.k, S.d))


def exact_diagnostics(
    systems: SystemSet, K: NDArray[np.float64], eta: float, J_star: NDArray[np.float64]
) -> dict[str, Any]:
    """Exact quantities at ``K`` in two Lyapunov evaluations per system.

    Returns a dict with ``cost_ratio``, ``adapted_cost_ratio``, ``meta_objective``,
    ``meta_gradient`` (exact, eq. (refinedgrad)), ``fo_gradient`` (first-order MAML),
    ``mean_gradient`` (``sum_i p_i grad J_i(K)``), ``max_rho``, ``stable`` (all systems, at
    ``K`` and at every adapted gain). Values are NaN where a gain is not stabilizing.
    """
    w = systems.weights
    rho = max(spectral_radius_of(s.A - s.B @ K) for s in systems)
    nan = float("nan")
    out: dict[str, Any] = {
        "max_rho": rho,
        "stable": False,
        "cost_ratio": nan,
        "adapted_cost_ratio": nan,
        "meta_objective": nan,
        "meta_gradient": None,
        "fo_gradient": None,
        "mean_gradient": None,
    }
    if not rho < 1.0:
        return out
    J = np.empty(len(systems))
    Jad = np.empty(len(systems))
    G = np.zeros_like(K)
    Gfo = np.zeros_like(K)
    Gmean = np.zeros_like(K)
    ok = True
    for i, (s, p) in enumerate(zip(systems, w, strict=True)):
        cl = evaluate(s, K)
        J[i] = cl.cost
        Gmean += p * cl.gradient
        try:
            cla = evaluate(s, K - eta * cl.gradient)
        except NotStabilizingError:
            ok = False
            continue
        Jad[i] = cla.cost
        g = cla.gradient
        Gfo += p * g
        G += p * (g - eta * _hvp(cl, g) if eta > 0 else g)
    den = float(w @ J_star)
    out["cost_ratio"] = float(w @ (J - J_star)) / den
    out["mean_gradient"] = Gmean
    if ok:
        out.update(
            stable=True,
            adapted_cost_ratio=float(w @ (Jad - J_star)) / den,
            meta_objective=float(w @ Jad),
            meta_gradient=G,
            fo_gradient=Gfo,
        )
    return out


@dataclass(frozen=True, eq=False)
class StabilityProbe:
    """Result of :func:`probe_stability`: ``stable`` and, per system, the evidence."""

    stable: bool
    flagged: tuple[str, ...]
    growth: tuple[float, ...]
    diverged: tuple[int, ...]
    rollouts: int


def probe_stability(
    systems: SystemSet,
    K: NDArray[np.float64],
    *,
    rollouts: int = 16,
    horizon: int = 200,
    growth_factor: float = 10.0,
    divergence_bound: float = 1e12,
    rng: np.random.Generator | int | None = None,
) -> StabilityProbe:
    """Model-free stability check of ``K`` on every system from rollouts alone.

    A system is flagged when a rollout diverged (stage cost above ``divergence_bound``) or the
    mean stage cost over the second half of the rollouts exceeds ``growth_factor`` times the
    mean over the first half (geometric growth). For a stable closed loop the ratio tends to
    ``<= Tr(Q_K Sigma_K) / Tr(Q_K Sigma_transient)``, close to 1 once mixed; an unstable one
    with ``rho > 1`` grows like ``rho^horizon``. A barely unstable gain
    (``rho^horizon < growth_factor``) is not detectable from rollouts of this length.
    """
    rng = np.random.default_rng(rng)
    flagged, growth, ndiv = [], [], []
    half = horizon // 2
    for s, child in zip(systems, rng.spawn(len(systems)), strict=True):
        out = rollout_costs(
            s,
            np.broadcast_to(K, (rollouts,) + K.shape),
            horizon=horizon,
            rng=child,
            divergence_bound=divergence_bound,
        )
        nd = out.n_diverged
        if nd:
            g = float("inf")
        else:
            second = out.late_costs * (horizon - half)
            first = out.costs * horizon - second
            g = float(np.mean(second) / (horizon - half) / max(float(np.mean(first) / half), 1e-300))
        growth.append(g)
        ndiv.append(nd)
        if nd or not g <= growth_factor:
            flagged.append(s.label)
    return StabilityProbe(not flagged, tuple(flagged), tuple(growth), tuple(ndiv), rollouts * len(systems))


@dataclass(frozen=True, eq=False)
class TrainResult:
    """Result of :func:`train`.

    Attributes
    ----------
    K : ndarray, shape (k, d)
        The final iterate.
    history : list of dict
        One row per iteration with the keys :data:`HISTORY_FIELDS`.
    stop_reason : str
        ``"max_iterations"``, ``"converged"`` (gradient norm <= tolerance) or ``"diverged"``.
    message : str
    iterations : int
        Number of completed iterations (including resumed ones).
    final : dict
        Exact diagnostics at the final ``K`` (JSON-able).
    """

    K: NDArray[np.float64]
    history: list[dict[str, Any]]
    stop_reason: str
    message: str
    iterations: int
    final: dict[str, Any] = field(default_factory=dict)


def _iteration_rng(seed: int, n: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(n,)))


def _direction(
    S: SystemSet,
    K: NDArray[np.float64],
    cfg: TrainConfig,
    rng: np.random.Generator,
    diag: dict[str, Any] | None,
) -> tuple[NDArray[np.float64], int, int, bool]:
    """The update direction of ``cfg.method`` at ``K``: (direction, rollouts, diverged, usable)."""
    if cfg.method == "authors":
        est = estimate_authors_direction(
            S,
            K,
            num_meta_samples=cfg.num_meta_samples,
            num_inner_samples=cfg.num_inner_samples,
            radius=cfg.radius,
            horizon=cfg.horizon,
            clip=cfg.clip or None,
            rng=rng,
            divergence_bound=cfg.divergence_bound,
        )
        return est.gradient, est.rollouts, est.diverged, est.used > 0
    if cfg.method in MODEL_FREE_METHODS:
        est = estimate_meta_gradient(
            S,
            K,
            eta=cfg.eta,
            num_meta_samples=cfg.num_meta_samples,
            num_inner_samples=cfg.num_inner_samples,
            radius=cfg.radius,
            horizon=cfg.horizon,
            batch_size=cfg.batch_size,
            oracle=cfg.oracle,
            two_point=cfg.method == "zo2",
            baseline=cfg.baseline,
            directions=cfg.directions,
            common_noise=cfg.common_noise,
            precision=cfg.precision,
            rng=rng,
            divergence_bound=cfg.divergence_bound,
        )
        return est.gradient, est.rollouts, est.diverged, est.used > 0
    key = {"maml": "meta_gradient", "fomaml": "fo_gradient", "baseline": "mean_gradient"}[cfg.method]
    if diag is None:
        raise AssertionError("exact methods need the diagnostics")  # pragma: no cover
    G = diag[key]
    if G is None:  # an adapted gain K - eta grad J_i(K) is not stabilizing
        return np.zeros_like(K), 0, 0, False
    return G, 0, 0, True


def _check_resume(saved: dict[str, Any], cfg: TrainConfig, path: Path) -> None:
    mine = cfg.to_dict()
    # a field missing from an older checkpoint had its default value then
    theirs = TrainConfig().to_dict() | dict(saved.get("config", {}))
    diff = sorted(k for k in mine if k not in ("iterations", "checkpoint_every") and theirs.get(k) != mine[k])
    if diff:
        raise ValidationError(
            f"{path}: cannot resume, the configuration differs from the checkpoint in {diff} "
            "(only iterations and checkpoint_every may change)"
        )


def _write_run_state(
    out: Path, K: NDArray[np.float64], n: int, history: list[dict[str, Any]], cfg: TrainConfig
) -> None:
    lines = "".join(
        json.dumps({k: _nan_to_none(v) for k, v in row.items()}, allow_nan=False) + "\n" for row in history
    )
    _atomic.write_text(out / "history.jsonl", lines)
    _atomic.write_json(
        out / "checkpoint.json",
        {
            "format": CHECKPOINT_FORMAT,
            "version": 1,
            "iteration": n,
            "K": K.tolist(),
            "config": cfg.to_dict(),
        },
    )


def train(
    systems: SystemSet | LQRSystem | list[LQRSystem],
    config: TrainConfig | None = None,
    *,
    K0: ArrayLike | None = None,
    out_dir: str | Path | None = None,
    resume: bool = False,
    progress: bool | None = None,
    callback: Callable[[dict[str, Any]], None] | None = None,
    command: str | None = None,
    inputs: dict[str, Any] | None = None,
) -> TrainResult:
    """Run Algorithm 3 (or a reference method) on ``systems``.

    Parameters
    ----------
    systems : SystemSet, LQRSystem or list
    config : TrainConfig, optional
        Default: the paper's hyperparameters.
    K0 : array_like, optional
        Initial gain; default ``0`` when every system is open-loop stable
        (:func:`initial_gain`).
    out_dir : path, optional
        Run folder: ``config.toml``, ``config.json``, ``history.jsonl`` and ``checkpoint.json``
        (every ``checkpoint_every`` iterations and at the end), ``final_gain.json`` and
        ``summary.json`` (:data:`SUMMARY_FORMAT`). All writes are atomic.
    resume : bool
        Continue from ``out_dir/checkpoint.json`` (config must match except ``iterations`` /
        ``checkpoint_every``); the final ``K`` equals that of an uninterrupted run bit for bit.
    progress : bool, optional
        Show a tqdm bar with rate and ETA; default: only when stderr is a TTY.
    callback : callable, optional
        Called with each history row.
    command : str, optional
        Command line recorded in ``summary.json`` provenance (default: ``sys.argv``).
    inputs : dict, optional
        Facts about the inputs (file name, hash) recorded in ``summary.json`` provenance.

    Returns
    -------
    TrainResult

    Raises
    ------
    NotStabilizingError
        If the initial gain is not feasible (see :func:`initial_gain`).
    FileNotFoundError
        If ``resume`` and there is no checkpoint.

    References
    ----------
    Algorithm 3 (loop condition corrected, see the module docstring), Algorithm 2.
    """
    t_start = time.perf_counter()
    S = as_system_set(systems)
    cfg = config if config is not None else TrainConfig()
    out = Path(out_dir) if out_dir is not None else None
    J_star = optimal_costs(S)
    history: list[dict[str, Any]] = []
    start = 0
    if resume:
        if out is None:
            raise ValidationError("resume=True needs out_dir")
        ck_path = out / "checkpoint.json"
        saved = json.loads(ck_path.read_text(encoding="utf-8"))
        if saved.get("format") != CHECKPOINT_FORMAT:
            raise ValidationError(f"{ck_path}: not a {CHECKPOINT_FORMAT} file")
        _check_resume(saved, cfg, ck_path)
        start = int(saved["iteration"])
        K = as_gain(saved["K"], S.k, S.d)
        hist_path = out / "history.jsonl"
        if hist_path.exists():
            rows = [json.loads(line) for line in hist_path.read_text(encoding="utf-8").splitlines() if line]
            history = [r for r in rows if r["iteration"] < start]
    else:
        K = initial_gain(S, K0)
    if out is not None:
        _atomic.write_text(out / "config.toml", cfg.to_toml())
        _atomic.write_json(out / "config.json", cfg.to_dict())
    show = sys.stderr.isatty() if progress is None else progress
    from tqdm import tqdm

    bar = tqdm(
        total=cfg.iterations,
        initial=min(start, cfg.iterations),
        disable=not show,
        desc=f"lqr-meta train ({cfg.method})",
        unit="it",
        dynamic_ncols=True,
    )
    stop_reason, message = "max_iterations", f"reached the maximum of {cfg.iterations} iterations"
    n = start
    try:
        while n < cfg.iterations:
            need_exact = cfg.record_exact or cfg.method not in MODEL_FREE_METHODS
            t_diag = time.perf_counter()
            diag = exact_diagnostics(S, K, cfg.eta, J_star) if need_exact else None
            t_diag = time.perf_counter() - t_diag
            t0 = time.perf_counter()
            rng = _iteration_rng(cfg.seed, n)
            rng_est, rng_probe = rng.spawn(2)
            G, rollouts, ndiv, usable = _direction(S, K, cfg, rng_est, diag)
            gnorm = float(np.linalg.norm(G))
            row: dict[str, Any] = {"iteration": n}
            if diag is not None:
                Gx = diag["meta_gradient"]
                xnorm = float(np.linalg.norm(Gx)) if Gx is not None else float("nan")
                cos = (
                    float(np.sum(G * Gx) / (gnorm * xnorm))
                    if Gx is not None and gnorm * xnorm > 0
                    else float("nan")
                )
                row.update(
                    cost_ratio=diag["cost_ratio"],
                    adapted_cost_ratio=diag["adapted_cost_ratio"],
                    meta_objective=diag["meta_objective"],
                    exact_grad_norm=xnorm,
                    cosine=cos,
                    max_rho=diag["max_rho"],
                )
            else:
                row.update(
                    cost_ratio=None,
                    adapted_cost_ratio=None,
                    meta_objective=None,
                    exact_grad_norm=None,
                    cosine=None,
                    max_rho=None,
                )
            row["grad_norm"] = gnorm
            step, backtracks = 0.0, 0
            if not usable:
                stop_reason = "diverged"
                if cfg.method in MODEL_FREE_METHODS:
                    message = (
                        f"iteration {n}: every rollout of the meta-gradient estimate diverged near K_n "
                        f"({ndiv} diverged); K_n is too close to the stability boundary for radius "
                        f"{cfg.radius:g}"
                    )
                else:
                    message = (
                        f"iteration {n}: an adapted gain K_n - eta grad J_i(K_n) is not stabilizing "
                        f"(eta = {cfg.eta:g}); the exact {cfg.method} direction is undefined"
                    )
            elif not gnorm > cfg.tolerance:  # Algorithm 3: while ||grad|| > epsilon
                stop_reason = "converged"
                message = f"gradient norm {gnorm:.3g} <= tolerance {cfg.tolerance:g} at iteration {n}"
            else:
                a = cfg.alpha
                K_new = None
                for attempt in range(cfg.max_backtracks + 1):
                    cand = K - a * G
                    if cfg.method in MODEL_FREE_METHODS:
                        pr = probe_stability(
                            S,
                            cand,
                            rollouts=cfg.probe_rollouts,
                            horizon=cfg.probe_horizon,
                            growth_factor=cfg.growth_factor,
                            divergence_bound=cfg.divergence_bound,
                            rng=rng_probe.spawn(1)[0],
                        )
                        rollouts += pr.rollouts
                        ok, who = pr.stable, ", ".join(pr.flagged)
                    else:
                        bad = [s.label for s in S if not spectral_radius_of(s.A - s.B @ cand) < 1.0]
                        ok, who = not bad, ", ".join(bad)
                    if ok:
                        K_new = cand
                        break
                    if cfg.on_divergence == "stop" or attempt == cfg.max_backtracks:
                        stop_reason = "diverged"
                        how = (
                            "on_divergence='stop'"
                            if cfg.on_divergence == "stop"
                            else f"after {attempt} step halvings"
                        )
                        message = (
                            f"iteration {n}: the step K - {a:.3g} grad destabilizes system(s) {who} "
                            f"(detected {'from rollouts' if cfg.method in ('zo', 'zo2') else 'exactly'}); "
                            f"stopped {how}; K is the last stable iterate"
                        )
                        break
                    a *= 0.5
                    backtracks += 1
                if K_new is not None:
                    K = K_new
                    step = a
            row.update(
                step_size=step,
                backtracks=backtracks,
                rollouts=rollouts,
                diverged=ndiv,
                seconds=time.perf_counter() - t0,
                diagnostic_seconds=t_diag,
            )
            history.append(row)
            if callback is not None:
                callback(row)
            if step > 0:
                n += 1
                bar.update(1)
                if row.get("cost_ratio") is not None and math.isfinite(row["cost_ratio"]):
                    bar.set_postfix(ratio=f"{row['cost_ratio']:.4g}", grad=f"{gnorm:.3g}", refresh=False)
                if out is not None and n % cfg.checkpoint_every == 0:
                    _write_run_state(out, K, n, history, cfg)
            else:
                break
    finally:
        bar.close()
    final = exact_diagnostics(S, K, cfg.eta, J_star)
    final_json = {k: (v.tolist() if isinstance(v, np.ndarray) else _nan_to_none(v)) for k, v in final.items()}
    result = TrainResult(
        K=K, history=history, stop_reason=stop_reason, message=message, iterations=n, final=final_json
    )
    if out is not None:
        _write_run_state(out, K, n, history, cfg)
        from .io import save_gain

        save_gain(K, out / "final_gain.json", name=f"{cfg.method} after {n} iterations")
        _atomic.write_json(
            out / "summary.json",
            run_summary(S, cfg, result, time.perf_counter() - t_start, command=command, inputs=inputs),
        )
    return result


def _simulator_info() -> dict[str, Any]:
    from . import _kernels
    from .provenance import versions

    info: dict[str, Any] = {"backend": "numba" if _kernels.HAVE_NUMBA else "numpy"}
    info["numba"] = versions(["numba"]).get("numba")
    if _kernels.HAVE_NUMBA:
        import numba

        info["threads"] = numba.get_num_threads()
    return info


def run_summary(
    systems: SystemSet,
    cfg: TrainConfig,
    result: TrainResult,
    seconds: float,
    *,
    command: str | None = None,
    inputs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``summary.json`` document of a run (JSON-able; NaN written as None)."""
    from .provenance import collect, sha256_systems

    hist = result.history
    first = hist[0] if hist else {}
    keys = ("cost_ratio", "adapted_cost_ratio", "meta_objective", "exact_grad_norm", "max_rho")
    fin = result.final
    G = fin.get("meta_gradient")
    final = {
        k: fin.get(k) for k in ("cost_ratio", "adapted_cost_ratio", "meta_objective", "max_rho", "stable")
    }
    final["exact_grad_norm"] = float(np.linalg.norm(G)) if G is not None else None
    facts = {"sha256_canonical": sha256_systems(systems), "seed": cfg.seed} | dict(inputs or {})
    return {
        "format": SUMMARY_FORMAT,
        "version": 1,
        "method": cfg.method,
        "stop_reason": result.stop_reason,
        "message": result.message,
        "iterations": result.iterations,
        "seconds": seconds,
        "rollouts": int(sum(r.get("rollouts", 0) for r in hist)),
        "initial": {k: _nan_to_none(first.get(k)) for k in keys},
        "final": final,
        "systems": systems.name,
        "n_systems": len(systems),
        "d": systems.d,
        "k": systems.k,
        "final_gain": "final_gain.json",
        "config": cfg.to_dict(),
        "simulator": _simulator_info(),
        "provenance": collect(command=command, inputs=facts),
    }


def evaluate_adaptation(
    systems: SystemSet | LQRSystem | list[LQRSystem],
    K: ArrayLike,
    *,
    eta: float,
    steps: tuple[int, ...] = (0, 1, 3),
) -> dict[str, Any]:
    """Cost after ``0, 1, ...`` exact adaptation steps ``K <- K - eta grad J_i(K)`` per system.

    For held-out systems (e.g. drawn from the same generator): how well a meta-learned ``K``
    adapts. Returns ``{"steps": [...], "eta": eta, "J_star": [...], "per_system": {name:
    {"cost": [...], "ratio": [...]}}, "cost_ratio": [...]}`` where ``ratio`` is
    ``(J_i - J_i*) / J_i*`` and ``cost_ratio`` the paper's pooled ratio
    ``sum_i p_i (J_i - J_i*) / sum_i p_i J_i*`` after each number of steps. An adapted gain that
    is not stabilizing gives ``inf`` for that system and later steps (convert before writing
    JSON).
    """
    S = as_system_set(systems)
    K = as_gain(K, S.k, S.d)
    eta = float(eta)
    steps = tuple(sorted({int(s) for s in steps}))
    if not steps or steps[0] < 0:
        raise ValueError(f"steps must be nonnegative integers, got {steps!r}")
    J_star = optimal_costs(S)
    table = np.full((len(S), len(steps)), np.inf)
    for i, s in enumerate(S):
        Ki = K.copy()
        done = 0
        for j, target in enumerate(steps):
            try:
                while done < target:
                    Ki = Ki - eta * evaluate(s, Ki).gradient
                    done += 1
                table[i, j] = evaluate(s, Ki).cost
            except NotStabilizingError:
                break
    w = S.weights
    with np.errstate(invalid="ignore"):
        pooled = (w @ (table - J_star[:, None])) / (w @ J_star)
    return {
        "steps": list(steps),
        "eta": eta,
        "J_star": J_star.tolist(),
        "per_system": {
            s.label: {"cost": table[i].tolist(), "ratio": ((table[i] - J_star[i]) / J_star[i]).tolist()}
            for i, s in enumerate(S)
        },
        "cost_ratio": pooled.tolist(),
    }
