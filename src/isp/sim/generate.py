"""Scripted-expert demonstrations written as a robomimic HDF5 file, in parallel and resumable.

Layout (robomimic's HDF5 dataset format, as MimicGen ships it)::

    data                      attrs: env_args (JSON), total (steps over all demos)
    data/demo_<k>             attrs: num_samples, seed, and model-level task state (Square D2's peg)
        obs/robot0_eye_in_hand_image  (T, H, W, 3) uint8, gzip
        obs/robot0_eef_pos            (T, 3)  grip-site position
        obs/robot0_eef_quat           (T, 4)  grip-site orientation xyzw (the controller frame)
        obs/robot0_eef_quat_hand      (T, 4)  robosuite's hand-body orientation xyzw
        obs/robot0_gripper_qpos       (T, 2), obs/robot0_joint_pos (T, 7), obs/object (T, d)
        next_obs/<key>                (T, ...) the observation after each action (robomimic's); an
                                      image key is a virtual dataset over obs/<key>[1:] and
        final_obs/<image key>         (1, H, W, 3) the last frame, so images are stored once
        actions      (T, 7)  absolute [pos, rotvec, gripper] (robosuite's absolute OSC input)
        actions_10d  (T, 10) absolute [pos, R[:,0], R[:,1], gripper]
        push_offsets (T, 3)  only in files generated with pushes (:mod:`isp.sim.pushes`): what was
                             added to each commanded position when it was executed (0: not pushed)
        states (T, S), rewards (T,), dones (T,)
    isp_generation            attrs: the generation settings (JSON); failed_seeds (n,) int64

Demo ``k`` is the k-th successful seed of ``seed, seed + 1, ...`` (failed seeds are recorded and
skipped), whatever the number of workers. Only the parent process writes; each finished demo is
flushed, and a demo group without ``num_samples`` (interrupted while being written) is removed on
resume, so re-running the same command continues without losing or duplicating demos.
"""

from __future__ import annotations

import itertools
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from isp.errors import DatasetError, ISPError
from isp.sim.parallel import ordered_map
from isp.sim.pushes import PushConfig
from isp.sim.rollout import Episode

GENERATION_GROUP = "isp_generation"
# Steps recorded past the first success by default: without them a lift demo ends 1-2 cm up and
# every window near its end is padded with the threshold pose, so policies learn to stop there.
STEPS_AFTER_SUCCESS = 15
IMAGE_COMPRESSION = dict(compression="gzip", compression_opts=4)

_WORKER: dict[str, Any] = {}


def _init_worker(env_kwargs: dict[str, Any], steps_after_success: int, pushes: PushConfig) -> None:
    from isp.sim.env import make_env
    from isp.sim.experts import make_expert

    env = make_env(**env_kwargs)
    _WORKER["env"] = env
    _WORKER["expert"] = make_expert(env)
    _WORKER["steps_after_success"] = steps_after_success
    _WORKER["pushes"] = pushes


def _run_seed(seed: int) -> Episode:
    from isp.sim.rollout import record_expert_episode

    episode = record_expert_episode(
        _WORKER["env"],
        seed,
        expert=_WORKER["expert"],
        steps_after_success=_WORKER["steps_after_success"],
        pushes=_WORKER["pushes"],
    )
    if not episode.success:  # nothing to write: send back a light record
        episode.obs, episode.states = {}, np.zeros((0,))
    return episode


@dataclass
class GenerationSummary:
    path: str
    task: str
    demos: int
    new_demos: int
    attempted: int
    failed: int
    seconds: float

    @property
    def seconds_per_demo(self) -> float:
        return self.seconds / max(self.new_demos, 1)

    def __str__(self) -> str:
        return (
            f"{self.path}: {self.demos} demos of {self.task} ({self.new_demos} new, {self.failed} failed seeds "
            f"of {self.attempted} tried this run), {self.seconds:.1f} s, {self.seconds_per_demo:.2f} s per new demo"
        )


def _settings(
    task: str, seed: int, env_kwargs: dict[str, Any], steps_after_success: int, pushes: PushConfig
) -> dict[str, Any]:
    settings = {
        "task": task,
        "seed": int(seed),
        "env_kwargs": env_kwargs,
        "steps_after_success": int(steps_after_success),
        "format": 2,
    }
    if pushes.enabled:  # files without pushes keep the settings they always had (and resume)
        settings["pushes"] = pushes.to_dict()
    return settings


def _open_output(path: Path, settings: dict[str, Any], env_args: dict[str, Any]) -> h5py.File:
    """Create the file, or re-open one written by the same settings (resuming)."""
    if path.exists():
        try:
            f = h5py.File(path, "a")
        except OSError as exc:
            raise DatasetError(
                f"{path}: exists but cannot be opened as HDF5 ({exc}); remove it or pick another --out"
            ) from exc
        group = f.get(GENERATION_GROUP)
        if group is None or "data" not in f:
            f.close()
            raise DatasetError(f"{path}: exists and was not written by `isp generate`; refusing to add demos to it")
        stored = json.loads(group.attrs["settings"])
        if stored != json.loads(json.dumps(settings)):
            f.close()
            raise DatasetError(
                f"{path}: was generated with different settings ({_diff(stored, settings)}); "
                "use the same command to resume or another --out"
            )
        return f
    path.parent.mkdir(parents=True, exist_ok=True)
    f = h5py.File(path, "w")
    data = f.create_group("data")
    data.attrs["env_args"] = json.dumps(env_args)
    data.attrs["total"] = 0
    group = f.create_group(GENERATION_GROUP)
    group.attrs["settings"] = json.dumps(settings)
    group.create_dataset("failed_seeds", shape=(0,), maxshape=(None,), dtype=np.int64)
    f.flush()
    return f


def _diff(stored: dict[str, Any], wanted: dict[str, Any]) -> str:
    wanted = json.loads(json.dumps(wanted))
    keys = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
    return "; ".join(f"{k}: file {stored.get(k)!r} vs now {wanted.get(k)!r}" for k in keys)


def _drop_incomplete(f: h5py.File) -> None:
    for name in list(f["data"].keys()):
        if "num_samples" not in f["data"][name].attrs:
            del f["data"][name]


def demo_seeds(dataset: str | os.PathLike, n_demos: int | None = None) -> list[int]:
    """The generator seed of each of the first ``n_demos`` demos of an ``isp generate`` file, in demo
    order (a seed whose scripted episode failed has no demo, so demo ``k`` need not be seed ``k``)."""
    with h5py.File(dataset, "r") as f:
        names = sorted(f["data"].keys(), key=lambda name: int(name.split("_")[1]))[:n_demos]
        missing = [name for name in names if "seed" not in f["data"][name].attrs]
        if missing:
            raise DatasetError(f"{dataset}: demos {missing[:3]} have no 'seed' attribute (not written by isp generate)")
        return [int(f["data"][name].attrs["seed"]) for name in names]


def _finished_seeds(f: h5py.File) -> set[int]:
    return {int(f["data"][name].attrs["seed"]) for name in f["data"].keys()}


def write_demo(data: h5py.Group, name: str, episode: Episode) -> None:
    """One demo group; ``num_samples`` is written last and marks the demo complete."""
    group = data.create_group(name)
    group.attrs["seed"] = episode.seed
    for key, value in episode.task_state.items():
        group.attrs[key] = value
    obs = group.create_group("obs")
    for key, value in episode.obs.items():
        if _is_image(value):
            obs.create_dataset(key, data=value, chunks=(1, *value.shape[1:]), **IMAGE_COMPRESSION)
        else:
            obs.create_dataset(key, data=value)
    _write_next_obs(group, episode)
    group.create_dataset("actions", data=episode.actions)
    group.create_dataset("actions_10d", data=episode.actions_10d)
    group.create_dataset("states", data=episode.states)
    group.create_dataset("rewards", data=episode.rewards)
    group.create_dataset("dones", data=episode.dones)
    if episode.push_offsets is not None:
        group.create_dataset("push_offsets", data=episode.push_offsets)
    group.attrs["num_samples"] = episode.num_samples


def _is_image(value: np.ndarray) -> bool:
    return value.dtype == np.uint8 and value.ndim == 4


def _write_next_obs(group: h5py.Group, episode: Episode) -> None:
    """``next_obs/<key>[t] = obs/<key>[t + 1]``, the last row from ``episode.final_obs``.

    Images are not stored twice: ``next_obs/<image key>`` is a virtual dataset whose first T - 1 rows
    map to ``obs/<key>[1:]`` and whose last row maps to ``final_obs/<key>``, both in this file (the
    source file "." keeps the mapping valid when the file is moved or renamed)."""
    next_obs = group.create_group("next_obs")
    for key, value in episode.obs.items():
        if key not in episode.final_obs:
            raise ISPError(f"demo of seed {episode.seed}: no final observation for key {key!r}")
        last = np.asarray(episode.final_obs[key])[None]
        if not _is_image(value):
            next_obs.create_dataset(key, data=np.concatenate([value[1:], last]))
            continue
        final = group.create_dataset(f"final_obs/{key}", data=last, **IMAGE_COMPRESSION)
        layout = h5py.VirtualLayout(shape=value.shape, dtype=value.dtype)
        t = value.shape[0]
        if t > 1:
            layout[: t - 1] = h5py.VirtualSource(".", group[f"obs/{key}"].name, shape=value.shape)[1:]
        layout[t - 1 :] = h5py.VirtualSource(".", final.name, shape=last.shape)
        next_obs.create_virtual_dataset(key, layout)


def generate(
    task: str,
    n_demos: int,
    out: str | os.PathLike,
    workers: int = 1,
    seed: int = 0,
    image_size: int = 84,
    progress: bool = True,
    max_failures: int | None = None,
    steps_after_success: int = STEPS_AFTER_SUCCESS,
    pushes: PushConfig | None = None,
) -> GenerationSummary:
    """Write (or complete) ``out`` with ``n_demos`` successful demos of ``task``.

    Seeds ``seed, seed + 1, ...`` are tried in order; a failed seed is recorded and never retried.
    Each demo goes on ``steps_after_success`` steps past the first success (see
    :func:`isp.sim.rollout.record_expert_episode`); ``pushes`` push the executed commands off the
    recorded ones now and then (:mod:`isp.sim.pushes`; default none).
    Raises :class:`ISPError` when more than ``max_failures`` (default ``n_demos // 2 + 20``) seeds fail
    in this run: the expert is then not good enough for the task.
    """
    from isp.sim.env import env_args_for

    if n_demos < 1:
        raise ISPError(f"--demos must be at least 1, got {n_demos}")
    path = Path(out)
    env_kwargs = dict(task=task, image_size=int(image_size))
    env_args = env_args_for(**env_kwargs)  # also validates the task name
    if steps_after_success < 0:
        raise ISPError(f"--steps-after-success must be at least 0, got {steps_after_success}")
    pushes = PushConfig() if pushes is None else pushes
    settings = _settings(task, seed, env_kwargs, steps_after_success, pushes)
    max_failures = n_demos // 2 + 20 if max_failures is None else max_failures
    start = time.perf_counter()
    with _open_output(path, settings, env_args) as f:
        _drop_incomplete(f)
        data, failed_ds = f["data"], f[GENERATION_GROUP]["failed_seeds"]
        done = _finished_seeds(f)
        failed = set(int(s) for s in failed_ds[()])
        n_have = len(done)
        summary = GenerationSummary(str(path), task, n_have, 0, 0, 0, 0.0)
        if n_have >= n_demos:
            return summary
        seeds = (s for s in itertools.count(int(seed)) if s not in done and s not in failed)
        bar = _progress(n_demos, n_have, task, progress)
        results = ordered_map(
            _init_worker, (env_kwargs, int(steps_after_success), pushes), _run_seed, seeds, workers=workers
        )
        try:
            for s, episode in results:
                summary.attempted += 1
                if episode.success:
                    write_demo(data, f"demo_{n_have}", episode)
                    n_have += 1
                    summary.new_demos += 1
                    data.attrs["total"] = int(data.attrs["total"]) + episode.num_samples
                    if bar is not None:
                        bar.update(1)
                else:
                    failed_ds.resize((failed_ds.shape[0] + 1,))
                    failed_ds[-1] = s
                    summary.failed += 1
                    if summary.failed > max_failures:
                        raise ISPError(
                            f"{task}: {summary.failed} of {summary.attempted} expert episodes failed this run; "
                            f"stopping ({n_have} demos are in {path}, re-run to continue)"
                        )
                f.flush()
                if bar is not None:
                    bar.set_postfix(failed=summary.failed)
                if n_have >= n_demos:
                    break
        finally:
            results.close()
            if bar is not None:
                bar.close()
        summary.demos = n_have
    summary.seconds = time.perf_counter() - start
    return summary


def _progress(total: int, initial: int, task: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=f"generate {task}", unit="demo", dynamic_ncols=True)
