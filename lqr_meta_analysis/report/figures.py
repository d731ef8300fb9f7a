"""Figures of the reports (matplotlib, Agg, PNG bytes), in one style readable in grayscale.

Series are told apart by marker, line style and hatch, never by colour alone; the palette is
gray levels with one dark accent. Figures are built on :class:`matplotlib.figure.Figure`
directly (no ``pyplot``, no global backend switch) and returned as PNG bytes, which the HTML
embeds as ``data:`` URIs and the Markdown writes beside itself.

Every function takes plain numbers (already read from the result dict), so a figure shows
exactly what the tables show.
"""

from __future__ import annotations

import functools
import hashlib
import io
import warnings
from collections import OrderedDict
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure as MplFigure

from .._core.escape import figure_text
from ._format import fmt_num

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.typing import LineStyleType

__all__ = [
    "MARKERS",
    "LINESTYLES",
    "GRAYS",
    "HATCHES",
    "spectral_radius_bars",
    "eigenvalue_plot",
    "stable_sets_1d",
    "stable_sets_2d",
    "radii_plot",
    "bound_ratio_plot",
    "cost_ratio_bars",
    "learning_curves",
    "gradient_quality",
    "rho_margin",
]

MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
LINESTYLES: tuple[LineStyleType, ...] = ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))
GRAYS = ("0.05", "0.45", "0.7", "0.25", "0.6", "0.85")
HATCHES = ("", "//", "..", "xx", "\\\\", "++")
DPI = 110

_RC = {
    "font.size": 9.5,
    "axes.titlesize": 10.5,
    "axes.labelsize": 9.5,
    "axes.grid": True,
    "axes.axisbelow": True,
    "grid.color": "0.85",
    "grid.linewidth": 0.6,
    "axes.edgecolor": "0.2",
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.frameon": False,
    "legend.fontsize": 8.5,
    "lines.linewidth": 1.4,
    "lines.markersize": 5,
    "savefig.bbox": "tight",
    "figure.dpi": DPI,
}


@contextmanager
def _style():
    with matplotlib.rc_context(_RC):
        yield


def _key(args: tuple[Any, ...], kwargs: dict[str, Any]) -> str:
    h = hashlib.sha256()
    for a in (*args, *sorted(kwargs.items())):
        if isinstance(a, np.ndarray):
            h.update(repr((a.shape, a.dtype.str)).encode())
            h.update(np.ascontiguousarray(a).tobytes())
        else:
            h.update(repr(a).encode())
        h.update(b"\x00")
    return h.hexdigest()


def _cached(fn: Callable[..., bytes]) -> Callable[..., bytes]:
    """Memoize a figure on its exact inputs (a report rendered to HTML and then to Markdown
    draws each figure once). Bounded: the :data:`_CACHE_SIZE` most recent figures."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> bytes:
        key = fn.__name__ + _key(args, kwargs)
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
        png = fn(*args, **kwargs)
        _CACHE[key] = png
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
        return png

    return wrapper


_CACHE: OrderedDict[str, bytes] = OrderedDict()
_CACHE_SIZE = 48


def _new(width: float = 6.4, height: float = 3.3, ncols: int = 1) -> tuple[MplFigure, Any]:
    fig = MplFigure(figsize=(width, height))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, ncols, squeeze=True)
    return fig, axes


#: Longest system name shown in a figure (longer ones end with an ellipsis).
LABEL_WIDTH = 32


def _labels(names: Sequence[Any]) -> list[str]:
    """System names as figure labels: one line, no mathtext, at most :data:`LABEL_WIDTH` long."""
    return [figure_text(n, width=LABEL_WIDTH) for n in names]


def _png(fig: MplFigure) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings():  # a name in a script the font lacks is drawn as boxes
        warnings.filterwarnings("ignore", message=r"Glyph \d+ .* missing from", category=UserWarning)
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def _finite(values: Sequence[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)


def _ticks(ax: Any, names: Sequence[str]) -> None:
    ax.set_xticks(np.arange(len(names)))
    ax.set_xticklabels(
        _labels(names), rotation=30 if len(names) > 6 else 0, ha="right" if len(names) > 6 else "center"
    )


@_cached
def spectral_radius_bars(
    names: Sequence[str],
    rho_witness: Sequence[Any] | None,
    rho_open: Sequence[Any] | None = None,
    *,
    title: str,
) -> bytes:
    """Bars of ``rho(A_i - B_i K)`` per system (solid) and ``rho(A_i)`` (hatched), unit line dashed."""
    with _style():
        fig, ax = _new()
        x = np.arange(len(names))
        series = []
        if rho_open is not None:
            series.append(("open loop rho(A_i)", _finite(rho_open), "white", "//"))
        if rho_witness is not None:
            series.append(("closed loop rho(A_i - B_i K)", _finite(rho_witness), "0.35", ""))
        width = 0.8 / max(len(series), 1)
        for j, (label, vals, face, hatch) in enumerate(series):
            pos = x - 0.4 + width * (j + 0.5)
            bars = ax.bar(
                pos,
                np.nan_to_num(vals, nan=0.0),
                width,
                label=label,
                color=face,
                edgecolor="0.1",
                hatch=hatch,
                linewidth=0.8,
            )
            for b, v in zip(bars, vals, strict=True):
                ax.annotate(
                    fmt_num(v, 3) if np.isfinite(v) else "n/a",
                    (b.get_x() + b.get_width() / 2, b.get_height()),
                    ha="center",
                    va="bottom",
                    fontsize=7.5,
                    xytext=(0, 1.5),
                    textcoords="offset points",
                )
        ax.axhline(1.0, color="0.0", linestyle="--", linewidth=1.2, label="stability limit rho = 1")
        _ticks(ax, names)
        ax.set_ylabel("spectral radius")
        top = np.nanmax([np.nanmax(v) if np.isfinite(v).any() else 0 for _, v, _, _ in series] + [1.0])
        ax.set_ylim(0, 1.15 * top)
        ax.set_title(title)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
        return _png(fig)


@_cached
def eigenvalue_plot(
    names: Sequence[str], eigenvalues: Sequence[Sequence[Sequence[float]]], *, title: str
) -> bytes:
    """Closed-loop eigenvalues ``[[re, im], ...]`` per system, one marker per system, unit circle."""
    with _style():
        fig, ax = _new(5.6, 4.2)
        t = np.linspace(0, 2 * np.pi, 721)
        ax.plot(np.cos(t), np.sin(t), color="0.0", linestyle="--", linewidth=1.1, label="unit circle")
        lim = 1.05
        for i, (name, ev) in enumerate(zip(_labels(names), eigenvalues, strict=True)):
            z = np.asarray(ev, dtype=np.float64).reshape(-1, 2)
            lim = max(lim, 1.1 * float(np.max(np.abs(z))) if z.size else lim)
            ax.plot(
                z[:, 0],
                z[:, 1],
                linestyle="none",
                marker=MARKERS[i % len(MARKERS)],
                markerfacecolor="white" if i % 2 else GRAYS[(i // 2) % len(GRAYS)],
                markeredgecolor="0.0",
                markersize=6.5,
                label=name,
            )
        ax.axhline(0, color="0.6", linewidth=0.6)
        ax.axvline(0, color="0.6", linewidth=0.6)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("Re z")
        ax.set_ylabel("Im z")
        ax.set_title(title)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
        return _png(fig)


@_cached
def stable_sets_1d(
    names: Sequence[str],
    intervals: Sequence[tuple[float, float] | None],
    intersection: tuple[float, float] | None,
    witness: float | None,
    *,
    title: str,
) -> bytes:
    """Exact stable sets for d = k = 1: the open intervals ``{K : |a_i - b_i K| < 1}``.

    ``intervals[i]`` is ``(lo, hi)`` (``+-inf`` allowed, ``None`` for empty); the intersection is
    drawn as a bold bar on its own row and the witness as a vertical dotted line.
    """
    with _style():
        fig, ax = _new(6.4, 0.9 + 0.42 * (len(names) + 1))
        finite = [v for iv in intervals if iv for v in iv if np.isfinite(v)]
        if witness is not None:
            finite.append(witness)
        lo, hi = (min(finite), max(finite)) if finite else (-1.0, 1.0)
        pad = 0.15 * (hi - lo if hi > lo else 1.0)
        lo, hi = lo - pad, hi + pad
        rows = [*_labels(names), "intersection"]
        for j, iv in enumerate([*intervals, intersection]):
            y = len(rows) - 1 - j
            if iv is None:
                ax.text(lo, y, "  empty", va="center", fontsize=8.5, style="italic")
                continue
            a, b = max(iv[0], lo), min(iv[1], hi)
            last = j == len(intervals)
            ax.plot(
                [a, b],
                [y, y],
                color="0.0" if last else GRAYS[1 + j % 3],
                linewidth=7 if last else 5,
                solid_capstyle="butt",
                linestyle="-",
            )
            for end, inf in ((a, not np.isfinite(iv[0])), (b, not np.isfinite(iv[1]))):
                ax.plot(
                    [end],
                    [y],
                    marker=">" if inf and end == b else "<" if inf else "|",
                    color="0.0",
                    markersize=9,
                )
        if witness is not None:
            ax.axvline(
                witness, color="0.0", linestyle=":", linewidth=1.3, label=f"witness K = {fmt_num(witness, 4)}"
            )
            ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.set_yticks(range(len(rows)))
        ax.set_yticklabels(rows[::-1])
        ax.set_ylim(-0.7, len(rows) - 0.3)
        ax.set_xlim(lo, hi)
        ax.set_xlabel("K (open interval of stabilizing gains |a - bK| < 1)")
        ax.set_title(title)
        ax.grid(axis="y", visible=False)
        return _png(fig)


@_cached
def stable_sets_2d(
    names: Sequence[str],
    k1: np.ndarray,
    k2: np.ndarray,
    rho: np.ndarray,
    witness: Sequence[float] | None,
    *,
    labels: tuple[str, str],
    title: str,
) -> bytes:
    """Stable sets for k*d = 2 from a fine grid of ``rho`` (``rho[i]`` of shape ``(n2, n1)``).

    Each system's boundary ``rho_i = 1`` is drawn with its own line style; the intersection
    ``max_i rho_i < 1`` is shaded; the witness is a star.
    """
    with _style():
        fig, ax = _new(6.0, 4.6)
        common = np.max(rho, axis=0) < 1.0
        if common.any():
            ax.contourf(k1, k2, common.astype(float), levels=[0.5, 1.5], colors=["0.78"])
        handles: list[Artist] = []
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        for i, name in enumerate(_labels(names)):
            ls = LINESTYLES[i % len(LINESTYLES)]
            if np.nanmin(rho[i]) < 1.0 < np.nanmax(rho[i]):
                ax.contour(k1, k2, rho[i], levels=[1.0], colors=["0.0"], linestyles=[ls], linewidths=1.3)
            handles.append(Line2D([], [], color="0.0", linestyle=ls, label=f"{name}: rho = 1"))
        handles.append(
            Patch(
                facecolor="0.78",
                edgecolor="0.5",
                label="common stable set" if common.any() else "common stable set (empty on grid)",
            )
        )
        if witness is not None:
            ax.plot(
                [witness[0]],
                [witness[1]],
                marker="*",
                markersize=13,
                color="0.0",
                markerfacecolor="white",
                linestyle="none",
            )
            handles.append(
                Line2D(
                    [],
                    [],
                    marker="*",
                    markersize=11,
                    color="0.0",
                    markerfacecolor="white",
                    linestyle="none",
                    label="witness K",
                )
            )
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_title(title)
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        return _png(fig)


@_cached
def radii_plot(names: Sequence[str], series: dict[str, Sequence[Any]], *, title: str) -> bytes:
    """Lemma 1 radii per system on a log axis, one marker/line style per kind of radius."""
    with _style():
        fig, ax = _new()
        x = np.arange(len(names))
        for j, (label, vals) in enumerate(series.items()):
            v = _finite(vals)
            v[~(v > 0)] = np.nan
            ax.plot(
                x + (j - (len(series) - 1) / 2) * 0.12,
                v,
                marker=MARKERS[j % len(MARKERS)],
                markersize=7,
                linestyle="none",
                color=GRAYS[j % 3],
                markeredgecolor="0.0",
                markerfacecolor="white" if j % 2 else GRAYS[j % 3],
                label=label,
            )
        ax.set_yscale("log")
        _ticks(ax, names)
        ax.set_ylabel("radius ||K' - K||")
        ax.set_title(title)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
        return _png(fig)


@_cached
def bound_ratio_plot(
    labels: Sequence[str], series: dict[str, Sequence[Any]], *, title: str, ylabel: str = "exact / bound"
) -> bytes:
    """``exact / bound`` per item on a log axis, one marker per series; a bound holds below 1.

    Points above 1 (violations) are drawn as large crosses whatever their series.
    """
    with _style():
        fig, ax = _new()
        x = np.arange(len(labels))
        n = len(series)
        any_bad = False
        for j, (name, vals) in enumerate(series.items()):
            r = _finite(vals)
            r[~(r > 0)] = np.nan
            xs = x + (j - (n - 1) / 2) * 0.18
            ax.plot(
                xs,
                r,
                linestyle="none",
                marker=MARKERS[j % len(MARKERS)],
                markersize=7,
                markerfacecolor="white" if j % 2 else GRAYS[1],
                markeredgecolor="0.0",
                label=name,
            )
            bad = r > 1.0
            if bad.any():
                any_bad = True
                ax.plot(xs[bad], r[bad], linestyle="none", marker="X", color="0.0", markersize=11)
            for xi, ri in zip(xs, r, strict=True):
                if np.isfinite(ri):
                    ax.annotate(
                        fmt_num(ri, 3), (xi, ri), xytext=(5, 3), textcoords="offset points", fontsize=7
                    )
        if any_bad:
            ax.plot([], [], linestyle="none", marker="X", color="0.0", markersize=9, label="VIOLATED (> 1)")
        ax.axhline(1.0, color="0.0", linestyle="--", linewidth=1.1, label="exact = bound")
        ax.set_yscale("log")
        _ticks(ax, labels)
        ax.set_xlim(-0.6, len(labels) - 0.4)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
        return _png(fig)


@_cached
def cost_ratio_bars(
    names: Sequence[str], before: Sequence[Any], after: Sequence[Any] | None, *, title: str
) -> bytes:
    """``J_i(K) / J_i*`` per system before (hatched) and after (solid) one adaptation step."""
    with _style():
        fig, ax = _new()
        x = np.arange(len(names))
        sets = [("at K", _finite(before), "white", "//")]
        if after is not None:
            sets.append(("after one adaptation step", _finite(after), "0.45", ""))
        w = 0.8 / len(sets)
        for j, (label, v, face, hatch) in enumerate(sets):
            ax.bar(
                x - 0.4 + w * (j + 0.5),
                np.nan_to_num(v, nan=0.0),
                w,
                color=face,
                hatch=hatch,
                edgecolor="0.1",
                label=label,
            )
            for xi in (x - 0.4 + w * (j + 0.5))[~np.isfinite(v)]:
                ax.annotate(
                    "n/a",
                    (xi, 0),
                    ha="center",
                    va="bottom",
                    fontsize=7.5,
                    rotation=90,
                    xytext=(0, 2),
                    textcoords="offset points",
                )
        ax.axhline(1.0, color="0.0", linestyle="--", linewidth=1.1, label="optimal (J = J*)")
        _ticks(ax, names)
        ax.set_ylabel("J_i(K) / J_i*")
        ax.set_title(title)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
        return _png(fig)


def _line(ax: Any, x: np.ndarray, y: np.ndarray, j: int, label: str) -> None:
    every = max(1, len(x) // 12)
    ax.plot(
        x,
        y,
        linestyle=LINESTYLES[j % len(LINESTYLES)],
        marker=MARKERS[j % len(MARKERS)],
        markevery=every,
        color=GRAYS[j % 3],
        markeredgecolor="0.0",
        markerfacecolor="white" if j % 2 else GRAYS[j % 3],
        label=label,
    )


@_cached
def learning_curves(
    iterations: Sequence[Any],
    series: dict[str, Sequence[Any]],
    *,
    title: str,
    ylabel: str = "sum_i (J_i - J_i*) / sum_i J_i*",
) -> bytes:
    """Average cost ratio per iteration (log scale), e.g. before and after adaptation."""
    with _style():
        fig, ax = _new()
        x = _finite(iterations)
        for j, (label, vals) in enumerate(series.items()):
            y = _finite(vals)
            y[~(y > 0)] = np.nan
            _line(ax, x, y, j, label)
        ax.set_yscale("log")
        ax.set_xlabel("iteration n")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(loc="upper right")
        return _png(fig)


@_cached
def gradient_quality(
    iterations: Sequence[Any], norms: dict[str, Sequence[Any]], cosine: Sequence[Any] | None, *, title: str
) -> bytes:
    """Left: gradient norms (log); right: cosine between estimated and exact meta-gradient."""
    with _style():
        fig, (ax1, ax2) = _new(7.4, 3.3, ncols=2)
        fig.subplots_adjust(wspace=0.35)
        x = _finite(iterations)
        for j, (label, vals) in enumerate(norms.items()):
            y = _finite(vals)
            y[~(y > 0)] = np.nan
            _line(ax1, x, y, j, label)
        ax1.set_yscale("log")
        ax1.set_xlabel("iteration n")
        ax1.set_ylabel("||grad L||_F")
        ax1.set_title("meta-gradient norm")
        ax1.legend(loc="best")
        if cosine is not None:
            _line(ax2, x, _finite(cosine), 0, "cos(estimate, exact)")
        ax2.axhline(1.0, color="0.0", linestyle="--", linewidth=1.0)
        ax2.axhline(0.0, color="0.5", linestyle=":", linewidth=1.0)
        ax2.set_ylim(-1.05, 1.05)
        ax2.set_xlabel("iteration n")
        ax2.set_ylabel("cosine")
        ax2.set_title("direction of the estimate")
        fig.suptitle(title, fontsize=10.5)
        return _png(fig)


@_cached
def rho_margin(iterations: Sequence[Any], max_rho: Sequence[Any], *, title: str) -> bytes:
    """Stability margin ``1 - max_i rho(A_i - B_i K_n)`` along training (log scale)."""
    with _style():
        fig, ax = _new()
        x = _finite(iterations)
        m = 1.0 - _finite(max_rho)
        unstable = m <= 0
        m[unstable] = np.nan
        _line(ax, x, m, 0, "1 - max_i rho(A_i - B_i K_n)")
        if unstable.any():
            ax.plot(
                x[unstable],
                np.full(unstable.sum(), np.nanmin(m) if np.isfinite(m).any() else 1e-3),
                linestyle="none",
                marker="X",
                color="0.0",
                label="not stabilizing",
            )
        ax.set_yscale("log")
        ax.set_xlabel("iteration n")
        ax.set_ylabel("stability margin")
        ax.set_title(title)
        ax.legend(loc="best")
        return _png(fig)
