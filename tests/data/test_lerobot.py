"""The LeRobot reader on a dataset written by LeRobot itself (``fixtures/lerobot_v30``, made by
``fixtures/make_lerobot_fixture.py``), its one-line errors, and ``isp export`` both ways."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from isp.cli import main
from isp.data import DataConfig, check, inspect
from isp.data.lerobot.video import decode_span, encode
from isp.data.lerobot.writer import export_lerobot
from isp.data.store import load_store
from isp.errors import ConfigError, DatasetError
from isp.geometry.rotations import matrix_to_rot6d, rotvec_to_matrix

sys.path.insert(0, str(Path(__file__).parent / "fixtures"))
import make_lerobot_fixture as fixture  # noqa: E402

FIXTURE = Path(__file__).parent / "fixtures" / "lerobot_v30"
DECODED = Path(__file__).parent / "fixtures" / "lerobot_v30_decoded.npz"
VIDEO = "observation.images.wrist"
MAPPING = {
    "lerobot_features": {
        "image": VIDEO,
        "eef_pos": "observation.state[0:3]",
        "eef_rot": "observation.state[3:7]",
        "gripper": "observation.state[7:8]",
        "action": "action",
    },
    "lerobot_rotation": "quat_wxyz",
    "lerobot_action_rotation": "rotvec",
}
FEATURE_ARGS = [arg for ours, spec in MAPPING["lerobot_features"].items() for arg in ("--feature", f"{ours}={spec}")]
FEATURE_ARGS += ["--rotation", "quat_wxyz", "--action-rotation", "rotvec"]


def config(path: Path = FIXTURE, **changes) -> DataConfig:
    return DataConfig(path=path, **{**MAPPING, **changes})


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    """A writable copy of the fixture."""
    return Path(shutil.copytree(FIXTURE, tmp_path / "copy"))


def test_fixture_is_small_and_made_by_lerobot():
    size = sum(p.stat().st_size for p in FIXTURE.rglob("*") if p.is_file())
    assert size < 200_000
    info = json.loads((FIXTURE / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == len(fixture.LENGTHS)


def test_reads_the_fixture_in_our_convention():
    store = load_store(config())
    assert store.demo_names == ["episode_0", "episode_1", "episode_2"]
    assert store.episode_lengths.tolist() == list(fixture.LENGTHS)
    truth = [fixture.episode(i) for i in range(len(fixture.LENGTHS))]
    cat = lambda key: np.concatenate([t[key] for t in truth])  # noqa: E731
    np.testing.assert_allclose(store.arrays["eef_pos"], cat("eef_pos"), atol=1e-6)
    np.testing.assert_allclose(store.arrays["eef_quat"], cat("eef_quat"), atol=1e-6)  # wxyz -> xyzw
    width = cat("width")
    np.testing.assert_allclose(store.arrays["gripper_qpos"], np.concatenate([width / 2, -width / 2], 1), atol=1e-6)
    action = cat("action")
    expected = np.concatenate([action[:, :3], matrix_to_rot6d(rotvec_to_matrix(action[:, 3:6])), action[:, 6:]], 1)
    np.testing.assert_allclose(store.arrays["action"], expected, atol=1e-5)
    image = cat("image").transpose(0, 3, 1, 2).astype(np.float64)
    assert store.arrays["image"].shape == image.shape
    assert np.abs(store.arrays["image"] - image).mean() < 8.0  # AV1 at crf 30, 4:2:0 chroma, on 32x32 colour bands
    # the very pixels LeRobot's own LeRobotDataset decodes (open_with_lerobot.py --dump, pyav backend)
    np.testing.assert_array_equal(store.arrays["image"], np.load(DECODED)["observation__images__wrist"])


def test_stated_orientation_format_is_used_not_guessed():
    wrong = load_store(config(lerobot_rotation="quat_xyzw"))  # also unit quaternions: only the statement tells
    right = load_store(config())
    assert np.abs(wrong.arrays["eef_quat"] - right.arrays["eef_quat"]).max() > 0.1


def test_info_needs_no_mapping(capsys):
    info = inspect(FIXTURE)
    assert info["format"] == "lerobot v3.0" and info["fps"] == fixture.FPS
    assert info["n_demos"] == 3 and info["n_steps"] == sum(fixture.LENGTHS)
    assert info["features"]["observation.state"] == {
        "dtype": "float32",
        "shape": [8],
        "names": fixture.FEATURES["observation.state"]["names"],
    }
    assert info["videos"][VIDEO]["codec"] == "av1"
    assert main(["data", "info", str(FIXTURE)]) == 0
    out = capsys.readouterr().out
    assert "observation.state" in out and "(8,)" in out and "av1" in out


def test_check_ok_and_cli(capsys):
    assert check(FIXTURE, lerobot=MAPPING) == []
    assert main(["data", "check", str(FIXTURE), *FEATURE_ARGS]) == 0
    assert "ok (3 demos" in capsys.readouterr().out


def test_no_mapping_is_a_one_line_error():
    with pytest.raises(DatasetError, match="needs a feature mapping.*observation.state"):
        load_store(DataConfig(path=FIXTURE))


def test_joint_positions_only(copy: Path):
    info = json.loads((copy / "meta/info.json").read_text())
    del info["features"]["observation.state"]
    (copy / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="observation.joints holds joint positions.*ISP needs end-effector poses"):
        load_store(config(copy))


def test_mapping_errors():
    with pytest.raises(ConfigError, match="missing \\['action'\\]"):
        config(lerobot_features={k: v for k, v in MAPPING["lerobot_features"].items() if k != "action"})
    with pytest.raises(ConfigError, match="orientation format 'quat'"):
        config(lerobot_rotation="quat")
    with pytest.raises(ConfigError, match="lerobot_action_rotation is not set"):
        config(lerobot_action_rotation="")


def _rewrite(path: Path, change) -> None:
    table = pq.read_table(path)
    pq.write_table(change(table), path)


def _set_column(table: pa.Table, name: str, values) -> pa.Table:
    return table.set_column(table.schema.get_field_index(name), name, values)


def _nan_state(copy: Path) -> None:
    def change(table):
        state = np.stack(table.column("observation.state").to_pylist()).astype(np.float32)
        state[20, 1] = np.nan  # episode 1, step 8
        return _set_column(table, "observation.state", pa.FixedSizeListArray.from_arrays(pa.array(state.ravel()), 8))

    _rewrite(copy / "data/chunk-000/file-000.parquet", change)


def _timestamps(copy: Path) -> None:
    _rewrite(
        copy / "data/chunk-000/file-000.parquet",
        lambda t: _set_column(t, "timestamp", pc.multiply(t.column("timestamp"), 2.0)),
    )


def _gap(copy: Path) -> None:
    _rewrite(
        copy / "meta/episodes/chunk-000/file-000.parquet",
        lambda t: t.filter(pc.not_equal(t.column("episode_index"), 1)),
    )


def _short_video(copy: Path) -> None:
    path = copy / f"videos/{VIDEO}/chunk-000/file-000.mp4"
    frames, _ = decode_span(path, str(path), 0.0, sum(fixture.LENGTHS) - 3, fixture.FPS)
    encode(path, list(frames), fixture.FPS, "libsvtav1", 30, 2)


def _length(copy: Path) -> None:
    _rewrite(
        copy / "meta/episodes/chunk-000/file-000.parquet", lambda t: _set_column(t, "length", pa.array([12, 17, 14]))
    )


def _unknown_codec(copy: Path) -> None:
    path = copy / f"videos/{VIDEO}/chunk-000/file-000.mp4"
    path.write_bytes(path.read_bytes().replace(b"av01", b"zz01").replace(b"av1C", b"zz1C"))


# (id, mutation, mapping changes, substrings of the first problem)
CASES = [
    (
        "missing-feature",
        None,
        {"lerobot_features": {**MAPPING["lerobot_features"], "eef_pos": "observation.eef_pos"}},
        ["meta/info.json", "features/observation.eef_pos", "missing feature", "our 'eef_pos'"],
    ),
    (
        "shape",
        None,
        {"lerobot_features": {**MAPPING["lerobot_features"], "eef_rot": "observation.state[3:6]"}},
        ["features/observation.state[3:6]", "needs 4 columns (quat_wxyz)", "got 3 of shape (8,)"],
    ),
    (
        "nan",
        _nan_state,
        {},
        ["data/chunk-000/file-000.parquet", "episode 1/observation.state[0:3]", "NaN or inf at step 8", "(16, 3)"],
    ),
    ("timestamps", _timestamps, {}, ["episode 0/timestamp", "fps 10"]),
    ("episode-gap", _gap, {}, ["meta/episodes", "episode index gap: [1] missing"]),
    ("video-short", _short_video, {}, ["file-000.mp4", "video shorter than its frames", "episode 2"]),
    ("length", _length, {}, ["episode 1: 16 frames, but meta/episodes gives length 17"]),
    ("unknown-codec", _unknown_codec, {}, ["file-000.mp4", "unknown codec", "observation.images.wrist", "'av1'"]),
]


@pytest.mark.parametrize("mutate,changes,expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_malformed_datasets_get_one_line_errors(copy: Path, mutate, changes, expected, capsys):
    if mutate is not None:
        mutate(copy)
    mapping = {**MAPPING, **changes}
    with pytest.raises(DatasetError) as info:
        load_store(DataConfig(path=copy, **mapping))
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(copy))
    for part in expected:
        assert part in message, message
    problems = check(copy, lerobot=mapping)
    assert problems and all("\n" not in p for p in problems)
    assert any(all(part in p for part in expected) for p in problems), problems


def test_train_cli_refuses_a_directory_without_meta(tmp_path: Path, capsys):
    assert main(["train", "--policy", "isp_so2", "--dataset", str(tmp_path), "--out", str(tmp_path / "run")]) == 2
    assert "not a LeRobot dataset (no meta/info.json)" in capsys.readouterr().err


def _smooth_images(path: Path) -> None:
    """Replace a synthetic file's noise images by smooth moving bands (what video codecs keep)."""
    with h5py.File(path, "r+") as f:
        for demo in f["data"].values():
            key = "obs/robot0_eye_in_hand_image"
            n, h, w, _ = demo[key].shape
            y, x = np.mgrid[0:h, 0:w] / h
            t = np.arange(n)[:, None, None, None] / n
            image = 127.5 + 90 * np.sin(2 * np.pi * (0.5 * x[..., None] + 0.25 * y[..., None] + t + np.arange(3) / 3))
            del demo[key]
            demo[key] = image.round().astype(np.uint8)


def test_export_to_lerobot_and_back(tmp_path: Path, make_file, capsys):
    src = make_file(n_demos=3, length=(10, 14), image_size=16)
    _smooth_images(src)
    lerobot_dir = tmp_path / "lerobot"
    assert main(["export", "--format", "lerobot", str(src), str(lerobot_dir), "--fps", "20"]) == 0
    info = json.loads((lerobot_dir / "meta/info.json").read_text())
    assert info["features"]["observation.images.eye_in_hand"]["info"]["video.codec"] == "av1"
    assert check(lerobot_dir) == []  # the mapping isp export stored
    a, b = load_store(DataConfig(path=src)), load_store(DataConfig(path=lerobot_dir))
    assert b.episode_lengths.tolist() == a.episode_lengths.tolist()
    for key in ("eef_pos", "eef_quat", "gripper_qpos", "action"):
        np.testing.assert_allclose(b.arrays[key], a.arrays[key], atol=1e-6)
    assert (
        np.abs(b.arrays["image"].astype(np.float64) - a.arrays["image"]).mean() < 10.0
    )  # AV1 crf 30 at 16x16; one frame off: ~27
    back = tmp_path / "back.hdf5"
    assert main(["export", "--format", "robomimic", str(lerobot_dir), str(back)]) == 0
    assert check(back) == []
    c = load_store(DataConfig(path=back))
    for key in ("eef_pos", "eef_quat", "gripper_qpos", "action", "image"):
        np.testing.assert_allclose(c.arrays[key], b.arrays[key], atol=1e-6)
    with h5py.File(back) as f:
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "Lift"


def test_train_config_stores_the_mapping(tmp_path: Path, make_file):
    from isp.data.lerobot.writer import EXPORT_MAPPING
    from isp.train.config import build_run_config

    exported = export_lerobot(make_file(n_demos=2, image_size=16), tmp_path / "exported", fps=20)
    assert (
        build_run_config("isp_so2", exported).to_dict()["data"]["lerobot_features"]
        == EXPORT_MAPPING["lerobot_features"]
    )

    run = build_run_config(
        "isp_so2",
        FIXTURE,
        overrides={
            "data.lerobot_features": ",".join(f"{k}={v}" for k, v in MAPPING["lerobot_features"].items()),
            "data.lerobot_rotation": "quat_wxyz",
            "data.lerobot_action_rotation": "rotvec",
        },
    )
    saved = run.to_dict()["data"]
    assert saved["lerobot_features"] == MAPPING["lerobot_features"] and saved["lerobot_rotation"] == "quat_wxyz"


def test_reads_v21_layout(tmp_path: Path):
    """The same episodes in v2.1's layout (one parquet and one MP4 per episode) read the same."""
    root = tmp_path / "v21"
    (root / "meta").mkdir(parents=True)
    info = json.loads((FIXTURE / "meta/info.json").read_text())
    info.update(
        codebase_version="v2.1",
        data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
    )
    (root / "meta/info.json").write_text(json.dumps(info))
    lines = [
        json.dumps({"episode_index": i, "tasks": [fixture.TASK], "length": n}) for i, n in enumerate(fixture.LENGTHS)
    ]
    (root / "meta/episodes.jsonl").write_text("\n".join(lines) + "\n")
    data = pq.read_table(FIXTURE / "data/chunk-000/file-000.parquet")
    v3 = load_store(config())
    for i in range(len(fixture.LENGTHS)):
        (root / "data/chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(
            data.filter(pc.equal(data.column("episode_index"), i)), root / f"data/chunk-000/episode_{i:06d}.parquet"
        )
        frames = v3.arrays["image"][v3.episode_starts[i] : v3.episode_ends[i]].transpose(0, 2, 3, 1)
        encode(root / f"videos/chunk-000/{VIDEO}/episode_{i:06d}.mp4", list(frames), fixture.FPS, "libsvtav1", 30, 2)
    v21 = load_store(config(root))
    assert inspect(root)["format"] == "lerobot v2.1"
    for key in ("eef_pos", "eef_quat", "gripper_qpos", "action"):
        np.testing.assert_array_equal(v21.arrays[key], v3.arrays[key])
    assert np.abs(v21.arrays["image"].astype(np.float64) - v3.arrays["image"]).mean() < 4.0


def test_decoded_once_into_the_cache(tmp_path: Path):
    cfg = config(cache_dir=tmp_path / "cache")
    first = load_store(cfg)
    assert first.cache_path is not None
    second = load_store(cfg)
    assert second.cache_path == first.cache_path
    np.testing.assert_array_equal(second.arrays["image"], first.arrays["image"])


def test_splits_and_first_episodes():
    assert load_store(config(filter_key="train", n_demos=2)).demo_names == ["episode_0", "episode_1"]
    with pytest.raises(DatasetError, match="splits/valid: no such split \\(splits: \\['train'\\]\\)"):
        load_store(config(filter_key="valid"))
    with pytest.raises(DatasetError, match="asked for the first 5 episodes but the dataset has only 3"):
        load_store(config(n_demos=5))
