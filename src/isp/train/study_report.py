"""The study's table and plots from its cell records (:func:`isp.train.study.cell_result`).

``results.md``: one row per method, one column per task and demo count, each entry the mean and
the spread (sample standard deviation) over seeds of the max-over-training success, with the seed
count, plus the method's mean wall time over its cells; after each (task, demos) column, one per
frame rotation (the cells' best checkpoints in that rotated frame, ``frame_rotation_success``), the
same way.
``success_vs_demos.png``: that mean against the demo
count, one panel per task (both plots only once some cell has been evaluated). ``success_vs_time.png``: every evaluation's success against the cell's
training wall time, averaged over seeds at each evaluation index, at the largest demo count.
``learning_curves.png``: per task at its largest demo count, success against steps and against
wall time and the open-loop position error against steps, each seed and the mean over seeds.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

from isp.atomic import atomic_write_text


def _groups(results: list[dict[str, Any]]) -> dict[tuple[str, str, int], list[dict[str, Any]]]:
    groups: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    for record in results:
        groups.setdefault((record["method"], record["task"], record["demos"]), []).append(record)
    return groups


def _over_seeds(values: list[float | None]) -> dict[str, Any]:
    """Mean (None without values), sample standard deviation (0 for one) and count of the values given."""
    given = [v for v in values if v is not None]
    return {
        "seeds": len(given),
        "mean": statistics.fmean(given) if given else None,
        "spread": statistics.stdev(given) if len(given) > 1 else 0.0,
    }


def summarize(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (method, task, demos): mean, spread and count over seeds of the best success, the same
    per frame rotation (``rotations``), and each seed's wall time (``walls_s``)."""
    specs = list(dict.fromkeys(spec for r in results for spec in r.get("frame_rotation_success", {})))
    rows = []
    for (method, task, demos), records in _groups(results).items():
        rows.append(
            {
                "method": method,
                "task": task,
                "demos": demos,
                **_over_seeds([r["best_success"] for r in records]),
                "rotations": {
                    spec: _over_seeds([r.get("frame_rotation_success", {}).get(spec) for r in records])
                    for spec in specs
                },
                "walls_s": [r["wall_s"] for r in records],
            }
        )
    return rows


def _entry(stats: dict[str, Any] | None) -> str:
    if stats is None or stats["mean"] is None:
        return "-"
    return f"{100 * stats['mean']:.0f} ± {100 * stats['spread']:.0f} ({stats['seeds']})"


def format_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: methods down, (task, demos) across (tasks in the order of ``rows``, demos rising),
    each followed by its frame-rotation columns;
    ``mean ± spread (n)`` in percent (rotation columns only where some cell was evaluated in that
    frame). A method's mean is over the unrotated columns that every method has a result in, so a
    partial study compares its methods on the same columns; its wall time per cell is the mean over
    all its cells in the columns it has a result in (each cell counts once, whatever its column's seeds)."""
    tasks = list(dict.fromkeys(r["task"] for r in rows))  # the study's task order
    columns = sorted({(r["task"], r["demos"]) for r in rows}, key=lambda c: (tasks.index(c[0]), c[1]))
    specs = list(dict.fromkeys(spec for r in rows for spec in r["rotations"]))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    index = {(r["method"], r["task"], r["demos"]): r for r in rows}

    def has_mean(method: str, column: tuple[str, int], spec: str | None = None) -> bool:
        row = index.get((method, *column))
        return row is not None and (row if spec is None else row["rotations"][spec])["mean"] is not None

    # a column's rotations: those evaluated for some cell of it; the shared columns: a result for every method
    rotated = {c: [s for s in specs if any(has_mean(m, c, s) for m in methods)] for c in columns}
    shared = [c for c in columns if all(has_mean(m, c) for m in methods)]
    headers = [
        f"{t} {d} demos" + suffix for t, d in columns for suffix in ["", *(f", frame {s}" for s in rotated[t, d])]
    ]
    mean_header = "mean over shared unrotated columns" if specs else "mean over shared columns"
    lines = [
        "| method | " + " | ".join(headers) + f" | {mean_header} | wall time per cell |",
        "|---|" + "---|" * (len(headers) + 2),
    ]
    for method in methods:
        cells, means, walls = [], [], []
        for column in columns:
            row = index.get((method, *column))
            cells.append(_entry(row))
            cells.extend(_entry(None if row is None else row["rotations"][spec]) for spec in rotated[column])
            if has_mean(method, column):
                walls.extend(row["walls_s"])
                if column in shared:
                    means.append(row["mean"])
        overall = f"{100 * statistics.fmean(means):.1f}" if means else "-"
        wall = f"{statistics.fmean(walls) / 60:.1f} min" if walls else "-"
        lines.append(f"| {method} | " + " | ".join(cells) + f" | {overall} | {wall} |")
    return "\n".join(lines) + "\n"


def _per_task_figure(tasks: list[str], draw: Callable[[Any, str], str], xlabel: str, ylabel: str, path: Path) -> None:
    """One panel per task, ``draw(ax, task) -> panel title``; success axis from 0 to 1; saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.0), dpi=100, squeeze=False)
    for ax, task in zip(axes[0], tasks):
        ax.set_title(draw(ax, task))
        ax.set_xlabel(xlabel)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    # every method in the legend, also one that has no result in the last panel
    labelled = {label: handle for ax in axes[0] for handle, label in zip(*ax.get_legend_handles_labels())}
    axes[0][-1].legend(labelled.values(), labelled.keys(), fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_vs_demos(rows: list[dict[str, Any]], path: Path) -> None:
    def draw(ax: Any, task: str) -> str:
        for method in dict.fromkeys(r["method"] for r in rows):
            points = sorted(
                (r["demos"], r["mean"], r["spread"])
                for r in rows
                if r["task"] == task and r["method"] == method and r["mean"] is not None
            )
            if points:
                demos, mean, spread = zip(*points)
                ax.errorbar(demos, mean, yerr=spread, marker="o", ms=3, capsize=2, label=method)
        return task

    _per_task_figure(list(dict.fromkeys(r["task"] for r in rows)), draw, "demos", "max success", path)


def _plot_vs_time(results: list[dict[str, Any]], path: Path) -> None:
    def draw(ax: Any, task: str) -> str:
        mine = [r for r in results if r["task"] == task]
        demos = max(r["demos"] for r in mine)
        for method in dict.fromkeys(r["method"] for r in mine):
            curves = [r["evals"] for r in mine if r["method"] == method and r["demos"] == demos and r["evals"]]
            if curves:
                n = min(len(c) for c in curves)
                minutes = [statistics.fmean(c[i][0] for c in curves) / 60 for i in range(n)]
                ax.plot(
                    minutes,
                    [statistics.fmean(c[i][2] for c in curves) for i in range(n)],
                    marker="o",
                    ms=3,
                    label=method,
                )
        return f"{task}, {demos} demos"

    _per_task_figure(list(dict.fromkeys(r["task"] for r in results)), draw, "training wall time (min)", "success", path)


def _mean_curve(curves: list[list[tuple[float, float]]]) -> tuple[list[float], list[float]]:
    """Point-wise mean of curves over seeds, by index, up to the shortest one."""
    n = min(len(c) for c in curves)
    return (
        [statistics.fmean(c[i][0] for c in curves) for i in range(n)],
        [statistics.fmean(c[i][1] for c in curves) for i in range(n)],
    )


def _error_column(records: list[dict[str, Any]]) -> tuple[int, str]:
    """Which error of ``action_errors`` rows to plot: held-out demos (2) if every row has it, else the
    training windows (3); and the axis label that says which."""
    rows = [row for r in records for row in r.get("action_errors", [])]
    if rows and all(row[2] is not None for row in rows):
        return 2, "open-loop position error, held-out demos (mm)"
    return 3, "open-loop position error, training windows (mm)"


def _plot_learning_curves(results: list[dict[str, Any]], path: Path) -> None:
    """One row per task (its largest demo count): success against optimiser steps, success against
    training wall time, and the open-loop position error against steps; a thin line per seed and the
    mean over seeds (by evaluation index) thick, one colour per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(r["task"] for r in results))
    methods = list(dict.fromkeys(r["method"] for r in results))
    colours = {m: f"C{i % 10}" for i, m in enumerate(methods)}
    fig, axes = plt.subplots(len(tasks), 3, figsize=(10.5, 3.0 * len(tasks)), dpi=100, squeeze=False)
    for row, task in zip(axes, tasks):
        demos = max(r["demos"] for r in results if r["task"] == task)
        mine = [r for r in results if r["task"] == task and r["demos"] == demos]
        column, error_label = _error_column(mine)
        for method in methods:
            seeds = [r for r in mine if r["method"] == method]
            panels = (
                [[(e[1], e[2]) for e in r.get("evals", [])] for r in seeds],
                [[(e[0] / 60, e[2]) for e in r.get("evals", [])] for r in seeds],
                [[(e[1], e[column]) for e in r.get("action_errors", []) if e[column] is not None] for r in seeds],
            )
            for ax, curves in zip(row, panels):
                curves = [c for c in curves if c]
                if not curves:
                    continue
                for curve in curves:
                    ax.plot(*zip(*curve), color=colours[method], lw=0.6, alpha=0.35)
                ax.plot(
                    *_mean_curve(curves),
                    color=colours[method],
                    lw=1.8,
                    marker="o",
                    ms=3,
                    label=f"{method} ({len(curves)} seed{'s' if len(curves) > 1 else ''})",
                )
        for ax, xlabel, ylabel in zip(
            row, ("optimiser steps", "training wall time (min)", "optimiser steps"), ("success", "success", error_label)
        ):
            ax.set_title(f"{task}, {demos} demos", fontsize=9)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(alpha=0.3)
        row[0].set_ylim(-0.03, 1.03)
        row[1].set_ylim(-0.03, 1.03)
        if row[0].get_legend_handles_labels()[0]:
            row[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_study_report(out: Path, results: list[dict[str, Any]]) -> None:
    """``results.md`` and the three plots under ``out``."""
    rows = summarize(results)
    rotated = (
        "\n\nA column \"frame SPEC\": the cells' best checkpoints on the same episodes with the robot's world "
        "frame rotated by SPEC (`isp eval --frame-rotation SPEC`)."
        if any(r["rotations"] for r in rows)
        else ""
    )
    text = (
        "# Study results\n\nMax-over-training success on the fixed evaluation seeds, mean ± spread over "
        "training seeds (number of seeds), in percent. A method's mean is over the columns that every method "
        "has a result in; the wall time per cell is the mean over all its cells."
        + rotated
        + "\n\n"
        + format_table(rows)
    )
    atomic_write_text(Path(out) / "results.md", text)
    if any(r["mean"] is not None for r in rows):  # cells without evaluations have nothing to plot
        _plot_vs_demos(rows, Path(out) / "success_vs_demos.png")
        _plot_vs_time(results, Path(out) / "success_vs_time.png")
        _plot_learning_curves(results, Path(out) / "learning_curves.png")
