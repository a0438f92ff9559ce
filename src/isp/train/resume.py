"""Resuming a run: the trainer's ``checkpoints/latest`` written with all a resumed run needs, and restored.

A checkpoint holds the :class:`~isp.train.learner.Learner` (raw weights, optimiser, scheduler,
EMA), the RNG states of every process (torch, numpy, python; gathered on rank 0) and the
counters; restoring it puts all of them back, so that the resumed run continues exactly as the
uninterrupted one would have.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from isp.errors import CheckpointError
from isp.policies.base import Policy, read_checkpoint
from isp.train import distributed as dist_utils
from isp.train.checkpoint_dirs import LATEST, TopK, write_checkpoint
from isp.train.learner import Learner, seed_everything
from isp.train.metrics import truncate_metrics
from isp.train.rundir import CHECKPOINTS, latest_checkpoint
from isp.train.state import load_state, rng_state, set_rng_state


@dataclass(frozen=True)
class Counters:
    """Where a run stands: optimiser steps, completed epochs, wall time over all its sessions."""

    step: int
    epoch: int
    elapsed_s: float


def save_latest(
    run_dir: Path,
    learner: Learner,
    counters: Counters,
    top_k: TopK,
    metadata: dict[str, Any],
    ctx: dist_utils.DistContext,
    finished: bool,
) -> Path:
    """Write ``checkpoints/latest`` (rank 0; every process takes part in gathering the RNG states
    and checking that the replicas agree) and return its path."""
    check_replicas(learner.policy, ctx, counters.step)
    rngs = gather_rng_states(ctx)
    path = run_dir / CHECKPOINTS / LATEST
    if ctx.is_main:
        state = {
            **learner.state_dict(),
            "rng": rngs,
            "step": counters.step,
            "epoch": counters.epoch,
            "elapsed_s": counters.elapsed_s,
            "top_k": top_k.to_list(),
            "world_size": ctx.world_size,
            "finished": finished,
        }
        write_checkpoint(path, learner.deploy_policy, state, metadata)
    dist_utils.barrier(ctx)
    return path


def restore_latest(
    run_dir: Path,
    learner: Learner,
    policy_name: str,
    top_k: int,
    seed: int,
    ctx: dist_utils.DistContext,
    device: torch.device,
    say: Callable[[str], None],
) -> tuple[Counters, TopK]:
    """Load ``checkpoints/latest`` into ``learner`` and this process's RNGs; drop the log records
    past the checkpoint (rank 0). Returns its counters and its top-k list (pruned to the
    directories that exist).

    CheckpointError when it holds another policy, a finished run, or a state that does not fit.
    A process without a saved RNG state (the run resumes with more processes) is seeded from
    (seed, rank, epoch).
    """
    ckpt = latest_checkpoint(run_dir)
    say(f"[train] resuming from {ckpt} ...")
    held = read_checkpoint(ckpt)["policy"]
    if held != policy_name:
        raise CheckpointError(f"{ckpt}: holds a {held!r} policy but the run trains {policy_name!r}")
    state = load_state(ckpt, map_location=device)
    if state.get("finished"):
        raise CheckpointError(
            f"{run_dir}: the run has finished ({state['epoch']} epochs, {state['step']} steps); nothing to resume"
        )
    try:
        learner.load_state_dict(state)
    except (KeyError, RuntimeError, ValueError) as exc:
        raise CheckpointError(
            f"{ckpt}: training state does not fit this run ({type(exc).__name__}: {str(exc).splitlines()[0]})"
        ) from None
    counters = Counters(int(state["step"]), int(state["epoch"]), float(state["elapsed_s"]))
    best = TopK(run_dir / CHECKPOINTS, top_k, state["top_k"])
    best.entries = [e for e in best.entries if (best.root / e.name).is_dir()]
    best.prune()
    rngs = state["rng"]
    if len(rngs) != ctx.world_size:
        say(
            f"[train] the run was trained with {len(rngs)} processes and resumes with {ctx.world_size}: "
            "the data split changes, so results will not match an uninterrupted run bit for bit"
        )
    if ctx.rank < len(rngs):
        set_rng_state(rngs[ctx.rank])
    else:
        seed_everything(seed + 7919 * ctx.rank + counters.epoch)
    if ctx.is_main:
        truncate_metrics(run_dir, counters.step, counters.epoch)
    say(f"[train] resumed at epoch {counters.epoch}, step {counters.step}")
    return counters, best


def check_replicas(policy: Policy, ctx: dist_utils.DistContext, step: int) -> None:
    """Data-parallel processes must hold the same weights; a divergence is a bug, never saved."""
    if not ctx.enabled:
        return
    import torch.distributed as dist

    flat = torch.cat([p.detach().double().flatten() for p in policy.parameters()])
    mine = torch.stack([flat.sum(), flat.square().sum(), (flat * torch.arange(len(flat), device=flat.device)).sum()])
    gathered = [torch.empty_like(mine) for _ in range(ctx.world_size)]
    dist.all_gather(gathered, mine)
    if any(not torch.equal(g, gathered[0]) for g in gathered):
        raise RuntimeError(
            f"data-parallel replicas diverged at step {step}: weight checksums {[g.tolist() for g in gathered]}"
        )


def gather_rng_states(ctx: dist_utils.DistContext) -> list[dict[str, Any]]:
    """RNG states of every process (rank order); only rank 0's list is complete."""
    mine = rng_state()
    if not ctx.enabled:
        return [mine]
    import torch.distributed as dist

    gathered: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(gathered, _rng_to_lists(mine))
    return [_rng_from_lists(g) for g in gathered]


def _rng_to_lists(state: dict[str, Any]) -> dict[str, Any]:
    """RNG states with tensors/arrays as lists (for all_gather_object between processes)."""
    out = {
        "torch": state["torch"].tolist(),
        "numpy": {**state["numpy"], "keys": state["numpy"]["keys"].tolist()},
        "python": state["python"],
    }
    if "cuda" in state:
        out["cuda"] = [s.tolist() for s in state["cuda"]]
    return out


def _rng_from_lists(state: dict[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`_rng_to_lists`."""
    out = {
        "torch": torch.tensor(state["torch"], dtype=torch.uint8),
        "numpy": {**state["numpy"], "keys": torch.tensor(state["numpy"]["keys"], dtype=torch.int64)},
        "python": state["python"],
    }
    if "cuda" in state:
        out["cuda"] = [torch.tensor(s, dtype=torch.uint8) for s in state["cuda"]]
    return out
