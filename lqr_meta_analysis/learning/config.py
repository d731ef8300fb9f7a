"""Hyperparameters of the meta-learner (Algorithm 3) as one validated, TOML-loadable dataclass."""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from ..errors import ValidationError
from ..tasks.parallel import check_scheduler
from ..tasks.simulator import PRECISIONS
from .options import DIRECTIONS, ORACLES, EstimatorOptions, variant_of

__all__ = [
    "MAX_SAMPLE_GROWTH",
    "METHODS",
    "MODEL_FREE_METHODS",
    "ON_DIVERGENCE",
    "SAMPLED_METHODS",
    "TrainConfig",
]

#: ``zo``: Algorithm 2 one-point (the paper); ``zo2``: two-point (antithetic) ZO;
#: ``maml``: exact meta-gradient; ``fomaml``: exact first-order MAML (Hessian term dropped);
#: ``baseline``: exact gradient of ``sum_i p_i J_i`` (no adaptation; not the baseline-subtracted
#: estimator, which is the field ``baseline``); ``authors``: the update of the authors' public code
#: (:func:`~lqr_meta_analysis.learning.authors.estimate_authors_direction`); ``zo_hf``: the
#: Hessian-free zeroth-order MAML estimate
#: (:func:`~lqr_meta_analysis.learning.hessian_free.estimate_meta_gradient_hf`, not the paper's).
METHODS = ("zo", "zo2", "zo_hf", "maml", "fomaml", "baseline", "authors")
#: The methods whose iterates only see rollouts.
MODEL_FREE_METHODS = ("zo", "zo2", "zo_hf", "authors")
#: The methods whose estimate reports its own variance, so that ``adaptive_samples`` can grow its ``D``.
SAMPLED_METHODS = ("zo", "zo2", "zo_hf")
#: ``max_meta_samples`` absent: ``D`` grows to at most this many times the configured ``num_meta_samples``.
MAX_SAMPLE_GROWTH = 10
ON_DIVERGENCE = ("backtrack", "stop")
#: How the final gain of a model-free run is checked (``TrainConfig.final_check``).
FINAL_CHECKS = ("data", "probe", "none")
#: How the steps are chosen (``TrainConfig.steps``): as configured, or from a probe at ``K0``.
STEPS = ("paper", "auto")
#: How a model-free candidate iterate is checked before it is accepted (``TrainConfig.iterate_check``).
ITERATE_CHECKS = ("probe", "data")


@dataclass(frozen=True)
class TrainConfig:
    """Every hyperparameter of :func:`lqr_meta_analysis.learning.trainer.train`, paper values as defaults.

    Attributes
    ----------
    method : str
        One of :data:`METHODS` (default ``"zo"``, the paper's Algorithm 3 with Algorithm 2).
    iterations : int
        Maximum number of meta-iterations (default 100; the paper does not state its count).
    alpha : float
        Outer (meta) step size, paper ``1e-3`` (``1e-5`` for its (20, 10) case).
    eta : float
        Inner adaptation step size, paper ``1e-5`` (``1e-7`` for (20, 10)).
    num_meta_samples : int
        ``D``, paper 100.
    num_inner_samples : int
        ``M``, paper 100.
    radius : float
        ``r``, paper 0.05.
    horizon : int
        ``l``, paper 50.
    horizon_tolerance : float
        ``0`` (default: the horizon is ``horizon``; with ``steps = "auto"`` and method ``zo_hf``,
        :data:`~lqr_meta_analysis.learning.steps.HORIZON_TOLERANCE`), or, with ``steps = "auto"``
        only, the relative gradient bias of the rollout cost's transient allowed: the horizon is then the
        shortest ``l >= horizon`` with ``(1 + rho^2) / (l (1 - rho^2)) <= horizon_tolerance``,
        ``rho`` the slowest closed loop of the (identified) models at ``K0``
        (:func:`~lqr_meta_analysis.learning.steps.rollout_horizon`;
        :data:`~lqr_meta_analysis.learning.steps.HORIZON_TOLERANCE` = 0.1 suggested).
    batch_size : int or None
        ``None``: every system of the set each iteration (the paper's ``|S| = 5`` systems,
        weighted by ``p``); an integer: that many systems drawn with replacement from ``p``.
    oracle : str
        ``"rollout"`` (model-free, default), ``"expected"`` or ``"ergodic"``.
    baseline : bool
        ZO methods: baseline-subtracted one-point estimates ``(J(K + U) - J(K)) U`` at both
        levels (the estimator variant ``"baseline_subtracted"``; default False; not with
        ``zo2``). Not the method ``"baseline"``. See :mod:`lqr_meta_analysis.learning.options`.
    directions : str
        ZO methods: ``"iid"`` (default, the paper), ``"orthogonal"`` or ``"antithetic"``
        direction sets (``antithetic`` not with ``zo2``).
    common_noise : int
        ZO methods: common random numbers with this many noise paths per estimate (0, the
        default: independent noise per rollout, the paper).
    precision : str
        ZO methods: arithmetic of the compiled rollout kernel, ``"float64"`` (default) or
        ``"float32"`` (stage costs summed in float64 either way).
    paired_inner : bool
        ``zo2``: both sides ``K +/- U`` of an outer pair use the same inner directions (and
        paths), so the inner noise cancels in the outer difference (default false, the paper).
    hvp_step : float
        ``zo_hf``: the finite-difference step of its Hessian-vector product (0, the default: the
        radius).
    stationary : bool
        ``zo_hf``: the stationary estimate of ``g'_i`` (late-window costs, each noise path's
        centre cost as a control variate;
        :func:`~lqr_meta_analysis.learning.hessian_free.estimate_meta_gradient_hf`'s
        ``stationary``), with ``directions = "orthogonal"``; default false.
    variance_step : bool
        ZO methods: the step of iteration ``n`` is ``alpha (||g_hat||^2 - V) / ||g_hat||^2``
        (``alpha / (1 + V / ||g||^2)`` with ``||g||^2`` estimated without bias by
        ``||g_hat||^2 - V``), ``V`` the estimate's own variance ``tr Var`` (from its samples), no
        step where ``||g_hat||^2 <= V``; default false (the paper's fixed ``alpha``);
        ``steps = "auto"`` turns it on.
    adaptive_samples : bool
        Methods :data:`SAMPLED_METHODS`: the sample size grows during training by the norm test
        of Byrd, Chin, Nocedal, Wu (2012, eq. (3.9)): after iteration ``n``, with ``V_n`` the
        estimate's own ``tr Var(g_hat_n)`` (the variance of the mean of its ``D_n`` samples),
        the test is ``V_n <= theta^2 ||g_hat_n||^2`` (the sample gradient on the right, as in
        eq. (3.9)), and ``D_{n+1} = max(D_n, v_n / (theta^2 ||g_hat_n||^2))`` with ``v_n`` the
        per-sample ``tr Var`` (``per_sample_trace_variance``, ``D_n V_n`` without diverged
        samples; eq. (3.12), :func:`~lqr_meta_analysis.learning.steps.norm_test_sample_size`),
        rounded up to whole direction sets (``d k`` with orthogonal directions, pairs with
        antithetic ones) and capped by ``max_meta_samples``. ``D`` never shrinks;
        ``D_0 = num_meta_samples``; an estimate without a variance keeps ``D``. Default false
        (the paper's fixed ``D``); ``steps = "auto"`` turns it on. See
        :func:`~lqr_meta_analysis.learning.trainer.meta_step`.
    norm_test_theta : float
        ``theta`` of the norm test, in ``(0, 1)`` (default 0.5, as
        :class:`~lqr_meta_analysis.learning.steps.ProbeOptions`; Byrd et al. use 0.5-0.9): where
        the test holds, the ``variance_step`` factor ``1 - V / ||g_hat||^2`` is at least
        ``1 - theta^2``.
    max_meta_samples : int or None
        The cap on ``D`` of ``adaptive_samples`` (at least ``num_meta_samples``; absent, the
        default: :data:`MAX_SAMPLE_GROWTH` times ``num_meta_samples``).
    clip : float
        ``authors`` method: Frobenius-norm clip of each inner gradient estimate (10, as in the
        authors' code; 0 disables clipping).
    tolerance : float
        ``epsilon``: stop once the (estimated) meta-gradient norm is ``<= tolerance``
        (for an estimate with a variance: ``||g_hat|| + sqrt(tr Var)``; default 1e-6; the paper
        gives no value).
    seed : int
        Iteration ``n`` uses ``SeedSequence(seed, spawn_key=(n,))``.
    on_divergence : str
        ``"backtrack"`` (halve the step, up to ``max_backtracks`` times, then stop) or
        ``"stop"`` when the model-free stability probe flags the next iterate.
    max_backtracks : int
        Default 5. Also the most halvings of the Armijo backtracking of the exact methods
        (``maml``, ``fomaml``, ``baseline``: a step is taken only with sufficient decrease of the
        exact objective, whatever ``on_divergence``; see
        :mod:`lqr_meta_analysis.learning.trainer`).
    probe_rollouts, probe_horizon : int
        Rollouts per system and their length for the model-free stability probe (16, 200).
    growth_factor : float
        The probe flags a system when the mean stage cost over the second half of the probe
        exceeds ``growth_factor`` times that over the first half (default 10), or a rollout
        diverged.
    divergence_bound : float
        Stage cost at which a rollout counts as diverged (1e12).
    cost_jump_factor : float
        ZO methods: the probe also flags a task whose mean probe cost at the proposed iterate
        exceeds this many times its mean probe cost at the current one (default 100; 0
        disables; otherwise at least 1). It catches what the growth test cannot: a nonlinear
        task whose cost stays bounded once the loop has failed (a pendulum that fell and
        swings, a saturating state).
    final_check : str
        How the final gain of a run on tasks without models is checked
        (:func:`~lqr_meta_analysis.learning.stability.check_final_gain`): ``"data"`` (default)
        identifies every task from rollouts excited around the final gain and certifies the gain
        for the linear systems consistent with the data (ellipsoid LMI, at ``check_confidence``),
        falling back to the probe for tasks without trajectories; ``"probe"`` only reports the
        rollout probe (never called "stable"); ``"none"`` skips the check. With models the check
        is exact (spectral radii) whatever this says.
    check_rollouts, check_horizon : int
        Rollouts per task and their length for the data check (100, 50).
    check_input_noise : float
        Standard deviation of the excitation ``u = -K x + s e`` of the data check (0.1).
    check_confidence : float
        Joint confidence of the data check, in (0, 1) (0.95).
    steps : str
        ``"paper"`` (default): ``alpha``, ``eta``, ``radius``, ``num_meta_samples`` and
        ``num_inner_samples`` as given (the paper's values by default, for reproducing it);
        ``"auto"``: chosen from a short probe at the initial gain
        (:func:`~lqr_meta_analysis.learning.steps.choose_steps`: the descent step from the
        smoothness of the (identified) models, the sample size by the norm test, the step
        shrunk for the estimator's variance), written to the run folder (``steps.json``); it
        turns ``variance_step`` on, and ``adaptive_samples`` for :data:`SAMPLED_METHODS`. Every
        method but ``authors``. With ``zo_hf``: the same ``r``, ``eta`` and descent step, then
        its recipe: the horizon from the contraction at ``horizon_tolerance`` (0.1 when 0),
        ``hvp_step = r / 4`` unless set, and 8 frames of ``dk`` directions for each of ``D`` and
        ``M`` split by :func:`~lqr_meta_analysis.learning.steps.hf_sample_sizes` (the
        configured ``D, M`` are not used).
    iterate_check : str
        Model-free methods: ``"probe"`` (default) accepts a candidate ``K_{n+1}`` that passes the
        rollout probe; ``"data"`` accepts it only when it is certified from data
        (:func:`~lqr_meta_analysis.learning.iterate_check.check_iterate`: the probe's excited
        trajectories plus those of the earlier iterates identify every task, and the ellipsoid
        certificate holds at confidence ``1 - delta_n``, a union bound over the iterations at
        ``check_confidence``), halving the step otherwise; before the check the step must
        decrease ``L`` sufficiently on the models identified from the run's data (Armijo,
        halving, or doubling within the trust region; a zero step otherwise: trainer module
        docstring).
    iterate_fallback : str
        ``iterate_check = "data"``: a task that cannot be certified from data (no trajectories,
        or residuals that look nonlinear) is accepted on the growing probe (``"probe"``,
        default; the row then says ``not_certified``) or never (``"reject"``: every accepted
        iterate certified from data).
    adapted_probe : bool
        ZO methods with ``eta > 0``: a proposed iterate must also keep every *adapted* gain
        stabilizing, tested from rollouts (:func:`~lqr_meta_analysis.learning.trainer.probe_adapted`:
        the probe at ``K - eta g_bar_i(K)``, ``g_bar_i`` an inner estimate with 4x the method's
        ``num_inner_samples`` directions). ``L``
        (eq. (obj)) is defined only there; default False (the paper's rule).
    trust_region : float
        ``0`` (default, off) or a fraction in ``(0, 1]``: a step is at most this fraction of the
        distance from ``K_n`` to the boundary of the set stabilizing every (identified) model
        along the step direction (:func:`~lqr_meta_analysis.learning.steps.trust_step`).
    scheduler : str or None
        Where the rollouts of a task run (:func:`~lqr_meta_analysis.tasks.parallel.distribute`):
        absent (default) in process as the task does it; ``"local"`` in process in fixed chunks;
        ``"processes:N"`` a pool of ``N`` processes; ``"tcp://host:port"`` a Dask scheduler. Every
        value but absent gives the same numbers (per-chunk streams).
    checkpoint_every : int
        Write a checkpoint every this many iterations (10) when an output folder is given.
    record_exact : bool
        Record the exact diagnostics every iteration (True). They never influence the
        iterates of the ZO methods.
    """

    method: str = "zo"
    iterations: int = 100
    alpha: float = 1e-3
    eta: float = 1e-5
    num_meta_samples: int = 100
    num_inner_samples: int = 100
    radius: float = 0.05
    horizon: int = 50
    horizon_tolerance: float = 0.0
    batch_size: int | None = None
    oracle: str = "rollout"
    baseline: bool = False
    directions: str = "iid"
    common_noise: int = 0
    precision: str = "float64"
    paired_inner: bool = False
    hvp_step: float = 0.0
    stationary: bool = False
    variance_step: bool = False
    adaptive_samples: bool = False
    norm_test_theta: float = 0.5
    max_meta_samples: int | None = None
    clip: float = 10.0
    tolerance: float = 1e-6
    seed: int = 0
    on_divergence: str = "backtrack"
    max_backtracks: int = 5
    probe_rollouts: int = 16
    probe_horizon: int = 200
    growth_factor: float = 10.0
    divergence_bound: float = 1e12
    cost_jump_factor: float = 100.0
    final_check: str = "data"
    check_rollouts: int = 100
    check_horizon: int = 50
    check_input_noise: float = 0.1
    check_confidence: float = 0.95
    steps: str = "paper"
    iterate_check: str = "probe"
    iterate_fallback: str = "probe"
    adapted_probe: bool = False
    trust_region: float = 0.0
    scheduler: str | None = None
    checkpoint_every: int = 10
    record_exact: bool = True

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ValidationError:
            return ValidationError(f"config: {name} = {getattr(self, name)!r}, expected {expected}")

        for name in (
            "iterations",
            "num_meta_samples",
            "num_inner_samples",
            "horizon",
            "probe_rollouts",
            "probe_horizon",
            "check_rollouts",
            "check_horizon",
            "checkpoint_every",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise bad(name, "a positive integer")
        for name in ("max_backtracks", "common_noise"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise bad(name, "an integer >= 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise bad("seed", "an integer >= 0")
        if self.batch_size is not None and (
            isinstance(self.batch_size, bool) or not isinstance(self.batch_size, int) or self.batch_size < 1
        ):
            raise bad("batch_size", "a positive integer or absent (all systems)")
        for name, lo_open in (
            ("alpha", True),
            ("radius", True),
            ("eta", False),
            ("tolerance", False),
            ("clip", False),
            ("growth_factor", True),
            ("divergence_bound", True),
            ("cost_jump_factor", False),
            ("check_input_noise", True),
            ("hvp_step", False),
            ("horizon_tolerance", False),
        ):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not math.isfinite(v)
                or v < 0
                or (lo_open and v == 0)
            ):
                raise bad(name, "a finite number > 0" if lo_open else "a finite number >= 0")
            object.__setattr__(self, name, float(v))
        c = self.check_confidence
        if isinstance(c, bool) or not isinstance(c, int | float) or not 0 < c < 1:
            raise bad("check_confidence", "a number in (0, 1)")
        object.__setattr__(self, "check_confidence", float(c))
        t = self.trust_region
        if isinstance(t, bool) or not isinstance(t, int | float) or not 0 <= t <= 1:
            raise bad("trust_region", "0 (off) or a fraction in (0, 1]")
        object.__setattr__(self, "trust_region", float(t))
        if self.scheduler is not None:
            if not isinstance(self.scheduler, str):
                raise bad("scheduler", "absent, 'local', 'processes:N' or a Dask address 'tcp://host:port'")
            check_scheduler(self.scheduler)
        th = self.norm_test_theta
        if isinstance(th, bool) or not isinstance(th, int | float) or not 0 < th < 1:
            raise bad("norm_test_theta", "a number in (0, 1)")
        object.__setattr__(self, "norm_test_theta", float(th))
        cap, D = self.max_meta_samples, self.num_meta_samples
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < D):
            raise bad("max_meta_samples", f"absent or an integer >= num_meta_samples = {D}")
        if 0 < self.cost_jump_factor < 1:
            raise bad("cost_jump_factor", "0 (off) or a number >= 1")
        for name, allowed in (
            ("method", METHODS),
            ("on_divergence", ON_DIVERGENCE),
            ("oracle", ORACLES),
            ("directions", DIRECTIONS),
            ("precision", PRECISIONS),
            ("final_check", FINAL_CHECKS),
            ("steps", STEPS),
            ("iterate_check", ITERATE_CHECKS),
            ("iterate_fallback", ("probe", "reject")),
        ):
            if getattr(self, name) not in allowed:
                raise bad(name, f"one of {', '.join(map(repr, allowed))}")
        for name in ("record_exact", "baseline", "paired_inner", "stationary", "variance_step",
                     "adaptive_samples", "adapted_probe"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "true or false")
        if self.horizon_tolerance > 0 and self.steps != "auto":
            raise ValidationError(
                f"config: horizon_tolerance = {self.horizon_tolerance!r} chooses the horizon at K0 with "
                "steps = 'auto'; with steps = 'paper' set horizon itself (or horizon_tolerance = 0)"
            )
        if self.adaptive_samples and self.method not in SAMPLED_METHODS:
            raise ValidationError(
                f"config: adaptive_samples = true grows D of an estimate that reports its variance "
                f"(methods {', '.join(map(repr, SAMPLED_METHODS))}), not of method {self.method!r}"
            )
        if self.paired_inner and self.method != "zo2":
            raise ValidationError("config: paired_inner = true pairs the inner directions of a two-point "
                                  "outer pair: it needs method 'zo2'")
        if self.method == "zo_hf" and self.common_noise == 0:
            raise ValidationError(
                "config: method 'zo_hf' needs common random numbers (common_noise >= 1, e.g. 1000, with "
                "directions = 'orthogonal'): its differences of rollout costs are noise without them"
            )
        if self.stationary and (self.method != "zo_hf" or self.directions != "orthogonal"):
            raise ValidationError(
                "config: stationary = true is the stationary Hessian-free estimate: it needs method "
                f"'zo_hf' with directions = 'orthogonal', got {self.method!r}, {self.directions!r}"
            )
        if self.method == "zo2" and (self.baseline or self.directions == "antithetic"):
            raise ValidationError(
                "config: method 'zo2' (two-point) takes neither baseline = true nor directions = "
                "'antithetic' (use method 'zo' with them)"
            )

    def sample_cap(self) -> int:
        """The most ``D`` that ``adaptive_samples`` grows to: ``max_meta_samples``, or
        :data:`MAX_SAMPLE_GROWTH` times ``num_meta_samples`` when absent.

        Examples
        --------
        >>> TrainConfig(num_meta_samples=20).sample_cap()
        200
        """
        if self.max_meta_samples is not None:
            return self.max_meta_samples
        return MAX_SAMPLE_GROWTH * self.num_meta_samples

    def estimator_options(self) -> EstimatorOptions:
        """The options of the estimators of the ZO methods and of ``authors``.

        The variant is ``"two_point"`` for the method ``zo2``, ``"baseline_subtracted"`` with
        ``baseline = true`` or the method ``zo_hf`` and ``"one_point"`` otherwise (the method
        ``"baseline"`` has no estimator and maps to ``"one_point"``); ``clip = 0`` is ``None``
        (no clipping), ``hvp_step = 0`` is ``None`` (the radius). Every other field of
        :class:`~lqr_meta_analysis.learning.options.EstimatorOptions` is the
        config field of the same name.

        Examples
        --------
        >>> TrainConfig(method="zo2").estimator_options().variant
        'two_point'
        >>> TrainConfig(method="baseline").estimator_options().variant
        'one_point'
        """
        return EstimatorOptions(
            num_meta_samples=self.num_meta_samples,
            num_inner_samples=self.num_inner_samples,
            radius=self.radius,
            horizon=self.horizon,
            batch_size=self.batch_size,
            oracle=self.oracle,
            variant=variant_of(two_point=self.method == "zo2",
                               baseline=self.baseline or self.method == "zo_hf"),
            directions=self.directions,
            common_noise=self.common_noise,
            precision=self.precision,
            divergence_bound=self.divergence_bound,
            clip=self.clip or None,
            paired_inner=self.paired_inner,
            hvp_step=self.hvp_step or None,
            stationary=self.stationary,
        )

    # ------------------------------------------------------------------ I/O
    @classmethod
    def from_dict(cls, doc: dict[str, Any], *, source: str = "config") -> TrainConfig:
        """Build from a mapping; unknown keys raise :class:`ValidationError` listing the valid ones."""
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(doc) - set(names))
        if unknown:
            raise ValidationError(f"{source}: unknown keys {unknown}; valid keys: {', '.join(names)}")
        return cls(**doc)

    @classmethod
    def from_toml(cls, path: str | Path) -> TrainConfig:
        """Read a TOML file of top-level ``key = value`` lines (or a ``[train]`` table).

        Raises
        ------
        FileNotFoundError
            If ``path`` does not exist.
        ValidationError
            On a TOML syntax error, an unknown key or an invalid value.
        """
        path = Path(path)
        with open(path, "rb") as fh:
            try:
                doc = tomllib.load(fh)
            except tomllib.TOMLDecodeError as exc:
                raise ValidationError(f"{path}: invalid TOML ({exc})") from None
        if set(doc) == {"train"} and isinstance(doc["train"], dict):
            doc = doc["train"]
        return cls.from_dict(doc, source=str(path))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_toml(self) -> str:
        """TOML text that :meth:`from_toml` reads back to an equal config (``batch_size = None``
        is written as a comment, i.e. absent)."""
        lines = ["# lqr-meta train configuration (TrainConfig)"]
        for key, value in self.to_dict().items():
            if value is None:
                lines.append(f"# {key} absent" + (": all systems" if key == "batch_size" else ""))
            elif isinstance(value, bool):
                lines.append(f"{key} = {'true' if value else 'false'}")
            elif isinstance(value, str):
                lines.append(f'{key} = "{value}"')
            elif isinstance(value, float):
                lines.append(f"{key} = {value!r}")
            else:
                lines.append(f"{key} = {value}")
        return "\n".join(lines) + "\n"

    def replace(self, **changes: Any) -> TrainConfig:
        return replace(self, **changes)
