"""What each cell of a study costs on this device, from measured step times.

    python benchmarks/protocol_cost.py configs/paper_protocol.json --data-dir runs/paper/data --device cuda --workers 8
    python benchmarks/protocol_cost.py runs/cpu_study/study.json --data-dir runs/cpu_study/data

For every cell of the spec (task x demos x method; seeds repeat it) whose task has demos on disk
(``--data-dir`` holds the study's ``<task>_<S>px.hdf5`` files, or name one with ``--data TASK=PATH``;
``isp generate`` writes them), the cell's own configuration (the study's overrides, presets and
trainer defaults, built as ``isp study`` builds it) gives

    training windows  sum over the training demos of L - horizon + pad_after + n_obs_steps
    steps             epochs x ceil(windows / batch), capped by the spec's step budget
    training          steps x the measured training step (forward, backward, AdamW at the cell's batch)
    evaluations       ceil(epochs run / rollout_every), each of ``episodes`` episodes on ``workers``
                      simulator workers: ceil(episodes / workers) x horizon x (simulator step +
                      predict_action / n_action_steps)

``predict_action`` (batch 1, the policy's own sampler) and the training step are timed by
``compare_speed.time_policy`` on ``--device``; the simulator step is timed here on the CPU at the
study's image size. The evaluation figure counts every episode to the horizon (a success ends one
early) and leaves out the workers' start-up (seconds); validation losses and action-error checks
are not counted (a few forward passes per epoch). A wall-time budget (``minutes``) is reported as it is.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from compare_speed import time_policy

from isp.data.dataset import split_episodes
from isp.data.reader import data_group, open_hdf5, select_demos
from isp.data.sequence import window_counts
from isp.errors import DatasetError
from isp.policies.base import policy_class
from isp.sim.agents import HoldAgent
from isp.sim.env import make_env
from isp.sim.tasks import task_spec
from isp.train.config import build_run_config, resolve_rollout_every
from isp.train.learner import plan_steps
from isp.train.study import StudySpec, cell_overrides, cells, dataset_path


def demo_lengths(path: Path, filter_key: str | None, n_demos: int) -> np.ndarray:
    """(n_demos,) steps of the first ``n_demos`` demos of an HDF5 file, as a run selects them."""
    with open_hdf5(path) as f:
        group = data_group(f, str(path))
        return np.array([group[name]["actions"].shape[0] for name in select_demos(f, str(path), filter_key, n_demos)])


def simulator_step_s(task: str, image_size: int, steps: int) -> float:
    """Seconds per simulator step (physics, controller and the wrist camera's render) holding the pose."""
    env = make_env(task, image_size=image_size)
    try:
        env.reset(seed=0)
        agent = HoldAgent()
        agent.bind(env, 0)
        hold = agent.act({})[0]
        env.step(hold)  # the first step builds the renderer's context
        start = time.perf_counter()
        for _ in range(steps):
            env.step(hold)
        return (time.perf_counter() - start) / steps
    finally:
        env.close()


def cell_cost(
    run, cell, lengths: np.ndarray, timing: dict, sim_step_s: float, workers: int, minutes: float | None
) -> tuple[int, int, float, int, float]:
    """(training windows, steps, training s, evaluations, evaluation s) of one cell (module docstring)."""
    train, dc = run.train, run.data
    train_eps, _ = split_episodes(len(lengths), dc.val_fraction, dc.split_seed)
    windows = int(
        np.clip(window_counts(lengths[train_eps], dc.n_obs_steps, dc.horizon, dc.resolved_pad_after), 0, None).sum()
    )
    plan = plan_steps(train, cell.demos, math.ceil(windows / train.batch_size))
    epochs_run = math.ceil(plan.total_steps / plan.steps_per_epoch)
    every = resolve_rollout_every(train, cell.demos)
    evaluations = math.ceil(epochs_run / every) if every and train.n_eval_episodes else 0
    horizon = train.eval_horizon or task_spec(cell.task).horizon
    episode_s = horizon * (sim_step_s + timing["infer_s"] / dc.n_action_steps)
    eval_s = evaluations * math.ceil(train.n_eval_episodes / workers) * episode_s
    train_s = 60 * minutes if minutes is not None else plan.total_steps * timing["train_s"]
    return windows, plan.total_steps, train_s, evaluations, eval_s


def hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h" if seconds >= 3600 else f"{seconds / 60:.1f} min"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("spec", help="a study spec: configs/paper_protocol.json or OUT/study.json")
    parser.add_argument("--data-dir", type=Path, help="folder of the study's <task>_<S>px.hdf5 files")
    parser.add_argument("--data", nargs="+", default=[], metavar="TASK=PATH", help="demos of one task")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--workers", type=int, default=None, help="simulator workers (default: the spec's)")
    parser.add_argument("--repeats", type=int, default=2, help="timed runs after the warm-up (median)")
    parser.add_argument("--sim-steps", type=int, default=100, help="timed simulator steps per task")
    parser.add_argument("--methods", nargs="+", default=None, help="only these of the spec's methods")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    spec = StudySpec.from_dict(json.loads(Path(args.spec).read_text()))
    if args.methods:
        unknown = sorted(set(args.methods) - set(spec.methods))
        if unknown:
            parser.error(f"{unknown} not among the spec's methods {list(spec.methods)}")
        spec = dataclasses.replace(spec, methods=tuple(m for m in spec.methods if m in args.methods))
    workers = args.workers or spec.workers
    data = {task: Path(path) for task, _, path in (item.partition("=") for item in args.data)}
    for task in spec.tasks:
        if task not in data and args.data_dir is not None:
            data[task] = args.data_dir / dataset_path(Path(), spec, task).name
    tasks = [t for t in spec.tasks if t in data and data[t].is_file()]
    missing = [t for t in spec.tasks if t not in tasks]
    if not tasks:
        parser.error(f"no demos for any task of {args.spec} (give --data-dir or --data TASK=PATH)")
    device = torch.device(args.device)
    label = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    print(f"device: {label}; torch {torch.__version__}; {workers} simulator worker(s); spec {args.spec}")
    if missing:
        print(f"no demos on disk, skipped: {', '.join(missing)}")

    sim_s = {task: simulator_step_s(task, spec.image_size, args.sim_steps) for task in tasks}
    print("simulator step: " + ", ".join(f"{t} {1000 * s:.1f} ms" for t, s in sim_s.items()), flush=True)
    timing: dict[str, dict] = {}
    rows = []
    for cell in (c for c in cells(spec) if c.seed == spec.seeds[0] and c.task in tasks):
        run = build_run_config(
            cell.policy,
            data[cell.task],
            n_demos=cell.demos,
            preset=cell.preset,
            overrides=cell_overrides(spec, cell, None),
        )
        train, dc = run.train, run.data
        try:
            lengths = demo_lengths(data[cell.task], dc.filter_key, cell.demos)  # as the cell selects them
        except DatasetError as exc:
            print(f"  skipped {cell.name}: {exc}")
            continue
        if cell.method not in timing:
            torch.manual_seed(0)
            policy = policy_class(cell.policy)(run.policy_config).to(device)
            timing[cell.method] = time_policy(policy, train.batch_size, args.repeats, device)
            t = timing[cell.method]
            print(
                f"  measured {cell.method}: predict_action {t['infer_s']:.3f} s, training step {t['train_s']:.3f} s "
                f"at batch {train.batch_size}",
                flush=True,
            )
        t = timing[cell.method]
        rows.append((cell, *cell_cost(run, cell, lengths, t, sim_s[cell.task], workers, spec.minutes)))

    print(
        "\n| task | demos | method | training windows | steps | training | evaluations | evaluation (episodes to the horizon) | cell |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for cell, windows, steps, train_s, evaluations, eval_s in rows:
        print(
            f"| {cell.task} | {cell.demos} | {cell.method} | {windows} | {steps} | {hours(train_s)} | {evaluations} "
            f"| {hours(eval_s)} | {hours(train_s + eval_s)} |"
        )
    total = len(spec.seeds) * sum(r[3] + r[5] for r in rows)
    print(
        f"\n{len(rows) * len(spec.seeds)} cells ({len(spec.seeds)} seeds) on {', '.join(tasks)}: {hours(total)} "
        f"on this device, one cell at a time."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
