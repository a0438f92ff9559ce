"""``report.md`` of a run directory, with PNG plots of the losses, the open-loop action error and
the success rate.

Rebuilt from ``config.json``, ``metrics.jsonl`` and ``checkpoints/`` alone, so it can be written
at every evaluation, at the end, or afterwards (``isp.train.report.write_report(run_dir)``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from isp.atomic import atomic_write_text
from isp.train.metrics import read_metrics

REPORT_FILE = "report.md"
LOSS_PLOT = "plots/loss.png"
ACTION_ERROR_PLOT = "plots/action_error.png"
SUCCESS_PLOT = "plots/success.png"
#: the action error's window sets: record prefix, label, colour (the loss plot's colours)
ERROR_SPLITS = (("val", "validation windows", "tab:orange"), ("train_windows", "training windows", "tab:blue"))


def _plot_losses(records: list[dict[str, Any]], path: Path) -> bool:
    train = [(r["step"], r["train/loss"]) for r in records if r["kind"] == "train" and "train/loss" in r]
    epochs = [r for r in records if r["kind"] == "epoch"]
    val = [(r["step"], r["val/loss"]) for r in epochs if r.get("val/loss") is not None]
    epoch_train = [(r["step"], r["train/loss"]) for r in epochs if r.get("train/loss") is not None]
    if not train and not val:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=110)
    if train:
        ax.plot(*zip(*train), color="tab:blue", alpha=0.35, lw=0.8, label="train (logged steps)")
    if epoch_train:
        ax.plot(*zip(*epoch_train), color="tab:blue", lw=1.6, label="train (epoch mean)")
    if val:
        ax.plot(*zip(*val), color="tab:orange", lw=1.6, marker="o", ms=3, label="validation")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return True


def _plot_action_error(errors: list[dict[str, Any]], path: Path) -> None:
    """Position error, rotation error and gripper accuracy against the step, one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        ("pos_err_mm", "position error (mm)"),
        ("rot_err_deg", "rotation error (deg)"),
        ("gripper_acc", "gripper accuracy"),
    )
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(6.4, 6.4), dpi=110)
    for ax, (key, label) in zip(axes, panels):
        for prefix, name, colour in ERROR_SPLITS:
            points = [(r["step"], r[f"{prefix}/{key}"]) for r in errors if f"{prefix}/{key}" in r]
            if points:
                ax.plot(*zip(*points), color=colour, lw=1.6, marker="o", ms=3, label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_ylim(-0.03, 1.03)
    axes[-1].set_xlabel("optimiser step")
    axes[0].legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _action_error_lines(last: dict[str, Any]) -> list[str]:
    """The action-error section's table: the figures of each window set in the record ``last``."""
    lines = [
        "## Open-loop action error",
        "",
        (
            f"Sampled action chunks against the recorded ones on fixed windows (no augmentation), "
            f"latest after epoch {last['epoch'] + 1} (step {last['step']}):"
        ),
        "",
        "| windows | position error | rotation error | gripper accuracy |",
        "|---|---|---|---|",
    ]
    for prefix, name, _ in ERROR_SPLITS:
        if f"{prefix}/pos_err_mm" in last:
            lines.append(
                f"| {name} ({last['windows'][prefix]}) | {last[f'{prefix}/pos_err_mm']:.1f} mm | {last[f'{prefix}/rot_err_deg']:.1f}° "
                f"| {100 * last[f'{prefix}/gripper_acc']:.1f}% |"
            )
    return [*lines, ""]


def _plot_success(evals: list[dict[str, Any]], path: Path) -> bool:
    if not evals:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.2), dpi=110)
    ax.plot(
        [r["epoch"] + 1 for r in evals], [100 * r["eval/success_rate"] for r in evals], marker="o", color="tab:green"
    )
    ax.set_xlabel("epoch")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return True


def format_duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def write_report(run_dir: str | Path, status: str = "running", extra: dict[str, Any] | None = None) -> Path:
    """Write ``report.md`` (and its plots) for ``run_dir``; ``status``: "running", "finished" or "stopped at its time limit"."""
    run_dir = Path(run_dir)
    config = json.loads((run_dir / "config.json").read_text())
    records = read_metrics(run_dir)
    epochs = [r for r in records if r["kind"] == "epoch"]
    evals = [r for r in records if r["kind"] == "eval"]
    errors = [r for r in records if r["kind"] == "action_error"]
    train = config["train"]
    data = config["data"]
    lines = [
        f"# Training report: {config['policy']}" + (f" (preset {config['preset']})" if config.get("preset") else ""),
        "",
    ]
    info = extra or {}
    rows = [
        ("status", status + (f" ({info['stopped']})" if info.get("stopped") else "")),
        ("dataset", f"`{data['path']}`" + (f", first {data['n_demos']} demos" if data.get("n_demos") else "")),
        ("policy parameters", f"{info['n_parameters']:,}" if "n_parameters" in info else None),
        ("training windows / validation windows", info.get("dataset_sizes")),
        ("epochs done", f"{epochs[-1]['epoch'] + 1} of {info.get('epochs', '?')}" if epochs else "0"),
        ("optimiser steps", str(epochs[-1]["step"]) if epochs else "0"),
        (
            "global batch",
            f"{train['batch_size']}" + (f" ({info['world_size']} processes)" if info.get("world_size", 1) > 1 else ""),
        ),
        ("device", info.get("device")),
        ("wall time", format_duration(info["wall_time_s"]) if "wall_time_s" in info else None),
        ("seed", str(train["seed"])),
    ]
    lines += ["| | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows if v is not None] + [""]
    if epochs:
        last = epochs[-1]
        lines += ["## Losses", ""]
        summary = f"Last epoch: train loss {last['train/loss']:.4g}"
        if last.get("val/loss") is not None:
            best_val = min((r for r in epochs if r.get("val/loss") is not None), key=lambda r: r["val/loss"])
            summary += f", validation loss {last['val/loss']:.4g} (best {best_val['val/loss']:.4g} at epoch {best_val['epoch'] + 1})"
        lines += [summary + ".", ""]
        if _plot_losses(records, run_dir / LOSS_PLOT):
            lines += [f"![losses]({LOSS_PLOT})", ""]
    if errors:
        _plot_action_error(errors, run_dir / ACTION_ERROR_PLOT)
        lines += [*_action_error_lines(errors[-1]), f"![action error]({ACTION_ERROR_PLOT})", ""]
    lines += ["## Evaluations", ""]
    if evals:
        best = max(evals, key=lambda r: (r["eval/success_rate"], -r["epoch"]))
        lines += [
            (
                f"Best success rate {100 * best['eval/success_rate']:.1f}% at epoch {best['epoch'] + 1} "
                f"(task `{best['task']}`, {best['episodes']} episodes, seeds from {best['seed']})."
            ),
            "",
            "| epoch | step | success | episodes | mean episode length | videos |",
            "|---|---|---|---|---|---|",
        ]
        for r in evals:
            videos = ", ".join(f"[{Path(v).name}]({v})" for v in r.get("videos", [])) or "-"
            length = f"{r['eval/mean_length']:.0f}" if r.get("eval/mean_length") is not None else "-"
            lines.append(
                f"| {r['epoch'] + 1} | {r['step']} | {100 * r['eval/success_rate']:.1f}% | {r['episodes']} | {length} | {videos} |"
            )
        lines.append("")
        if _plot_success(evals, run_dir / SUCCESS_PLOT):
            lines += [f"![success rate]({SUCCESS_PLOT})", ""]
    else:
        lines += [
            "No simulator evaluation yet"
            + (
                " (rollouts are off: train.rollout_every=0 or no evaluation task)."
                if train.get("rollout_every") == 0
                else "."
            ),
            "",
        ]
    ckpt_root = run_dir / "checkpoints"
    if ckpt_root.is_dir():
        lines += ["## Checkpoints", ""]
        for child in sorted(ckpt_root.iterdir()):
            if child.is_dir() and not child.name.startswith("."):
                lines.append(
                    f"- `checkpoints/{child.name}/` (load with `isp.load_policy`, evaluate with `isp eval --checkpoint`)"
                )
        lines.append("")
    lines += [
        "Full configuration: `config.json`; every logged value: `metrics.jsonl`; TensorBoard: `tensorboard/`.",
        "",
    ]
    path = run_dir / REPORT_FILE
    atomic_write_text(path, "\n".join(lines))
    return path
