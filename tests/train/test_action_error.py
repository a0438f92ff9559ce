"""The open-loop action error (isp.train.action_error) against stand-in policies with known errors,
and as a training metric: its records, plot and report section, and its period."""

from __future__ import annotations

import json
import math
import types

import numpy as np
import pytest
import torch
import trainhelpers  # noqa: F401  (registers tiny_diffusion)
from torch import nn
from trainhelpers import make_dataset, recomputed_action_error

from isp.cli import main
from isp.data import SequenceDataset, build_datasets
from isp.geometry.actions import join_action, split_action
from isp.geometry.rotations import rotation_about_z
from isp.train.action_error import action_error, fixed_windows
from isp.train.config import build_run_config


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """(train, val) windows of 6 synthetic demos (tiny_diffusion: 2 observation steps, 4 action steps),
    the last ones running 6 steps past their episode's end (so action steps are edge-padded)."""
    path = make_dataset(tmp_path_factory.mktemp("data") / "demos.hdf5", n_demos=6)
    overrides = {"data.val_fraction": "0.34", "data.rotation_augmentation": "true", "data.pad_after": "6"}
    config = build_run_config("tiny_diffusion", path, overrides=overrides)
    train, val, _ = build_datasets(config.data)
    return train, val


class Replay(nn.Module):
    """Returns the recorded action chunk of the window whose current observation it is given,
    changed by ``edit`` on the real steps and 1 m off on the edge-padded ones (which must not count).

    Like ACT's temporal ensembling it refuses a change of batch size without a ``reset()``.
    """

    def __init__(self, dataset, edit=lambda chunk: chunk):
        super().__init__()
        T, k = dataset.config.n_obs_steps, dataset.config.n_action_steps
        self.config = types.SimpleNamespace(n_obs_steps=T, n_action_steps=k)
        self.weight = nn.Parameter(torch.zeros(()))  # where action_error finds the device
        everything = dataset.__getitems__(list(range(len(dataset)))).batched
        start = slice(T - 1, T - 1 + k)  # the steps t .. t + k - 1 of the current observation t
        self.chunks = {
            self._key(pos): (everything["action"][b, start].double(), everything["action_is_pad"][b, start])
            for b, pos in enumerate(everything["obs"]["eef_pos"][:, -1])
        }
        assert len(self.chunks) == len(dataset), "the current positions identify the windows"
        assert any(pad.any() for _, pad in self.chunks.values()), "some windows must run past an episode's end"
        self.edit = edit
        self.batch_size: int | None = None

    @staticmethod
    def _key(position: torch.Tensor) -> bytes:
        return position.numpy().tobytes()

    def reset(self) -> None:
        self.batch_size = None

    def predict_action(self, obs, generator=None):
        assert not self.training and generator is not None
        if self.batch_size not in (None, len(obs["eef_pos"])):
            raise ValueError("batch size changed without reset()")
        self.batch_size = len(obs["eef_pos"])
        out = []
        for pos in obs["eef_pos"][:, -1]:
            chunk, pad = self.chunks[self._key(pos)]
            edited = self.edit(chunk.clone())
            edited[pad, :3] += 1.0
            out.append(edited)
        return torch.stack(out)


def _offset_flip_and_turn(chunk: torch.Tensor) -> torch.Tensor:
    """+5 mm (3-4-5) in position, the gripper command flipped, turned 30 degrees about z."""
    p, r, g = split_action(chunk)
    return join_action(
        p + torch.tensor([0.003, 0.004, 0.0], dtype=p.dtype), r @ rotation_about_z(math.radians(30.0)), -g
    )


def test_fixed_windows_spread_evenly():
    assert fixed_windows(10, 64).tolist() == list(range(10))
    chosen = fixed_windows(1000, 64)
    assert len(chosen) == 64 and chosen[0] == 0 and chosen[-1] == 999 and np.all(np.diff(chosen) > 0)


@pytest.mark.parametrize("split", ["val", "train"])
def test_replaying_the_recorded_actions_has_no_error(datasets, split):
    train, val = datasets
    unaugmented = (
        val
        if split == "val"
        else SequenceDataset(train.store, train.episodes, train.config, train.normalizer, train=False)
    )
    policy = Replay(unaugmented).train()
    indices = fixed_windows(len(unaugmented), 16)
    error = action_error(policy, unaugmented, indices, batch_size=5)  # a smaller last batch: reset() before each
    assert error.n_windows == len(indices)
    assert error.pos_err_mm == pytest.approx(0.0, abs=1e-9)
    assert error.rot_err_deg == pytest.approx(0.0, abs=1e-4)
    assert error.gripper_acc == 1.0
    assert policy.training, "the policy's mode is restored"


def test_known_offsets_give_known_errors(datasets):
    val = datasets[1]
    error = action_error(Replay(val, _offset_flip_and_turn), val, np.arange(len(val)))
    assert error.pos_err_mm == pytest.approx(5.0, abs=1e-9)
    assert error.rot_err_deg == pytest.approx(30.0, abs=1e-6)
    assert error.gripper_acc == 0.0
    assert error.as_record("val") == {
        "val/pos_err_mm": error.pos_err_mm,
        "val/rot_err_deg": error.rot_err_deg,
        "val/gripper_acc": 0.0,
    }


def test_refuses_augmented_windows_and_returns_none_without_windows(datasets):
    train, val = datasets
    with pytest.raises(ValueError, match="augments its windows"):
        action_error(Replay(val), train, np.arange(4))
    assert action_error(Replay(val), val, np.arange(0)) is None


def _records(run_dir, kind):
    return [r for r in map(json.loads, (run_dir / "metrics.jsonl").read_text().splitlines()) if r["kind"] == kind]


def test_training_logs_plots_and_reports_the_action_error(tmp_path):
    data = make_dataset(tmp_path / "demos.hdf5", n_demos=5, length=(14, 16))

    def train(run_dir, every: int) -> int:
        return main(
            [
                "train",
                "--policy",
                "tiny_diffusion",
                "--preset",
                "tiny",
                "--dataset",
                str(data),
                "--device",
                "cpu",
                "--out",
                str(run_dir),
                "train.rollout_every=0",
                "train.epochs=3",
                "train.batch_size=8",
                "train.num_workers=0",
                "train.progress=false",
                "data.val_fraction=0.2",
                "train.action_error_windows=8",
                f"train.action_error_every={every}",
            ]
        )

    run_dir = tmp_path / "run"
    assert train(run_dir, every=2) == 0

    errors = _records(run_dir, "action_error")
    assert [r["epoch"] for r in errors] == [1, 2]  # every 2 epochs, and at the end
    prefixes = ("val", "train_windows")
    for record in errors:
        values = [record[f"{p}/{k}"] for p in prefixes for k in ("pos_err_mm", "rot_err_deg", "gripper_acc")]
        assert all(math.isfinite(v) for v in values)
        assert record["windows"]["train_windows"] == 8 and 1 <= record["windows"]["val"] <= 8
    final = {key: value for key, value in errors[-1].items() if key.startswith(prefixes)}
    assert final == pytest.approx(
        recomputed_action_error(run_dir), rel=1e-7
    )  # the final weights (the epoch before: 1e-6 off)
    assert (run_dir / "plots/action_error.png").stat().st_size > 0
    report = (run_dir / "report.md").read_text()
    assert "## Open-loop action error" in report and "![action error](plots/action_error.png)" in report
    assert f"| validation windows ({errors[-1]['windows']['val']}) | {errors[-1]['val/pos_err_mm']:.1f} mm |" in report

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / "tensorboard"))
    events.Reload()
    assert {"val/pos_err_mm", "train_windows/rot_err_deg", "val/gripper_acc"} <= set(events.Tags()["scalars"])

    never = tmp_path / "never"
    assert train(never, every=0) == 0
    assert _records(never, "action_error") == [] and not (never / "plots/action_error.png").exists()
