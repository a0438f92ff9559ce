"""Every kind of bad input gets a one-line DatasetError naming the file, demo and key; the CLI exits
non-zero without a traceback; nothing is silently dropped."""

from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest

from isp.cli import main
from isp.data import DataConfig, build_datasets, check
from isp.errors import DatasetError

IMG = "data/demo_1/obs/robot0_eye_in_hand_image"
POS = "data/demo_1/obs/robot0_eef_pos"
QUAT = "data/demo_1/obs/robot0_eef_quat"


def _replace(f: h5py.File, key: str, value: np.ndarray) -> None:
    del f[key]
    f.create_dataset(key, data=value)


def _scale_step(f, key, step, factor, cols=slice(None)):
    value = f[key][()]
    value[step, cols] *= factor
    _replace(f, key, value)


def _set_step(f, key, step, col, number):
    value = f[key][()]
    value[step, col] = number
    _replace(f, key, value)


def _zero_length(f):
    for key in list(f["data/demo_1"].keys()):
        item = f[f"data/demo_1/{key}"]
        if isinstance(item, h5py.Group):
            for sub in list(item.keys()):
                _replace(f, f"data/demo_1/{key}/{sub}", item[sub][()][:0])
        else:
            _replace(f, f"data/demo_1/{key}", item[()][:0])
    f["data/demo_1"].attrs["num_samples"] = 0


def _parallel_columns(f):
    value = f["data/demo_1/actions_10d"][()]
    value[4, 6:9] = value[4, 3:6]
    _replace(f, "data/demo_1/actions_10d", value)


# (id, mutation, substrings the message must contain)
CASES = [
    ("missing-obs-group", lambda f: f.__delitem__("data/demo_1/obs"), ["demo_1/obs", "missing group"]),
    ("missing-key", lambda f: f.__delitem__(QUAT), ["demo_1/obs/robot0_eef_quat", "missing key"]),
    (
        "missing-actions",
        lambda f: [f.__delitem__("data/demo_1/actions_10d"), f.__delitem__("data/demo_1/actions")],
        ["demo_1/actions", "missing"],
    ),
    ("missing-10d-in-one-demo", lambda f: f.__delitem__("data/demo_1/actions_10d"), ["demo_1/actions_10d", "missing"]),
    (
        "wrong-dtype",
        lambda f: _replace(f, POS, (f[POS][()] * 100).astype(np.int32)),
        ["demo_1/obs/robot0_eef_pos", "dtype int32", "shape"],
    ),
    ("wrong-shape", lambda f: _replace(f, POS, f[POS][()][:, :2]), ["demo_1/obs/robot0_eef_pos", "(L, 3)", "shape"]),
    (
        "image-chw",
        lambda f: _replace(f, IMG, f[IMG][()].transpose(0, 3, 1, 2)),
        ["demo_1/obs/robot0_eye_in_hand_image", "HWC", "channel-first"],
    ),
    (
        "image-float",
        lambda f: _replace(f, IMG, f[IMG][()].astype(np.float32) / 255),
        ["demo_1/obs/robot0_eye_in_hand_image", "uint8", "float32"],
    ),
    (
        "image-size-differs",
        lambda f: _replace(f, IMG, f[IMG][()][:, :10]),
        ["demo_1/obs/robot0_eye_in_hand_image", "image size"],
    ),
    ("nan-obs", lambda f: _set_step(f, POS, 5, 1, np.nan), ["demo_1/obs/robot0_eef_pos", "NaN or inf at step 5"]),
    (
        "inf-action",
        lambda f: _set_step(f, "data/demo_1/actions_10d", 7, 0, np.inf),
        ["demo_1/actions_10d", "NaN or inf at step 7"],
    ),
    ("zero-length", _zero_length, ["demo_1", "zero-length"]),
    (
        "length-mismatch",
        lambda f: _replace(f, POS, f[POS][()][:-1]),
        ["demo_1/obs/robot0_eef_pos", "steps but actions_10d has"],
    ),
    (
        "num-samples-mismatch",
        lambda f: f["data/demo_1"].attrs.__setitem__("num_samples", 3),
        ["demo_1", "num_samples = 3"],
    ),
    (
        "non-unit-quaternion",
        lambda f: _scale_step(f, QUAT, 3, 1.1),
        ["demo_1/obs/robot0_eef_quat", "non-unit quaternion at step 3"],
    ),
    (
        "rot6d-not-orthonormal",
        lambda f: _scale_step(f, "data/demo_1/actions_10d", 2, 1.2, slice(3, 6)),
        ["demo_1/actions_10d", "not orthonormal at step 2"],
    ),
    ("rot6d-degenerate", _parallel_columns, ["demo_1/actions_10d", "not orthonormal at step 4", "det"]),
    (
        "10d-disagrees-with-7d",
        lambda f: _set_step(f, "data/demo_1/actions_10d", 6, 0, 5.0),
        ["demo_1/actions_10d", "disagrees", "step 6"],
    ),
    ("missing-data-group", lambda f: f.__delitem__("data"), ["missing group 'data'"]),
    ("bad-env-args", lambda f: f["data"].attrs.__setitem__("env_args", "{not json"), ["env_args", "JSON"]),
]


@pytest.mark.parametrize("mutate, expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_demo_is_refused_with_one_line(make_file, mutate, expected, capsys):
    path = make_file()
    with h5py.File(path, "a") as f:
        mutate(f)
    with pytest.raises(DatasetError) as info:
        build_datasets(DataConfig(path=path))
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    for part in expected:
        assert part in message, (part, message)
    # the CLI: non-zero exit, the same problem on stderr, no traceback
    code = main(["data", "check", str(path)])
    err = capsys.readouterr().err
    assert code != 0
    assert "Traceback" not in err
    assert expected[0] in err


@pytest.mark.parametrize(
    "content, expected",
    [(b"definitely not hdf5\n" * 10, "not a readable HDF5 file"), (None, "not a readable HDF5 file")],
    ids=["not-hdf5", "truncated"],
)
def test_unreadable_files(make_file, tmp_path, content, expected, capsys):
    if content is None:
        path = make_file()
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        path = tmp_path / "junk.hdf5"
        path.write_bytes(content)
    with pytest.raises(DatasetError, match=expected) as info:
        build_datasets(DataConfig(path=path))
    assert "\n" not in str(info.value) and str(path) in str(info.value)
    for command in ("check", "info"):
        assert main(["data", command, str(path)]) == 2
        err = capsys.readouterr().err
        assert expected in err and "Traceback" not in err


def test_missing_file(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        build_datasets(DataConfig(path=tmp_path / "nope.hdf5"))
    with pytest.raises(DatasetError, match="is a directory"):
        check(tmp_path)


def test_empty_mask_and_unknown_mask(make_file):
    path = make_file()
    with h5py.File(path, "a") as f:
        f.create_dataset("mask/empty", data=np.array([], dtype="S8"))
        f.create_dataset("mask/ghost", data=np.array([b"demo_0", b"demo_99"]))
    for key, expected in [
        ("empty", "mask/empty: the mask is empty"),
        ("ghost", "mask/ghost lists 1 demo(s) not in 'data'"),
        ("nope", "mask/nope: no such mask"),
    ]:
        with pytest.raises(DatasetError, match=re.escape(expected)):
            build_datasets(DataConfig(path=path, filter_key=key))
    problems = check(path)
    assert any("mask/empty: the mask is empty" in p for p in problems)
    assert any("mask/ghost" in p and "demo_99" in p for p in problems)


def test_more_demos_than_available(make_file):
    path = make_file(n_demos=3)
    with pytest.raises(DatasetError, match="first 5 demos but data has only 3"):
        build_datasets(DataConfig(path=path, n_demos=5))


def test_delta_file_is_refused_with_conversion_advice(make_file, capsys):
    path = make_file(delta=True)
    with pytest.raises(DatasetError, match=r"delta \(relative\) actions.*isp convert-delta") as info:
        build_datasets(DataConfig(path=path))
    assert str(path) in str(info.value)
    assert main(["data", "check", str(path)]) == 1
    assert "isp convert-delta" in capsys.readouterr().err


def test_delta_file_with_actions_10d_uses_them(make_file):
    """A converted file may keep the delta controller config; actions_10d are absolute by definition."""
    path = make_file(delta=True, actions="both")
    train, _, _ = build_datasets(DataConfig(path=path))
    assert len(train) > 0


def test_base_frame_absolute_actions_are_refused(make_file):
    env_args = {
        "env_name": "Lift",
        "env_kwargs": {"controller_configs": {"body_parts": {"right": {"type": "OSC_POSE", "input_type": "absolute"}}}},
    }
    path = make_file(actions="7d", env_args=env_args)
    with pytest.raises(DatasetError, match="robot base frame"):
        build_datasets(DataConfig(path=path))


def test_unset_path_is_a_config_error():
    from isp.errors import ConfigError

    with pytest.raises(ConfigError, match="path is not set"):
        build_datasets(DataConfig())


def test_unknown_controller_needs_explicit_absolute(make_file):
    path = make_file(actions="7d", env_args={})
    with pytest.raises(DatasetError, match="cannot tell whether the 7-D actions are absolute"):
        build_datasets(DataConfig(path=path))
    train, _, _ = build_datasets(DataConfig(path=path, action_format="absolute"))
    assert len(train) > 0
    assert check(path, action_format="absolute") == []


def test_check_collects_every_problem(make_file):
    path = make_file(n_demos=4)
    with h5py.File(path, "a") as f:
        _set_step(f, "data/demo_0/obs/robot0_eef_pos", 1, 0, np.nan)
        del f["data/demo_2/obs/robot0_gripper_qpos"]
        _scale_step(f, "data/demo_3/obs/robot0_eef_quat", 0, 2.0)
    problems = check(path)
    assert len(problems) == 3, problems
    assert [p.split(": ")[1].split("/")[0] for p in problems] == ["demo_2", "demo_0", "demo_3"]
    # the loader stops at the first stage with problems (structure before values) and says so
    with pytest.raises(DatasetError, match=r"demo_2/obs/robot0_gripper_qpos: missing key") as info:
        build_datasets(DataConfig(path=path))
    assert "more problem" not in str(info.value)
    with h5py.File(path, "a") as f:
        del f["data/demo_1/obs/robot0_gripper_qpos"]
    with pytest.raises(
        DatasetError, match=r"demo_1/obs/robot0_gripper_qpos.*and 1 more problem\(s\): run `isp data check"
    ):
        build_datasets(DataConfig(path=path))


def test_valid_file_checks_clean_and_info(make_file, capsys):
    path = make_file(n_demos=3)
    assert check(path) == []
    assert main(["data", "check", str(path)]) == 0
    assert "ok (3 demos" in capsys.readouterr().out
    assert main(["data", "check", "--skip-images", str(path)]) == 0
    capsys.readouterr()
    assert main(["data", "info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["n_demos"] == 3 and info["controller"] == "absolute" and info["action_source"] == "actions_10d"
    assert info["obs"]["robot0_eye_in_hand_image"] == {"step_shape": [12, 12, 3], "dtype": "uint8"}
    assert main(["data", "info", str(path)]) == 0
    assert "absolute 10-D" in capsys.readouterr().out
