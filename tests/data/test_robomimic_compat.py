"""robomimic's own reader (``SequenceDataset``, robomimic 0.3.0) on files ISP writes: ``isp generate``
output and ``isp export --format robomimic`` output. Skipped when robomimic is not installed
(``pip install --no-deps robomimic==0.3.0``; ``scripts/setup.sh`` does it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

robomimic_dataset = pytest.importorskip(
    "robomimic.utils.dataset", reason="robomimic is not installed (pip install --no-deps robomimic==0.3.0)"
)
import robomimic.utils.obs_utils as obs_utils  # noqa: E402

from isp.data.config import DEFAULT_OBS_KEYS  # noqa: E402
from isp.data.lerobot.writer import export_lerobot, export_robomimic  # noqa: E402

IMAGE = DEFAULT_OBS_KEYS["image"]
LOW_DIM = [DEFAULT_OBS_KEYS[k] for k in ("eef_pos", "eef_quat", "gripper_qpos")]


def _sequence_dataset(path: Path, dataset_keys: tuple[str, ...]):
    obs_utils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": LOW_DIM, "rgb": [IMAGE]}})
    return robomimic_dataset.SequenceDataset(
        hdf5_path=str(path),
        obs_keys=[IMAGE, *LOW_DIM],
        dataset_keys=dataset_keys,
        frame_stack=2,
        seq_length=16,
        pad_frame_stack=True,
        pad_seq_length=True,
        load_next_obs=True,
        hdf5_cache_mode=None,
    )


def _check_item(dataset, size: int, action_dim: int) -> None:
    item = dataset[0]
    assert item["obs"][IMAGE].shape == (17, size, size, 3)  # frame_stack - 1 + seq_length frames, HWC as stored
    image = obs_utils.process_obs(item["obs"][IMAGE], obs_key=IMAGE)  # robomimic's own preprocessing
    np.testing.assert_allclose(image, item["obs"][IMAGE].transpose(0, 3, 1, 2) / 255.0, rtol=1e-6)  # CHW in [0, 1]
    assert item["obs"][LOW_DIM[1]].shape == (17, 4)
    assert item["next_obs"][LOW_DIM[0]].shape == (17, 3)
    assert item["actions"].shape == (17, action_dim)
    np.testing.assert_allclose(item["obs"][LOW_DIM[0]][1], item["obs"][LOW_DIM[0]][0])  # padded frame stack


def _demos(path: Path, action_key: str) -> list[dict[str, np.ndarray]]:
    """Per demo of ``path`` (demo_0, demo_1, ... as robomimic orders them), what its frames hold."""
    import h5py

    with h5py.File(path) as f:
        names = sorted(f["data"], key=lambda name: int(name.split("_")[1]))
        return [
            {
                "eef_pos": f[f"data/{n}/obs/{LOW_DIM[0]}"][()],
                "next_eef_pos": f[f"data/{n}/next_obs/{LOW_DIM[0]}"][()],
                action_key: f[f"data/{n}/{action_key}"][()],
                "dones": f[f"data/{n}/dones"][()],
            }
            for n in names
        ]


def _check_frames(dataset, demos: list[dict[str, np.ndarray]], action_key: str) -> None:
    """Item i of ``dataset`` holds the i-th frame of ``demos`` (counted demo after demo) at position 1
    of its sequences (one frame stacked before it): a frame dropped, repeated or moved anywhere fails."""
    frames = [(demo, t) for demo in demos for t in range(len(demo["dones"]))]
    assert len(dataset) == len(frames)
    for i, (demo, t) in enumerate(frames):
        item = dataset[i]
        np.testing.assert_allclose(item["obs"][LOW_DIM[0]][1], demo["eef_pos"][t], atol=1e-6, err_msg=f"item {i}")
        np.testing.assert_allclose(
            item["next_obs"][LOW_DIM[0]][1], demo["next_eef_pos"][t], atol=1e-6, err_msg=f"item {i}"
        )
        np.testing.assert_allclose(item[action_key][1], demo[action_key][t], atol=1e-6, err_msg=f"item {i}")
        assert item["dones"][1] == demo["dones"][t], f"item {i}"


@pytest.mark.slow
def test_sequence_dataset_reads_isp_generate_output(tmp_path: Path):
    from isp.sim.generate import generate

    path = tmp_path / "lift.hdf5"
    generate("lift", 1, path, workers=1, image_size=48, progress=False)
    import h5py

    with h5py.File(path) as f:
        n = int(f["data/demo_0"].attrs["num_samples"])
        assert n == len(f["data/demo_0/actions"]) == len(f[f"data/demo_0/obs/{IMAGE}"]) > 1
    dataset = _sequence_dataset(path, ("actions", "rewards", "dones"))
    _check_frames(dataset, _demos(path, "actions"), "actions")
    _check_item(dataset, 48, 7)


def test_sequence_dataset_reads_isp_export_output(tmp_path: Path, make_file):
    src = make_file(n_demos=2, length=(18, 20), image_size=16, next_obs=True)
    lerobot_dir = export_lerobot(src, tmp_path / "lerobot", fps=20)
    back = export_robomimic(lerobot_dir, tmp_path / "back.hdf5")
    dataset = _sequence_dataset(back, ("actions", "actions_10d", "dones"))
    _check_frames(dataset, _demos(src, "actions_10d"), "actions_10d")  # the frames of the file exported
    _check_item(dataset, 16, 7)
