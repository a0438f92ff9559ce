"""``isp study``: the grid runs as normal run directories, a stopped study continues, results tabulate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from isp.errors import ConfigError
from isp.train.metrics import read_metrics
from isp.train.study import (
    CELL_DONE,
    StudySpec,
    cell_overrides,
    cells,
    frame_rotation_path,
    remove_debris,
    run_study,
    select_cells,
)
from isp.train.study_report import format_table, summarize

# two methods x two demo counts, one seed; a few steps and one short evaluation episode per cell
SPEC = StudySpec(
    methods=("diffusion_policy:small", "isp_so2"),
    tasks=("lift",),
    demos=(2, 3),
    seeds=(0,),
    preset="tiny",
    image_size=48,
    steps=3,
    eval_every=1,
    episodes=1,
    eval_horizon=8,
    workers=1,
    overrides={
        "train.batch_size": "8",
        "train.num_workers": "0",
        "train.action_error_every": "1",
        "data.rotation_augmentation": "false",
    },
)


class Stop(Exception):
    pass


def test_cells_are_named_and_ordered():
    grid = cells(SPEC)
    assert [c.name for c in grid] == [
        "lift-2d-diffusion_policy-small-s0",
        "lift-2d-isp_so2-tiny-s0",
        "lift-3d-diffusion_policy-small-s0",
        "lift-3d-isp_so2-tiny-s0",
    ]
    with pytest.raises(ConfigError, match="at most one of steps and minutes"):
        StudySpec(methods=("isp_so2",), tasks=("lift",), demos=(2,), steps=10, minutes=1.0)
    with pytest.raises(ConfigError, match="policy.KEY"):
        StudySpec(methods=("isp_so2",), tasks=("lift",), demos=(2,), steps=1, overrides={"lr": "1"})


def test_only_selects_cells_by_pattern_in_grid_order():
    grid = cells(SPEC)
    assert select_cells(grid, ()) == grid
    picked = select_cells(grid, ("*-isp_so2-*", "lift-2d-*"))
    assert [c.name for c in picked] == [
        "lift-2d-diffusion_policy-small-s0",
        "lift-2d-isp_so2-tiny-s0",
        "lift-3d-isp_so2-tiny-s0",
    ]
    with pytest.raises(ConfigError, match="'lift-5d-\\*' matches none of the study's 4 cells"):
        select_cells(grid, ("lift-2d-*", "lift-5d-*"))


def test_study_reports_only_the_selected_cells(tmp_path, monkeypatch):
    """A part of the grid runs in its own folder; the cells outside it are neither trained nor reported."""
    import isp.sim.generate
    import isp.train.study as study

    trained = []
    monkeypatch.setattr(isp.sim.generate, "generate", lambda task, n, path, **kw: None)
    monkeypatch.setattr(study, "_train_cell", lambda spec, cell, data, run_dir: trained.append(cell.name))
    monkeypatch.setattr(study, "cell_result", lambda cell, run_dir: {"cell": cell.name, "best_step": None})
    monkeypatch.setattr("isp.train.study_report.write_study_report", lambda out, results: None)
    records = run_study(SPEC, tmp_path / "part", echo=lambda message: None, only=("lift-3d-*",))
    assert trained == [r["cell"] for r in records] == ["lift-3d-diffusion_policy-small-s0", "lift-3d-isp_so2-tiny-s0"]
    saved = [json.loads(line)["cell"] for line in (tmp_path / "part" / "results.jsonl").read_text().splitlines()]
    assert saved == trained


def test_cells_train_with_the_threads_given_and_the_process_keeps_its_own(tmp_path, monkeypatch):
    """``threads`` (``--cell-cpus``) pins torch's threads in every cell, as a Ray cell's are pinned,
    and the driver's own setting comes back after each cell."""
    import torch

    import isp.sim.generate
    import isp.train.study as study

    seen = []
    monkeypatch.setattr(isp.sim.generate, "generate", lambda task, n, path, **kw: None)
    monkeypatch.setattr(study, "_train_cell", lambda spec, cell, data, run_dir: seen.append(torch.get_num_threads()))
    monkeypatch.setattr(study, "cell_result", lambda cell, run_dir: {"cell": cell.name, "best_step": None})
    monkeypatch.setattr("isp.train.study_report.write_study_report", lambda out, results: None)
    before = torch.get_num_threads()
    run_study(SPEC, tmp_path / "study", echo=lambda message: None, only=("lift-2d-*",), threads=before + 1)
    assert seen == [before + 1, before + 1] and torch.get_num_threads() == before


def test_a_cells_job_removes_what_a_killed_write_left(tmp_path):
    """A process killed inside an atomic write leaves its ``.NAME.*.tmp`` file or directory; the next
    job on the cell (holding the cell's lock) removes them and nothing else."""
    run_dir = tmp_path / "cell"
    (run_dir / "checkpoints" / "latest").mkdir(parents=True)
    (run_dir / "checkpoints" / ".latest.x1y2.tmp").mkdir()
    (run_dir / "checkpoints" / ".latest.x1y2.tmp" / "model.safetensors").write_bytes(b"half")
    (run_dir / ".metrics.jsonl.a1b2.tmp").write_text("half")
    (run_dir / "metrics.jsonl").write_text("{}\n")
    (run_dir / "checkpoints" / "latest" / "config.json").write_text("{}")
    remove_debris(run_dir)
    assert sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*")) == [
        "checkpoints",
        "checkpoints/latest",
        "checkpoints/latest/config.json",
        "metrics.jsonl",
    ]
    remove_debris(tmp_path / "missing")  # a cell that has no directory yet


@pytest.mark.slow
def test_study_runs_stops_and_continues(tmp_path):
    out = tmp_path / "study"
    messages: list[str] = []

    def stop_at_third_cell(message: str) -> None:
        messages.append(message)
        if "cell 3/4" in message:
            raise Stop

    with pytest.raises(Stop):
        run_study(SPEC, out, echo=stop_at_third_cell)
    first = {c.name: read_metrics(out / "cells" / c.name) for c in cells(SPEC)[:2]}
    assert all((out / "cells" / name / CELL_DONE).is_file() for name in first)
    assert "cell 1/4 lift-2d-diffusion_policy-small-s0: training; 3 more to run after it" in messages[0]
    partial = (out / "results.md").read_text()  # the table so far: the two finished cells
    assert "lift 2 demos" in partial and "lift 3 demos" not in partial

    messages.clear()
    results = run_study(SPEC, out, echo=messages.append)
    # the finished cells were skipped (their logs unchanged), the others trained
    assert [m.split(":")[0] for m in messages[:-1]] == [
        "[study] cell 3/4 lift-3d-diffusion_policy-small-s0",
        "[study] cell 4/4 lift-3d-isp_so2-tiny-s0",
    ]
    assert {name: read_metrics(out / "cells" / name) for name in first} == first
    assert [r["cell"] for r in results] == [c.name for c in cells(SPEC)]
    for record in results:
        assert record["steps"] == 3
        assert len(record["evals"]) >= 1 and record["best_success"] == 0.0  # no lift in 8 steps
        assert record["best_success"] == max(e[2] for e in record["evals"])
        config = json.loads((out / "cells" / record["cell"] / "config.json").read_text())
        assert config["train"]["seed"] == 0 and config["data"]["n_demos"] == record["demos"]
        assert config["train"]["eval_seed"] == 100_000
    assert [json.loads(line)["cell"] for line in (out / "results.jsonl").read_text().splitlines()] == [
        c.name for c in cells(SPEC)
    ]
    table = (out / "results.md").read_text()
    assert "| diffusion_policy:small |" in table and "lift 3 demos" in table
    for plot in ("success_vs_demos.png", "success_vs_time.png", "learning_curves.png"):
        assert (out / plot).stat().st_size > 0
    assert all(len(r["action_errors"]) >= 1 and r["action_errors"][-1][1] == 3 for r in results)

    # a finished study trains nothing more; another study in the same folder is refused
    messages.clear()
    run_study(SPEC, out, echo=messages.append)
    assert len(messages) == 1 and "4 cells done" in messages[0]
    with pytest.raises(ConfigError, match="holds another study"):
        run_study(StudySpec(**{**SPEC.to_dict(), "steps": 4}), out, echo=messages.append)


def test_table_reports_mean_and_spread_over_seeds():
    results = [
        {"method": "a", "task": "lift", "demos": 10, "best_success": s, "wall_s": 60.0} for s in (0.5, 0.7, 0.9)
    ] + [
        {"method": "b", "task": "lift", "demos": 10, "best_success": 0.2, "wall_s": 120.0},
        {"method": "a", "task": "stack_d1", "demos": 10, "best_success": 0.0, "wall_s": 180.0},
    ]
    rows = {(r["method"], r["task"]): r for r in summarize(results)}
    assert rows["a", "lift"]["mean"] == pytest.approx(0.7) and rows["a", "lift"]["spread"] == pytest.approx(0.2)
    assert rows["b", "lift"]["seeds"] == 1 and rows["b", "lift"]["spread"] == 0.0
    table = format_table(summarize(results))
    # the mean leaves out stack_d1, which b has no result in; the wall time is over all of a's cells,
    # (3 x 60 + 180) / 4 s, not the mean of its two columns' means, (60 + 180) / 2 s
    assert "| method | lift 10 demos | stack_d1 10 demos | mean over shared columns | wall time per cell |" in table
    assert "| a | 70 ± 20 (3) | 0 ± 0 (1) | 70.0 | 1.5 min |" in table
    assert "| b | 20 ± 0 (1) | - | 20.0 | 2.0 min |" in table


def test_table_columns_follow_the_study_task_order_then_demos():
    results = [
        {"method": "a", "task": t, "demos": d, "best_success": 0.5, "wall_s": 60.0}
        for t, d in (("stack_d1", 100), ("lift", 50), ("stack_d1", 50))
    ]
    assert "| method | stack_d1 50 demos | stack_d1 100 demos | lift 50 demos |" in format_table(summarize(results))


def test_table_has_a_column_per_frame_rotation():
    results = [
        {
            "method": "a",
            "task": "lift",
            "demos": 10,
            "best_success": s,
            "wall_s": 60.0,
            "frame_rotation_success": {"z:45": r, "x:90,y:90": 0.1},
        }
        for s, r in ((0.5, 0.4), (0.9, 0.6), (0.7, None))
    ]
    results.append(
        {
            "method": "a",
            "task": "lift",
            "demos": 20,
            "best_success": 0.3,
            "wall_s": 60.0,
            "frame_rotation_success": {"z:45": None, "x:90,y:90": None},
        }
    )  # not evaluated rotated (yet)
    rows = summarize(results)
    assert rows[0]["rotations"]["z:45"] == {
        "seeds": 2,
        "mean": pytest.approx(0.5),
        "spread": pytest.approx(0.1414, abs=1e-4),
    }
    table = format_table(rows)
    assert (
        "| method | lift 10 demos | lift 10 demos, frame z:45 | lift 10 demos, frame x:90,y:90 | lift 20 demos | "
        "mean over shared unrotated columns |"
    ) in table
    assert "| a | 70 ± 20 (3) | 50 ± 14 (2) | 10 ± 0 (3) | 30 ± 0 (1) | 50.0 | 1.0 min |" in table


def test_frame_rotations_are_checked_when_the_spec_is_built():
    grid = {"methods": ("isp_so2",), "tasks": ("lift",), "demos": (2,), "steps": 1}
    for bad, why in [
        ("w:10", "unknown axis"),
        ("z45", "missing ':'"),
        ("i60:60", "0-59"),
        ("z:nan", "finite"),
        ("z:inf", "finite"),
    ]:
        with pytest.raises(ConfigError, match=f"frame rotation '{bad}': .*{why}"):
            StudySpec(**grid, frame_rotations=("z:45", bad))
    with pytest.raises(ConfigError, match="'Z: 45' is given twice"):
        StudySpec(**grid, frame_rotations=("z:45", "Z: 45"))
    with pytest.raises(ConfigError, match="expected a list of rotation specs"):
        StudySpec.from_dict({**grid, "frame_rotations": "z:45"})
    with pytest.raises(ConfigError, match="train.top_k=0"):
        StudySpec(**grid, frame_rotations=("z:45",), overrides={"train.top_k": "0"})
    spec = StudySpec.from_dict({**grid, "frame_rotations": ["z:45", "x:90,y:90"]})
    assert spec.frame_rotations == ("z:45", "x:90,y:90")
    assert spec.differences(StudySpec(**grid)) == []  # the rotations may change between sessions
    names = [
        frame_rotation_path(Path("cell"), text).name for text in ("z:45", "Z: 45", "z:-45", "x:90,y:90", "quat:0,0,1,1")
    ]
    assert names == ["z=45.json", "z=45.json", "z=-45.json", "x=90,y=90.json", "quat=0,0,1,1.json"]


def test_suggested_frame_rotations_are_in_the_groups_they_claim():
    """The help's set: in isp_so2's group (C8) and not isp_so3's (I60), in neither, in I60 and not C8."""
    from isp.policies.base import make_policy
    from isp.policies.frame_rotation import distance_to_group, parse_frame_rotation
    from isp.train.cli_study import SUGGESTED_FRAME_ROTATIONS

    groups = {name: make_policy(name, "tiny").symmetry_group().numpy() for name in ("isp_so2", "isp_so3")}
    assert [len(groups["isp_so2"]), len(groups["isp_so3"])] == [8, 60]

    def member(text: str, name: str) -> bool:
        distance = distance_to_group(parse_frame_rotation(text), groups[name])
        assert distance < 1e-12 or distance > 0.1
        return distance < 1e-12

    assert [(member(t, "isp_so2"), member(t, "isp_so3")) for t in SUGGESTED_FRAME_ROTATIONS] == [
        (True, False),
        (False, False),
        (False, True),
    ]


# one cell, evaluated in two rotated frames on the same two episodes as its training evaluations
ROTATED_SPEC = StudySpec(
    methods=("isp_so2",),
    tasks=("lift",),
    demos=(2,),
    seeds=(0,),
    preset="tiny",
    steps=2,
    eval_every=1,
    episodes=2,
    eval_horizon=8,
    workers=1,
    frame_rotations=("z:45", "x:90,y:90"),
    overrides={
        "train.batch_size": "8",
        "train.num_workers": "0",
        "train.action_error_every": "0",
        "train.eval_videos": "0",
        "data.rotation_augmentation": "false",
    },
)


@pytest.mark.slow
def test_study_evaluates_the_best_checkpoint_in_rotated_frames_and_resumes_them(tmp_path):
    out = tmp_path / "study"
    run_dir = out / "cells" / "lift-2d-isp_so2-tiny-s0"
    messages: list[str] = []

    def rotated() -> list[str]:
        found = [m.rsplit(" ", 1)[1] for m in messages if "in the frame rotated by" in m]
        messages.clear()
        return found

    [record] = run_study(ROTATED_SPEC, out, echo=messages.append)
    assert rotated() == ["z:45", "x:90,y:90"]
    successes = record["frame_rotation_success"]
    assert list(successes.items()) == [("z:45", 0.0), ("x:90,y:90", 0.0)]  # no lift in 8 steps
    checkpoint = run_dir / "checkpoints" / record["best_checkpoint"]
    assert record["best_checkpoint"].startswith("best-")
    assert json.loads((checkpoint / "config.json").read_text())["metadata"]["step"] == record["best_step"]
    for text, success in successes.items():
        stored = json.loads(frame_rotation_path(run_dir, text).read_text())
        assert (stored["frame_rotation_spec"], stored["eval/success_rate"], stored["checkpoint"]) == (
            text,
            success,
            str(checkpoint),
        )
        assert success == sum(e["success"] for e in stored["per_episode"]) / len(stored["per_episode"])
        assert stored["frame_rotation_in_symmetry_group"] is (text == "z:45")  # in isp_so2's C8; the tilt is not
        assert [e["seed"] for e in stored["per_episode"]] == [100_000, 100_001]  # the training evaluations' episodes
        assert all(e["steps"] <= 8 for e in stored["per_episode"])
    assert json.loads((out / "results.jsonl").read_text())["frame_rotation_success"] == successes
    table = (out / "results.md").read_text()
    assert "| lift 2 demos | lift 2 demos, frame z:45 | lift 2 demos, frame x:90,y:90 |" in table
    assert f"| {100 * successes['z:45']:.0f} ± 0 (1) | {100 * successes['x:90,y:90']:.0f} ± 0 (1) |" in table

    # an interrupted evaluation (its file missing) is the only one a re-run does
    kept = frame_rotation_path(run_dir, "x:90,y:90")
    before = kept.stat().st_mtime_ns
    frame_rotation_path(run_dir, "z:45").unlink()
    [again] = run_study(ROTATED_SPEC, out, echo=messages.append)
    assert rotated() == ["z:45"] and again["frame_rotation_success"] == successes and kept.stat().st_mtime_ns == before

    # another set of rotations in a later session: only the new one is evaluated, the dropped one leaves the table
    changed = StudySpec(**{**ROTATED_SPEC.to_dict(), "frame_rotations": ("x:90,y:90", "z:30")})
    [last] = run_study(changed, out, echo=messages.append)
    assert rotated() == ["z:30"] and list(last["frame_rotation_success"]) == ["x:90,y:90", "z:30"]
    table = (out / "results.md").read_text()
    assert "frame z:30" in table and "frame z:45" not in table
    assert json.loads((out / "study.json").read_text())["frame_rotations"] == ["x:90,y:90", "z:30"]


PAPER_SPEC = Path(__file__).resolve().parents[2] / "configs" / "paper_protocol.json"


def _paper_spec(**changes) -> StudySpec:
    return StudySpec.from_dict({**json.loads(PAPER_SPEC.read_text()), **changes})


def test_paper_protocol_covers_every_task_with_the_papers_settings(tmp_path):
    from isp.sim.tasks import TASKS
    from isp.train.config import build_run_config

    spec = _paper_spec()
    assert set(spec.tasks) == set(TASKS) and spec.demos == (100, 200) and spec.seeds == (0, 1, 2)
    assert spec.steps is None and spec.minutes is None and spec.episodes == 50
    grid = cells(spec)
    assert len(grid) == 5 * len(TASKS) * 2 * 3 and grid[0].name == "lift-100d-isp_so3-paper-s0"
    first = grid[0]
    config = build_run_config(
        first.policy,
        tmp_path / "lift.hdf5",
        n_demos=first.demos,
        preset=first.preset,
        overrides=cell_overrides(spec, first, None),
    )
    tc = config.train
    assert (tc.lr, tc.batch_size, tc.lr_scheduler, tc.lr_warmup_steps) == (1e-4, 64, "cosine", 500)
    assert tc.epochs is None and tc.max_steps is None and tc.rollout_every is None  # 60000 / n and 1000 / n
    assert config.policy_config.lmax == 6 and config.policy_config.group == "I60"


@pytest.mark.slow
def test_paper_protocols_first_cell_starts_and_checkpoints_on_the_cpu(tmp_path):
    """The first cell at the paper's sizes, cut to 2 demos, a batch of 2 and one step, no rollouts.

    It takes well under a minute on an idle 2-core machine (the printed time); the bound is 5
    minutes because a loaded machine took 92 s (a timed test must not fail with the load), while a
    cell that trained or evaluated for real would take hours."""
    import time

    from isp.sim.tasks import TASKS

    spec = _paper_spec(
        tasks=(next(iter(TASKS)),),
        demos=(2,),
        seeds=(0,),
        methods=("isp_so3",),
        workers=1,
        overrides={
            "train.batch_size": "2",
            "train.max_steps": "1",
            "train.rollout_every": "0",
            "train.num_workers": "0",
            "train.val_every": "0",
            "train.action_error_every": "0",
        },
    )
    start = time.perf_counter()
    run_study(spec, tmp_path / "paper", echo=lambda message: None)
    seconds = time.perf_counter() - start
    run_dir = tmp_path / "paper" / "cells" / "lift-2d-isp_so3-paper-s0"
    state = json.loads((run_dir / "checkpoints" / "latest" / "training_state.json").read_text())["state"]
    print(f"\npaper protocol, first cell cut to one step: {seconds:.0f} s including 2 demos")
    assert state["step"] == 1 and state["finished"]
    assert json.loads((run_dir / "config.json").read_text())["policy_config"]["encoder_channels"] == [
        16,
        16,
        32,
        64,
        128,
    ]
    assert seconds < 300


def test_learning_curves_average_seeds_by_evaluation_index_and_say_which_error(tmp_path):
    from isp.train.study_report import _error_column, _mean_curve, _plot_learning_curves

    assert _mean_curve([[(100, 0.2), (200, 0.6)], [(100, 0.4), (200, 0.8), (300, 1.0)]]) == (
        [100, 200],
        [pytest.approx(0.3), pytest.approx(0.7)],
    )
    with_val = {"action_errors": [[10.0, 100, 20.0, 15.0], [20.0, 200, 18.0, 12.0]]}
    without_val = {"action_errors": [[10.0, 100, None, 15.0]]}
    assert _error_column([with_val])[0] == 2 and "held-out" in _error_column([with_val])[1]
    assert _error_column([with_val, without_val]) == (3, "open-loop position error, training windows (mm)")
    results = [
        {
            "method": m,
            "task": "stack_d1",
            "demos": 100,
            "seed": s,
            "evals": [[60.0 * k, 500 * k, 0.1 * k] for k in (1, 2)],
            **with_val,
        }
        for m in ("isp_so2:cpu", "diffusion_policy:cpu")
        for s in (0, 1)
    ] + [
        {"method": "isp_so2:cpu", "task": "lift", "demos": 50, "seed": 0, "evals": [[30.0, 100, 0.5]]}
    ]  # a record of before
    _plot_learning_curves(results, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").stat().st_size > 10_000
