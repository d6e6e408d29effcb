"""Plots of a calibration report for the console (PNG, matplotlib's Agg backend).

``true_vs_predicted``: one panel per axis, true against predicted position on the test
points of the 70/30 split with the 95 % interval as error bars (paper 000 Fig. 3), and
the static validation fixations on top. ``histogram``: the Euclidean error of the split's
test points and of the validation fixations (paper 000 Fig. 4), with the 4 cm line; each
bar is the share of its set's points (a set's bars add up to 100 %).

The report layout is the one ``backend.calibration.pipeline`` stores: ``split`` and
``validation`` each carry ``true_cm`` and ``predicted_cm`` lists of [x, y, z] (and
``sd_cm_points`` where the method has one).
"""

from __future__ import annotations

import io
from typing import Any, Literal

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from backend.errors import CalibrationError  # noqa: E402

PlotName = Literal["true_vs_predicted", "histogram"]
_AXES = ("x", "y", "z")
_SPLIT_COLOUR = "#4a7ab5"
_VALIDATION_COLOUR = "#d9822b"


def _arrays(part: dict[str, Any] | None, key: str) -> np.ndarray | None:
    if not part or part.get(key) is None:
        return None
    a = np.array([[np.nan if v is None else v for v in row] for row in part[key]], dtype=float)
    return a if a.ndim == 2 and a.shape[1] == 3 and len(a) else None


def plot_figure(report: dict[str, Any], name: PlotName) -> Any:
    """The plot as a matplotlib figure (the caller closes it: ``plt.close(fig)``)."""
    if name == "true_vs_predicted":
        return _true_vs_predicted(report)
    if name == "histogram":
        return _histogram(report)
    raise CalibrationError(f"unknown plot {name!r}: use true_vs_predicted or histogram")


def render_plot(report: dict[str, Any], name: PlotName) -> bytes:
    fig = plot_figure(report, name)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _true_vs_predicted(report: dict[str, Any]) -> Any:
    split, validation = report.get("split"), report.get("validation")
    st, sp, ss = _arrays(split, "true_cm"), _arrays(split, "predicted_cm"), _arrays(split, "sd_cm_points")
    vt, vp = _arrays(validation, "true_cm"), _arrays(validation, "predicted_cm")
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.8), constrained_layout=True)
    for k, ax in enumerate(axes):
        lo, hi = np.inf, -np.inf
        if st is not None and sp is not None:
            yerr = 1.96 * ss[:, k] if ss is not None else None
            ax.errorbar(
                st[:, k],
                sp[:, k],
                yerr=yerr,
                fmt="o",
                ms=2.5,
                color=_SPLIT_COLOUR,
                ecolor="#b8cbe3",
                elinewidth=0.8,
                alpha=0.8,
                label="test points (70/30 split), 95 % interval",
            )
            lo, hi = min(lo, np.nanmin(st[:, k])), max(hi, np.nanmax(st[:, k]))
        if vt is not None and vp is not None:
            ax.plot(vt[:, k], vp[:, k], "D", ms=6, color=_VALIDATION_COLOUR, label="validation fixations")
            lo, hi = min(lo, np.nanmin(vt[:, k])), max(hi, np.nanmax(vt[:, k]))
        if np.isfinite(lo):
            pad = 0.05 * (hi - lo + 1.0)
            ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="#888", lw=1, ls="--")
        ax.set_xlabel(f"true {_AXES[k]} [cm]")
        ax.set_ylabel(f"predicted {_AXES[k]} [cm]")
        ax.set_title(f"{_AXES[k].upper()} axis")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=2, bbox_to_anchor=(0.5, -0.02), frameon=False)
        fig.get_layout_engine().set(rect=(0, 0.08, 1, 0.92))  # type: ignore[union-attr, call-arg]
    return fig


def _histogram(report: dict[str, Any]) -> Any:
    fig, ax = plt.subplots(figsize=(6.5, 3.8), constrained_layout=True)
    drawn = False
    for part_name, colour, label in (
        ("split", _SPLIT_COLOUR, "test points (70/30 split)"),
        ("validation", _VALIDATION_COLOUR, "validation fixations"),
    ):
        part = report.get(part_name)
        t, p = _arrays(part, "true_cm"), _arrays(part, "predicted_cm")
        if t is None or p is None:
            continue
        err = np.linalg.norm(p - t, axis=1)
        err = err[np.isfinite(err)]
        if not len(err):
            continue
        bins = np.linspace(0, max(6.0, float(np.max(err)) * 1.05), 30).tolist()
        # Each point weighs 1/n: a bar's height is the share of that set's points in it, and
        # a set's bars add up to 1 (a density would exceed 1 for bins narrower than 1 cm).
        ax.hist(
            err,
            bins=bins,
            weights=np.full(len(err), 1.0 / len(err)),
            color=colour,
            alpha=0.6,
            label=f"{label} ({len(err)}): mean {err.mean():.2f} cm",
        )
        drawn = True
    ax.axvline(4.0, color="#b33", lw=1, ls="--", label="4 cm")
    ax.yaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(xmax=1.0, decimals=0))
    ax.set_xlabel("Euclidean error [cm]")
    ax.set_ylabel("share of the set's points")
    ax.set_title("Calibration error")
    ax.grid(alpha=0.3)
    if drawn:
        ax.legend(frameon=False)
    return fig
