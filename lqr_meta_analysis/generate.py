"""Random sets of "similar" LQR systems (Section VI of the paper) and perturbed families.

The paper's recipe (Section VI, "Numerical Results"): sample ``A0, B0, Q0, R0, Psi0`` from
uniform distributions, adjust ``A0`` so that ``rho(A0) < 1`` and ``Q0, R0, Psi0`` to be
symmetric positive definite; then sample the other systems entrywise around the nominal one,
e.g. ``[A_i]_{mn} ~ N([A_0]_{mn}, 0.25)``, and adjust them the same way. The paper leaves
most details open; every choice made here is a documented keyword argument of
:func:`similar_systems`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._core.linalg import spectral_radius_of
from .systems import LQRSystem, SystemSet

__all__ = ["similar_systems", "perturbed_family", "rescale_stable", "nearest_spd"]


def rescale_stable(A: NDArray[np.float64], rho_max: float) -> NDArray[np.float64]:
    """``A`` scaled by ``rho_max / rho(A)`` if ``rho(A) > rho_max``, else ``A`` unchanged.

    Scaling keeps the eigenvectors and the ratios between eigenvalues ("adjust A0 so that
    rho(A0) < 1", Section VI); the result has ``rho <= rho_max`` (equality, up to rounding, when it
    was scaled).

    Examples
    --------
    >>> float(spectral_radius_of(rescale_stable(np.array([[2.0, 0.0], [0.0, 0.5]]), 0.9)))
    0.9
    """
    rho = spectral_radius_of(A)
    return A * (rho_max / rho) if rho > rho_max else A


def nearest_spd(M: NDArray[np.float64], min_eig: float) -> NDArray[np.float64]:
    """The nearest (Frobenius norm) symmetric matrix with all eigenvalues ``>= min_eig``.

    ``S = (M + M^T) / 2 = U diag(lambda) U^T``, eigenvalues clipped: ``U diag(max(lambda,
    min_eig)) U^T``. A matrix that is already symmetric with ``lambda_min >= min_eig`` is
    returned unchanged up to rounding.

    Paper: Section VI ("adjust Q0, R0, Psi0 to be symmetric and positive definite").

    Examples
    --------
    >>> np.linalg.eigvalsh(nearest_spd(np.array([[1.0, 2.0], [0.0, -1.0]]), 0.1)).round(6).tolist()
    [0.1, 1.414214]
    """
    S = 0.5 * (M + M.T)
    w, U = np.linalg.eigh(S)
    if w[0] >= min_eig:
        return S
    S = (U * np.maximum(w, min_eig)) @ U.T
    return 0.5 * (S + S.T)


def similar_systems(
    d: int,
    k: int,
    n_systems: int,
    *,
    spread: float = 0.25,
    rng: np.random.Generator | int | None = None,
    name: str | None = None,
    low: float = 0.0,
    high: float = 1.0,
    rho_max: float | None = 0.9,
    nominal_rho: float | None = None,
    min_eig: float = 0.1,
    include_nominal: bool = True,
) -> SystemSet:
    """A set of ``n_systems`` "similar" systems by the recipe of Section VI of the paper.

    Steps (all choices the paper leaves open are parameters, defaults given):

    1. Nominal ``A0 (d x d), B0 (d x k), Q0 (d x d), R0 (k x k), Psi0 (d x d)`` with i.i.d.
       entries ``U[low, high)`` (default ``U[0, 1)``, numpy's ``random``).
    2. ``A0`` is rescaled by :func:`rescale_stable`: if ``rho(A0) > rho_max`` (default 0.9) it
       is multiplied by ``rho_max / rho(A0)`` (so every system is open-loop stable with
       margin ``1 - rho_max`` and ``K = 0`` is a common stabilizer).
       ``Q0, R0, Psi0`` are made symmetric positive definite by :func:`nearest_spd`:
       symmetric part, eigenvalues clipped at ``min_eig`` (default 0.1). ``B0`` is kept.
    3. Each other system: every entry of each of the five matrices is drawn independently from
       ``N(nominal entry, spread)``, where ``spread`` is the **variance** (the paper's 0.25,
       i.e. standard deviation 0.5), centered on the *adjusted* nominal matrices; then the
       same adjustment as in step 2 (``A`` rescaled if ``rho(A) > rho_max``; ``Q, R, Psi``
       symmetrized and clipped; ``B`` kept). Symmetrizing halves the variance of the
       off-diagonal entries of ``Q, R, Psi``.
    4. ``Sigma0 = I`` for every system (the paper does not specify the law of ``x_0``).

    Beyond the paper (open-loop unstable sets; the defaults are the paper's recipe above):

    - ``rho_max=None`` skips the rescaling of ``A`` in steps 2 and 3: every ``A`` is kept as
      drawn (``Q, R, Psi`` are still adjusted), so systems may be open-loop unstable and a
      common stabilizer (Assumption 1.1) may or may not exist.
    - ``nominal_rho=r`` (``r > 0``, e.g. 1.5) replaces step 2's rescaling of ``A0`` by an exact
      one: ``A0`` is multiplied by ``r / rho(A0)``, so ``rho(A0) = r`` whether ``r`` is below or
      above 1. The variants are drawn around this ``A0`` and adjusted by ``rho_max`` as usual;
      ``r > rho_max`` is refused (the nominal system would break the bound the variants are
      held to), so an unstable nominal needs ``rho_max=None``. Fixing ``rho(A0)`` keeps the
      nominal system's instability the same at every ``d`` (with ``U[0, 1)`` entries the
      unscaled ``rho(A0)`` grows like ``d / 2``).

    Both options change only the adjustments, never the draws: with the same ``rng`` the
    random numbers used are the same as on the default path.

    With ``include_nominal=True`` (default) system 0 is the nominal system itself (the paper
    samples "the rest of systems" around it) and ``n_systems - 1`` variants follow; with
    ``False`` all ``n_systems`` are variants. Systems are named ``"S0", "S1", ...``, weights
    are equal.

    Randomness: ``rng`` is spawned into ``n_systems + 1`` independent child streams
    (``Generator.spawn``); stream 0 draws the nominal system, stream ``j`` the ``j``-th
    variant, so the first systems of a larger set equal those of a smaller one with the
    same seed.

    Note that the spread is absolute: at large ``d`` the noise (Frobenius norm
    ``sqrt(spread) * d``) dominates the rescaled ``A0`` (whose entries shrink like
    ``2 rho_max / d`` for ``U[0, 1)`` entries), so the systems are "similar" only in
    distribution; pass a smaller ``spread`` for tighter sets.

    Parameters
    ----------
    d, k : int
        State and input dimensions (>= 1).
    n_systems : int
        Number of systems (>= 1).
    spread : float, optional
        Variance of the entrywise Gaussian perturbation (paper: 0.25).
    rng : Generator, int or None
        Seed or generator.
    name : str, optional
        Name of the set.
    low, high : float, optional
        Range of the uniform distribution of the nominal entries.
    rho_max : float or None, optional
        Target spectral radius bound, in (0, 1) (default 0.9, the paper's "rho < 1"); ``None``:
        no rescaling of ``A`` (open-loop unstable systems allowed).
    nominal_rho : float or None, optional
        Exact spectral radius of ``A0`` (> 0; may exceed 1 when ``rho_max`` is ``None``).
        Default ``None``: ``A0`` is adjusted like the variants.
    min_eig : float, optional
        Eigenvalue floor of ``Q, R, Psi`` (> 0).
    include_nominal : bool, optional
        Whether system 0 is the nominal system.

    Returns
    -------
    SystemSet

    References
    ----------
    Pan & Zhu, Section VI (Numerical Results).

    Examples
    --------
    >>> S = similar_systems(2, 2, 5, rng=0)
    >>> len(S), S.d, S.k, max(spectral_radius_of(s.A) for s in S) <= 0.9 + 1e-12
    (5, 2, 2, True)
    >>> U = similar_systems(2, 2, 5, rng=0, rho_max=None, nominal_rho=1.5)
    >>> round(float(spectral_radius_of(U[0].A)), 12)
    1.5
    """
    rng = np.random.default_rng(rng)
    d, k, n_systems = int(d), int(k), int(n_systems)
    if d < 1 or k < 1 or n_systems < 1:
        raise ValueError(f"d, k and n_systems must be >= 1, got d={d}, k={k}, n_systems={n_systems}")
    if not (np.isfinite(spread) and spread >= 0):
        raise ValueError(f"spread (a variance) must be finite and >= 0, got {spread!r}")
    if rho_max is not None and not 0 < rho_max < 1:
        raise ValueError(f"rho_max must be in (0, 1) or None, got {rho_max!r}")
    if nominal_rho is not None:
        if not (np.isfinite(nominal_rho) and nominal_rho > 0):
            raise ValueError(f"nominal_rho must be finite and > 0 or None, got {nominal_rho!r}")
        if rho_max is not None and nominal_rho > rho_max:
            raise ValueError(
                f"nominal_rho={nominal_rho!r} exceeds rho_max={rho_max!r}: the variants would be "
                "rescaled below the nominal radius; pass rho_max=None for an unstable nominal system"
            )
    if not (np.isfinite(min_eig) and min_eig > 0):
        raise ValueError(f"min_eig must be finite and > 0, got {min_eig!r}")
    if not (np.isfinite(low) and np.isfinite(high) and low < high):
        raise ValueError(f"need finite low < high, got low={low!r}, high={high!r}")

    streams = rng.spawn(n_systems + 1)
    shapes = {"A": (d, d), "B": (d, k), "Q": (d, d), "R": (k, k), "Psi": (d, d)}

    def adjust(
        M: dict[str, NDArray[np.float64]], *, target: float | None = None
    ) -> dict[str, NDArray[np.float64]]:
        if target is not None:  # exact radius (rho(A0) = 0 has probability 0 for continuous draws)
            A = M["A"] * (target / spectral_radius_of(M["A"]))
        else:
            A = M["A"] if rho_max is None else rescale_stable(M["A"], rho_max)
        out = {"A": A, "B": M["B"]}
        for key in ("Q", "R", "Psi"):
            out[key] = nearest_spd(M[key], min_eig)
        return out

    g0 = streams[0]
    nominal = adjust(
        {key: g0.uniform(low, high, size=shape) for key, shape in shapes.items()}, target=nominal_rho
    )
    std = float(np.sqrt(spread))
    mats = [nominal] if include_nominal else []
    j = 1
    while len(mats) < n_systems:
        g = streams[j]
        mats.append(
            adjust({key: nominal[key] + std * g.standard_normal(shape) for key, shape in shapes.items()})
        )
        j += 1
    systems = [LQRSystem(**M, name=f"S{i}") for i, M in enumerate(mats)]
    return SystemSet(systems, name=name)


def perturbed_family(
    system: LQRSystem,
    n_systems: int,
    *,
    relative_spread: float,
    rng: np.random.Generator | int | None = None,
    include_nominal: bool = True,
    perturb: tuple[str, ...] = ("A", "B"),
    rho_max: float | None = None,
    name: str | None = None,
    weights: ArrayLike | None = None,
) -> SystemSet:
    """Variants of one system with entrywise relative (multiplicative) perturbations.

    For each matrix ``M`` named in ``perturb`` (default ``("A", "B")``: model uncertainty of
    the dynamics; the cost and noise matrices are kept), the variant is
    ``M_i = M * (1 + relative_spread * Z_i)`` entrywise with ``Z_i`` i.i.d. standard normal, so
    structural zeros stay zero and each entry varies by ``relative_spread`` (a standard
    deviation, relative) of itself. ``Q, R, Psi, Sigma0`` if listed are re-symmetrized
    (and must stay positive (semi)definite, otherwise :class:`LQRSystem` raises).
    If ``rho_max`` is given, a variant ``A_i`` with ``rho(A_i) > rho_max`` is rescaled by
    :func:`rescale_stable`; by default (``None``) ``A_i`` is kept as drawn (open-loop
    unstable variants are allowed: the family is about stabilizing feedback).

    With ``include_nominal=True`` system 0 is ``system`` itself (renamed
    ``"<name>-0"``), followed by ``n_systems - 1`` variants ``"<name>-1"``, ...
    Randomness: one spawned child stream per variant, as in :func:`similar_systems`.

    Paper: like Section VI, systems centered around a nominal one (here with multiplicative
    perturbations).

    Parameters
    ----------
    system : LQRSystem
        The nominal system.
    n_systems : int
        Number of systems in the family.
    relative_spread : float
        Relative standard deviation of each entry (e.g. 0.05 for 5 %).
    rng : Generator, int or None
    include_nominal : bool, optional
    perturb : tuple of str, optional
        Which of ``"A", "B", "Q", "R", "Psi", "Sigma0"`` to perturb.
    rho_max : float, optional
        Rescale variants whose open-loop spectral radius exceeds it.
    name : str, optional
        Name of the set.
    weights : array_like, optional
        Sampling weights, default equal.

    Returns
    -------
    SystemSet
    """
    rng = np.random.default_rng(rng)
    n_systems = int(n_systems)
    if n_systems < 1:
        raise ValueError(f"n_systems must be >= 1, got {n_systems}")
    if not (np.isfinite(relative_spread) and relative_spread >= 0):
        raise ValueError(f"relative_spread must be finite and >= 0, got {relative_spread!r}")
    allowed = ("A", "B", "Q", "R", "Psi", "Sigma0")
    bad = [p for p in perturb if p not in allowed]
    if bad:
        raise ValueError(f"perturb: unknown matrices {bad}; choose from {list(allowed)}")
    if rho_max is not None and not 0 < rho_max < 1:
        raise ValueError(f"rho_max must be in (0, 1) or None, got {rho_max!r}")
    base = system.label if system.name is not None else "S"
    streams = rng.spawn(n_systems + 1)
    out = []
    if include_nominal:
        out.append(system.replace(name=f"{base}-0"))
    j = 1
    while len(out) < n_systems:
        g = streams[j]
        changes: dict[str, object] = {}
        for key in allowed:
            if key not in perturb:
                continue
            M = getattr(system, key)
            M = M * (1.0 + relative_spread * g.standard_normal(M.shape))
            if key == "A" and rho_max is not None:
                M = rescale_stable(M, rho_max)
            if key not in ("A", "B"):
                M = 0.5 * (M + M.T)
            changes[key] = M
        out.append(system.replace(name=f"{base}-{len(out)}", **changes))
        j += 1
    return SystemSet(out, weights, name=name)
