"""Test helper: count host -> device transfers of a policy's predict_action.

The 'meta' device stands in for an accelerator (shapes only, no data): every copy from the host
(CPU) to the policy's device shows up as an op whose output lies on another device than its inputs.
"""

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves


class CrossDeviceLog(TorchDispatchMode):
    """Records every op whose output lies on another device than an input (a transfer)."""

    def __init__(self):
        super().__init__()
        self.transfers = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        inputs = {t.device for t in tree_leaves((args, kwargs)) if isinstance(t, torch.Tensor)}
        outputs = {t.device for t in tree_leaves(out) if isinstance(t, torch.Tensor)}
        if outputs - inputs and inputs:
            self.transfers.append(str(func))
        return out


def count_transfers(policy, obs, steps, sampler):
    """Transfers of one predict_action with a CPU generator, the policy on the 'meta' device
    standing in for an accelerator (shapes only: every host -> device copy shows up)."""
    policy.set_sampler(sampler, steps)
    policy = policy.to("meta")
    obs = {k: v.to("meta") for k, v in obs.items()}
    policy.predict_action(obs)  # warm the per-device schedule tables
    log = CrossDeviceLog()
    with log:
        policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    return log.transfers
