"""Bad input to ``isp train`` / ``isp eval``: one-line errors, exit status 2, nothing overwritten."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import trainhelpers  # noqa: F401  (registers tiny_diffusion)
from trainhelpers import make_dataset

from isp.cli import main

FAST = [
    "train.rollout_every=0",
    "train.epochs=1",
    "train.batch_size=8",
    "train.num_workers=0",
    "train.progress=false",
    "data.val_fraction=0.2",
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("data") / "demos.hdf5", n_demos=4, length=(14, 16))


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, dataset) -> Path:
    run_dir = tmp_path_factory.mktemp("runs") / "run"
    assert main(["train", "--policy", "tiny_diffusion", "--dataset", str(dataset), "--out", str(run_dir), *FAST]) == 0
    return run_dir


def _one_line_error(capsys, argv: list[str], *fragments: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    last = err.splitlines()[-1]
    assert last.startswith(f"isp {argv[0]}: error: "), err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in last, last
    return last


def _digest(directory: Path) -> dict[str, str]:
    return {
        str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


def test_unknown_policy(capsys, dataset, tmp_path):
    _one_line_error(
        capsys,
        ["train", "--policy", "nope", "--dataset", str(dataset), "--out", str(tmp_path / "r")],
        "unknown policy 'nope'",
        "isp_so3",
    )
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("override", "fragment"),
    [
        ("nope=1", "unknown config key 'nope'"),
        ("train.nope=1", "unknown config key 'train.nope'"),
        ("policy.nope=1", "unknown config key 'policy.nope'"),
        ("data.horizon=4", "use policy.horizon"),
        ("data.seed=3", "use --dataset / --demos / train.seed"),
        ("train.batch_size=abc", "expected an integer"),
        ("train.lr", "not of the form key=value"),
    ],
)
def test_bad_config_keys(capsys, dataset, tmp_path, override, fragment):
    _one_line_error(
        capsys,
        ["train", "--policy", "tiny_diffusion", "--dataset", str(dataset), "--out", str(tmp_path / "r"), override],
        fragment,
    )
    assert not (tmp_path / "r").exists()


def test_unknown_task_writes_nothing(capsys, dataset, tmp_path):
    _one_line_error(
        capsys,
        [
            "train",
            "--policy",
            "tiny_diffusion",
            "--dataset",
            str(dataset),
            "--out",
            str(tmp_path / "r"),
            *FAST,
            "train.eval_task=nope",
        ],
        "unknown task 'nope'",
        "lift",
    )
    assert not (tmp_path / "r").exists()


def test_dataset_that_fails_the_checks(capsys, tmp_path):
    delta = make_dataset(tmp_path / "delta.hdf5", n_demos=2, delta=True, actions="7d")
    _one_line_error(
        capsys,
        ["train", "--policy", "tiny_diffusion", "--dataset", str(delta), "--out", str(tmp_path / "r"), *FAST],
        str(delta),
    )
    garbage = tmp_path / "garbage.hdf5"
    garbage.write_bytes(b"not an hdf5 file")
    _one_line_error(
        capsys,
        ["train", "--policy", "tiny_diffusion", "--dataset", str(garbage), "--out", str(tmp_path / "r"), *FAST],
        "not a readable HDF5 file",
    )
    _one_line_error(
        capsys, ["train", "--policy", "tiny_diffusion", "--dataset", str(tmp_path / "missing.hdf5")], "no such file"
    )
    small = make_dataset(tmp_path / "small.hdf5", n_demos=3, image_size=12)
    _one_line_error(
        capsys,
        ["train", "--policy", "tiny_diffusion", "--dataset", str(small), "--out", str(tmp_path / "r"), *FAST],
        "does not fit policy 'tiny_diffusion'",
        "got (1, 2, 3, 12, 12)",
    )
    assert not (tmp_path / "r").exists()


def test_out_dir_holding_another_run_is_not_overwritten(capsys, dataset, finished_run):
    before = _digest(finished_run)
    _one_line_error(
        capsys,
        [
            "train",
            "--policy",
            "tiny_diffusion",
            "--dataset",
            str(dataset),
            "--out",
            str(finished_run),
            *FAST,
            "train.lr=0.01",
        ],
        "already holds a different run",
        "train.lr: 0.0001 != 0.01",
    )
    _one_line_error(
        capsys,
        ["train", "--policy", "tiny_diffusion", "--dataset", str(dataset), "--out", str(finished_run), *FAST],
        "already holds this run",
        "--resume",
    )
    assert _digest(finished_run) == before


def test_resume_refusals(capsys, dataset, finished_run, tmp_path):
    before = _digest(finished_run)
    _one_line_error(capsys, ["train", "--resume", str(finished_run)], "the run has finished")
    # runtime-only keys may change on resume (the refusal comes later, from the finished state)
    _one_line_error(
        capsys,
        ["train", "--resume", str(finished_run), "train.num_workers=1", "--device", "cpu"],
        "the run has finished",
    )
    _one_line_error(
        capsys, ["train", "--resume", str(finished_run), "train.lr=0.5"], "config cannot change", "train.lr"
    )
    _one_line_error(
        capsys, ["train", "--resume", str(finished_run), "--policy", "isp_so3"], "started with --policy tiny_diffusion"
    )
    _one_line_error(capsys, ["train", "--resume", str(tmp_path)], "not a training run directory")
    assert _digest(finished_run) == before


def _copy_run(source: Path, target: Path) -> Path:
    import shutil

    shutil.copytree(source, target)
    state = target / "checkpoints/latest/training_state.json"
    payload = json.loads(state.read_text())
    payload["state"]["finished"] = False  # make it resumable
    state.write_text(json.dumps(payload))
    return target


def test_resume_from_corrupted_or_foreign_checkpoint(capsys, finished_run, tmp_path):
    run = _copy_run(finished_run, tmp_path / "truncated")
    tensors = run / "checkpoints/latest/training_state.safetensors"
    tensors.write_bytes(tensors.read_bytes()[:100])
    before = _digest(run)
    _one_line_error(capsys, ["train", "--resume", str(run)], "corrupted tensors file", str(tensors))
    assert _digest(run) == before

    run = _copy_run(finished_run, tmp_path / "foreign")
    ckpt = run / "checkpoints/latest/config.json"
    payload = json.loads(ckpt.read_text())
    payload["policy"] = "diffusion_policy"
    ckpt.write_text(json.dumps(payload))
    _one_line_error(capsys, ["train", "--resume", str(run)], "holds a 'diffusion_policy' policy", "tiny_diffusion")

    run = _copy_run(finished_run, tmp_path / "badjson")
    (run / "checkpoints/latest/training_state.json").write_text("{not json")
    _one_line_error(capsys, ["train", "--resume", str(run)], "corrupted training state")


def test_eval_refusals(capsys, finished_run, tmp_path):
    latest = finished_run / "checkpoints/latest"
    _one_line_error(capsys, ["eval", "--checkpoint", str(finished_run), "--task", "nope"], "unknown task 'nope'")
    _one_line_error(
        capsys,
        ["eval", "--checkpoint", str(latest), "--policy", "isp_so3", "--no-progress"],
        "holds a 'tiny_diffusion' policy, expected 'isp_so3'",
    )
    _one_line_error(capsys, ["eval", "--checkpoint", str(tmp_path / "nothing")], "neither a checkpoint")
    _one_line_error(capsys, ["eval", "--checkpoint", str(latest), "--episodes", "0"], "--episodes must be >= 1")
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(latest, broken)
    weights = broken / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:64])
    _one_line_error(
        capsys, ["eval", "--checkpoint", str(broken), "--no-progress"], "corrupted weights file", str(weights)
    )
    assert not (tmp_path / "broken-eval-lift-seed100000-n50").exists()
