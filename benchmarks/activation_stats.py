"""Per-layer activation statistics of the ISP image encoder on a dataset's images; prints a table.

    python benchmarks/activation_stats.py DATASET.hdf5 [--policy isp_so2] [--preset small]
        [--seeds 0 1 2 3] [--checkpoint RUN/checkpoints/latest ...] [--set policy.KEY=VALUE ...]

For each initialisation seed (and each trained checkpoint), every ReLU of the C8 CNN
(``C8ImageEncoder.activations``) on ``--batch`` training windows' images (the policy's own image
scaling and centre crop): per regular field (8 channels) or invariant output channel, the fraction of
entries above zero. A unit whose fraction is below 5% is *dead* for these inputs (no gradient reaches
its weights through the ReLU); above 95% it is *linear*. The columns count both per layer, and
``|x|`` is the layer's mean absolute output: its scale, which at the small widths (no normalisation)
differs by up to 1000x between initialisation seeds.
What it showed for the ``small`` presets' 2-field encoder on lift (see ``FieldNorm``): without
per-field normalisation most fields are dead or linear, and 4 of 8 outputs are dead, a different set
per seed; ``policy.encoder_field_norm=true`` leaves none stuck at the head.
"""

from __future__ import annotations

import argparse

import torch

from isp.nn.image_encoder import GROUP_ORDER, C8ImageEncoder


def live_fractions(name: str, x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) ReLU output -> per unit, the fraction > 0: per field of 8 channels, except ``head``
    (invariant channels)."""
    units = x if name == "head" else x.unflatten(1, (-1, GROUP_ORDER)).flatten(2)  # (B, units, ...)
    return (units > 0).double().transpose(0, 1).flatten(1).mean(1)


def encoder_of(policy: torch.nn.Module) -> C8ImageEncoder:
    found = [m for m in policy.modules() if isinstance(m, C8ImageEncoder)]
    if not found:
        raise SystemExit(f"{type(policy).__name__} has no C8 image encoder (image_encoder=resnet?)")
    return found[0]


def report(label: str, policy: torch.nn.Module, images: torch.Tensor) -> None:
    with torch.no_grad():
        layers = encoder_of(policy).activations(images)
    print(f"\n{label}")
    print(f"  {'layer':<16} {'dead':>4} {'lin':>4} {'|x|':>8}  live fraction per unit")
    for name, x in layers.items():
        live = live_fractions(name, x)
        dead, linear = int((live < 0.05).sum()), int((live > 0.95).sum())
        print(
            f"  {name:<16} {dead:>4} {linear:>4} {x.abs().mean().item():>8.2g}  "
            + " ".join(f"{v:.2f}" for v in live.tolist())
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset")
    parser.add_argument("--policy", default="isp_so2")
    parser.add_argument("--preset", default="small")
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3])
    parser.add_argument("--checkpoint", nargs="*", default=[])
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides")
    parser.add_argument("--batch", type=int, default=64, help="training windows whose images are used")
    args = parser.parse_args()

    from isp.data.dataset import build_datasets, collate
    from isp.policies.base import load_policy, policy_class
    from isp.train.config import build_run_config
    from isp.train.learner import seed_everything

    overrides = dict(kv.split("=", 1) for kv in args.set)
    config = build_run_config(args.policy, args.dataset, preset=args.preset, overrides=overrides)
    train_set, _, normalizer = build_datasets(config.data)
    stride = max(len(train_set) // args.batch, 1)
    batch = collate(train_set.__getitems__(list(range(0, stride * args.batch, stride))[: len(train_set)]))
    for seed in args.seeds:
        seed_everything(seed)
        policy = policy_class(args.policy)(config.policy_config).eval()
        policy.set_normalizer(normalizer)
        images = policy.normalize_obs(batch["obs"])["image"].flatten(0, 1)
        report(f"{args.policy} preset {args.preset} {' '.join(args.set)}, initialisation seed {seed}", policy, images)
    for checkpoint in args.checkpoint:
        policy = load_policy(checkpoint).eval()
        steps = policy.config.n_obs_steps  # the checkpoint's history may be shorter than the preset's
        obs = {key: value[:, -steps:] for key, value in batch["obs"].items()}
        images = policy.normalize_obs(obs)["image"].flatten(0, 1)
        report(f"checkpoint {checkpoint}", policy, images)


if __name__ == "__main__":
    main()
