"""Paired comparison of each study cell's rotated-frame evaluations with its unrotated one.

    python benchmarks/study_paired.py STUDY_OUT

Every rotated evaluation runs the same 50 episode seeds (the same initial states) as the cell's
unrotated evaluation of the same checkpoint (the one at its training step), so the two are compared
episode by episode: ``lost`` counts episodes that succeed unrotated and fail rotated, ``gained`` the
reverse. Under "the rotation changes nothing in
law" each discordant episode is a fair coin, and McNemar's exact test gives the two-sided p-value
2 P(Binomial(lost + gained, 1/2) <= min(lost, gained)). The last lines pool every cell of a method
for each rotation.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from math import comb
from pathlib import Path

from isp.train.metrics import read_metrics
from isp.train.study import StudySpec, cells


def mcnemar_p(lost: int, gained: int) -> float:
    n = lost + gained
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(comb(n, k) for k in range(min(lost, gained) + 1)) / 2**n)


def outcomes(record: dict) -> dict[int, bool]:
    return {int(e["seed"]): bool(e["success"]) for e in record["per_episode"]}


def evals_by_step(run_dir: Path) -> dict[int, dict]:
    """The run's unrotated evaluations, keyed by training step (the last one of a step wins)."""
    return {r["step"]: r for r in read_metrics(run_dir) if r.get("kind") == "eval"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study_out", type=Path)
    args = parser.parse_args()
    spec = StudySpec.from_dict(json.loads((args.study_out / "study.json").read_text()))
    method_of = {cell.name: cell.method for cell in cells(spec)}
    pooled: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    print("| cell | frame | unrotated | rotated | lost | gained | McNemar p |\n|---|---|---|---|---|---|---|")
    for run_dir in sorted((args.study_out / "cells").iterdir()):
        rotated = sorted((run_dir / "frame_rotations").glob("*.json"))
        if not rotated:
            continue
        method = method_of[run_dir.name]
        unrotated = evals_by_step(run_dir)
        for path in rotated:
            record = json.loads(path.read_text())
            frame, step = record["frame_rotation_spec"], record["metadata"]["step"]
            if step not in unrotated:
                raise SystemExit(f"{run_dir / 'metrics.jsonl'}: no 'eval' record at step {step}")
            base = outcomes(unrotated[step])
            moved = outcomes(record)
            if moved.keys() != base.keys():
                raise SystemExit(
                    f"{path}: its episode seeds differ from the unrotated eval's in {run_dir / 'metrics.jsonl'}"
                )
            lost = sum(base[s] and not moved[s] for s in base)
            gained = sum(moved[s] and not base[s] for s in base)
            pooled[method, frame][0] += lost
            pooled[method, frame][1] += gained
            print(
                f"| {run_dir.name} | {frame} | {sum(base.values())} | {sum(moved.values())} | {lost} | {gained} "
                f"| {mcnemar_p(lost, gained):.3f} |"
            )
    print("\n| method | frame | lost | gained | McNemar p (pooled over cells) |\n|---|---|---|---|---|")
    for (method, frame), (lost, gained) in sorted(pooled.items()):
        print(f"| {method} | {frame} | {lost} | {gained} | {mcnemar_p(lost, gained):.3f} |")


if __name__ == "__main__":
    main()
