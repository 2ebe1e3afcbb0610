"""Figures of planned segments: position, velocity, acceleration and jerk against time, with the
limits, the units and each row's feasibility on the figure.

Units: times are seconds; positions are in the file's unit, named with `--units` (for example
`rad`, `deg`, `mm`), and the other rows follow it (`rad/s`, `rad/s²`, `rad/s³`). Without
`--units` the axes say `units`, `units/s`, ... SVG output keeps its text as text, so figures
can be searched and edited.
"""

from __future__ import annotations

import sys
from typing import Any, NamedTuple

QUANTITIES = ("position", "velocity", "acceleration", "jerk")
LIMITS = (None, "vmax", "amax", "jmax")
VIOLATIONS = (None, "velocity_violation", "acceleration_violation", "jerk_violation")
INFEASIBLE_COLOUR = "#c0392b"


class Panel(NamedTuple):
    """One column of a segment figure.

    Attributes:
      title: what the column shows, for example the row's id and number.
      problem: the row's `SegmentProblem` (scalar fields).
      curves: [(label, coeffs), ...] drawn on the same axes.
      violations: per limit the relative excess ({"velocity_violation": ..., ...}) of the
        planner's certificate, or None; a column with any excess > 0 is marked infeasible.
    """

    title: str
    problem: Any
    curves: list
    violations: dict | None = None


def axis_labels(units: str | None) -> list[str]:
    """The y labels of the four rows: `position (rad)`, `velocity (rad/s)`, ..."""
    u = units or "units"
    return [f"{q} ({u}{s})" for q, s in zip(QUANTITIES, ("", "/s", "/s²", "/s³"), strict=True)]


def infeasible_note(violations: dict | None) -> str | None:
    """`infeasible: acceleration +3.2 %, jerk +1 %`, or None where every limit holds."""
    if not violations:
        return None
    parts = [
        f"{name.split('_')[0]} +{100 * float(violations[name]):.3g} %"
        for name in VIOLATIONS[1:]
        if float(violations.get(name, 0.0)) > 0
    ]
    return "infeasible: " + ", ".join(parts) if parts else None


def matplotlib_pyplot():
    """pyplot with a file backend, or None (with a note on stderr) when not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(
            "jaxqpso: matplotlib is not installed, so no figures are drawn "
            "(install it with: pip install 'jaxqpso[plot]')",
            file=sys.stderr,
        )
        return None
    plt.rcParams["svg.fonttype"] = "none"
    return plt


def segment_figure(plt, panels: list[Panel], *, units: str | None = None, title=None):
    """A 4 x len(panels) figure: one column per panel; the limits dashed and in the legend,
    infeasible columns titled and framed in red."""
    import numpy as np

    import jaxqpso

    cols = len(panels)
    fig, axes = plt.subplots(4, cols, figsize=(3.8 * cols + 1.0, 9.0), sharex="col", squeeze=False)
    for c, panel in enumerate(panels):
        problem = panel.problem
        t = np.linspace(0.0, float(problem.duration), 201)
        for label, coeffs in panel.curves:
            values = jaxqpso.evaluate(problem, np.asarray(coeffs), t)
            for r, y in enumerate(values):
                axes[r, c].plot(t, np.asarray(y), label=label, lw=1.2)
        note = infeasible_note(panel.violations)
        for r, limit in enumerate(LIMITS):
            ax = axes[r, c]
            ax.grid(alpha=0.3)
            if limit is not None:
                lim = float(getattr(problem, limit))
                ax.axhline(lim, color="k", ls="--", lw=0.8, label=f"±{limit} = {lim:g}")
                ax.axhline(-lim, color="k", ls="--", lw=0.8)
            ax.legend(loc="best", fontsize="x-small")
            if note is not None:
                for spine in ax.spines.values():
                    spine.set_color(INFEASIBLE_COLOUR)
                    spine.set_linewidth(1.5)
        heading = panel.title if note is None else f"{panel.title}\n{note}"
        axes[0, c].set_title(
            heading, fontsize="medium", color="k" if note is None else INFEASIBLE_COLOUR
        )
        axes[-1, c].set_xlabel("time (s)")
    for r, label in enumerate(axis_labels(units)):
        axes[r, 0].set_ylabel(label)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_segments(path: str, panels: list[Panel], *, units: str | None = None, title=None) -> bool:
    """Draws `segment_figure` into `path` (.png, .pdf or .svg); False without matplotlib."""
    plt = matplotlib_pyplot()
    if plt is None:
        return False
    fig = segment_figure(plt, panels, units=units, title=title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")
    return True
