"""A sweep's report: sweep.md with the metrics by grid point, against each random axis, and where runs failed.

:func:`sweep_response` computes everything from the rows of runs.csv (``rcm_cosim.app.sweep``): each
metric's values of the finished (``ok``) runs per grid point and their statistics, and the runs that
failed or diverged; the ``*_plot`` functions draw it into given axes (or new ones) and return the figure;
:func:`write_sweep_report` writes sweep.md and its figures into the sweep's folder:

- ``sweep-by-point.png``: box plots of each metric per grid point (the box spans the quartiles, the
  whiskers 1.5 times the interquartile range, Matplotlib's default; every run is also a dot);
- ``sweep-vs-<axis>.png``: each metric against one random axis, a colour per grid point;
- ``sweep-status.png``: ok, failed and diverged runs per grid point.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rcm_cosim.app.sweep import METRICS, STATUSES  # noqa: E402
from rcm_cosim.reporting.plots import legend_outside, save  # noqa: E402
from rcm_cosim.scenario.sweep import Sweep  # noqa: E402

__all__ = ["SweepResponse", "metric_by_point_plot", "metric_vs_axis_plot", "status_plot", "sweep_response",
           "write_sweep_report"]

#: Units of the metrics, for labels.
UNITS = {"rmse_traj_mm": "mm", "rmse_rcm_mm": "mm", "max_traj_mm": "mm", "max_rcm_mm": "mm",
         "peak_wall_force_n": "N", "rms_wall_force_n": "N"}


@dataclass(frozen=True)
class SweepResponse:
    """What the report shows of a sweep's rows.

    Attributes
    ----------
    points : list of str
        Label of each grid point (its values), in point order.
    metrics : tuple of str
        The metrics some finished run has (of :data:`rcm_cosim.app.sweep.METRICS`).
    values : dict
        ``values[metric][point]``: the metric of that point's ok runs (list, in run order).
    axes : dict
        ``axes[axis][point]``: the random axis' value of those same runs (list, aligned with values).
    stats : dict
        ``stats[metric][point]``: ``{"n", "mean", "std", "min", "median", "max"}`` (std: ddof = 1,
        None for fewer than two; all None without a finished run).
    counts : dict
        ``counts[point][status]``: runs of each status.
    failures : list of dict
        ``{"index", "point", "status", "message"}`` of every run that did not finish (message: its
        first line).
    total : int
        Rows given.
    """

    points: list
    metrics: tuple
    values: dict
    axes: dict
    stats: dict
    counts: dict
    failures: list = field(default_factory=list)
    total: int = 0


def _point_label(sweep: Sweep, row: dict) -> str:
    if not sweep.grid:
        return "all runs"
    return ", ".join(f"{name.rsplit('.', 1)[-1]} = {row[name]}" for name in sweep.grid)


def _stats(vals: list) -> dict:
    if not vals:
        return dict.fromkeys(("n", "mean", "std", "min", "median", "max")) | {"n": 0}
    return {"n": len(vals), "mean": statistics.fmean(vals), "std": statistics.stdev(vals) if len(vals) > 1 else None,
            "min": min(vals), "median": statistics.median(vals), "max": max(vals)}


def sweep_response(sweep: Sweep, rows: list) -> SweepResponse:
    """The report's numbers from the rows of runs.csv (dicts with the columns of
    :func:`rcm_cosim.app.sweep.columns`)."""
    labels = {}
    for r in sorted(rows, key=lambda r: r["point"]):
        labels.setdefault(r["point"], _point_label(sweep, r))
    points = list(labels.values())
    ok = [r for r in rows if r["status"] == "ok"]
    metrics = tuple(m for m in METRICS if any(_finite(r.get(m)) for r in ok))
    values = {m: {p: [] for p in points} for m in metrics}
    axes = {a: {p: [] for p in points} for a in sweep.random}
    for r in ok:
        p = labels[r["point"]]
        for m in metrics:
            values[m][p].append(float(r[m]) if _finite(r.get(m)) else math.nan)
        for a in sweep.random:
            axes[a][p].append(r[a])
    stats = {m: {p: _stats([v for v in values[m][p] if math.isfinite(v)]) for p in points} for m in metrics}
    counts = {p: dict.fromkeys(STATUSES, 0) for p in points}
    failures = []
    for r in rows:
        counts[labels[r["point"]]][r["status"]] += 1
        if r["status"] != "ok":
            failures.append({"index": r["index"], "point": labels[r["point"]], "status": r["status"],
                             "message": (r.get("message") or "").splitlines()[0] if r.get("message") else ""})
    return SweepResponse(points, metrics, values, axes, stats, counts, failures, len(rows))


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _label(metric: str) -> str:
    return f"{metric.rsplit('_', 1)[0]} [{UNITS.get(metric, '-')}]"


def metric_by_point_plot(response: SweepResponse, metric: str, ax=None):
    """Box plot of ``metric`` per grid point, every finished run a dot; returns the figure."""
    fig, ax = _axes(ax)
    data = [response.values[metric][p] for p in response.points]
    pos = np.arange(1, len(data) + 1)
    shown = [d if d else [math.nan] for d in data]
    ax.boxplot(shown, positions=pos, widths=0.5, showfliers=False)
    for x, d in zip(pos, data):
        ax.plot(np.full(len(d), x) + np.linspace(-0.12, 0.12, len(d)) if d else [], d, ".", color="C0", alpha=0.6)
    ax.set_xticks(pos, response.points, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel(_label(metric))
    return fig


def metric_vs_axis_plot(response: SweepResponse, metric: str, axis: str, ax=None):
    """``metric`` against random axis ``axis``, a colour per grid point; returns the figure."""
    fig, ax = _axes(ax)
    for i, p in enumerate(response.points):
        x, y = response.axes[axis][p], response.values[metric][p]
        if x:
            ax.plot(x, y, "o", ms=4, color=f"C{i % 10}", label=p)
    ax.set_xlabel(axis)
    ax.set_ylabel(_label(metric))
    return fig


def status_plot(response: SweepResponse, ax=None):
    """Runs of each status per grid point (stacked bars); returns the figure."""
    fig, ax = _axes(ax)
    pos = np.arange(len(response.points))
    bottom = np.zeros(len(pos))
    for status, colour in zip(STATUSES, ("C2", "C3", "C1")):
        n = np.array([response.counts[p][status] for p in response.points], dtype=float)
        ax.bar(pos, n, bottom=bottom, color=colour, label=status)
        bottom += n
    ax.set_xticks(pos, response.points, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("runs")
    legend_outside(ax)
    return fig


def _axes(ax):
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
        return fig, ax
    return ax.figure, ax


def _grid_figure(n: int):
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig, axs = plt.subplots(rows, cols, figsize=(6 * cols, 3.6 * rows), squeeze=False, layout="constrained")
    for ax in axs.flat[n:]:
        ax.set_visible(False)
    return fig, list(axs.flat[:n])


def _figures(sweep: Sweep, response: SweepResponse, out: Path) -> list[Path]:
    files = []
    shown = [m for m in response.metrics if m.startswith(("rmse", "peak"))] or list(response.metrics)
    if shown:
        fig, axs = _grid_figure(len(shown))
        for m, ax in zip(shown, axs):
            metric_by_point_plot(response, m, ax)
        fig.suptitle(f"{sweep.name}: metrics of the finished runs by grid point")
        files.append(out / "sweep-by-point.png")
        save(fig, files[-1])
        for axis in sweep.random:
            fig, axs = _grid_figure(len(shown))
            for m, ax in zip(shown, axs):
                metric_vs_axis_plot(response, m, axis, ax)
            legend_outside(axs[-1], fontsize=7)
            fig.suptitle(f"{sweep.name}: metrics against {axis}")
            files.append(out / f"sweep-vs-{axis}.png")
            save(fig, files[-1])
    fig = status_plot(response)
    fig.suptitle(f"{sweep.name}: runs by status")
    files.append(out / "sweep-status.png")
    save(fig, files[-1])
    return files


def _num(v) -> str:
    return "–" if v is None else f"{v:.4g}"


def _markdown(sweep: Sweep, response: SweepResponse, figures: list[Path]) -> str:
    lines = [f"# Sweep {sweep.name}", "", sweep.description, "",
             f"Sweep file `{sweep.source}`; base scenario `{sweep.scenario_ref}`; {len(sweep)} runs "
             f"({sweep.points} grid points x {sweep.samples} samples, seed {sweep.seed}); {response.total} in "
             f"runs.csv: " + ", ".join(f"{sum(c[s] for c in response.counts.values())} {s}" for s in STATUSES)
             + ".", ""]
    if sweep.fixed:
        lines += ["Fixed for every run: " + ", ".join(f"`{k} = {v!r}`" for k, v in sweep.fixed.items()) + ".", ""]
    lines += ["Grid axes: " + (", ".join(f"`{k}` in {list(v)}" for k, v in sweep.grid.items()) or "none") + ". "
              "Random axes (one draw per sample, the same draws at every grid point): "
              + (", ".join(f"`{k}` {d} {list(p)}" for k, (d, p) in sweep.random.items()) or "none") + ".", ""]
    for m in response.metrics:
        lines += [f"## {_label(m)}", "", "| grid point | n | mean | std | min | median | max |",
                  "|---|---|---|---|---|---|---|"]
        for p in response.points:
            s = response.stats[m][p]
            lines.append(f"| {p} | {s['n']} | {_num(s['mean'])} | {_num(s['std'])} | {_num(s['min'])} | "
                         f"{_num(s['median'])} | {_num(s['max'])} |")
        lines.append("")
    lines += ["Statistics over the finished (ok) runs of each grid point; std: sample standard deviation (ddof = 1).",
              "", "## Figures", ""]
    lines += [f"![{f.stem}]({f.name})" for f in figures]
    lines += ["", "## Runs that did not finish", ""]
    if not response.failures:
        lines.append("None.")
    else:
        lines += ["| run | grid point | status | message |", "|---|---|---|---|"]
        lines += [f"| {f['index']} | {f['point']} | {f['status']} | {f['message'].replace('|', '/')} |"
                  for f in response.failures]
    return "\n".join(lines) + "\n"


def write_sweep_report(sweep: Sweep, rows: list, out_dir) -> Path:
    """Write sweep.md and its figures (module docstring) into ``out_dir``; returns sweep.md's path."""
    out = Path(out_dir)
    response = sweep_response(sweep, rows)
    figures = _figures(sweep, response, out)
    path = out / "sweep.md"
    path.write_text(_markdown(sweep, response, figures), encoding="utf-8")
    return path
