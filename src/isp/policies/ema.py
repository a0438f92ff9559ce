"""Exponential moving average of a model's weights, with the warm-up of Diffusion Policy.

After the n-th call of :meth:`EMA.update` (n = 1, 2, ...), with k = max(0, n - 1 - update_after_step),

    decay_n = 0                                                  if k == 0
            = clamp(1 - (1 + k / inv_gamma)^(-power), min_decay, max_decay)   otherwise
    theta_ema <- decay_n theta_ema + (1 - decay_n) theta

for every floating-point parameter; persistent buffers (the normaliser) are copied, and
non-persistent ones (constants built at construction) are left alone.
This is the formula of diffusers' ``EMAModel`` with ``use_ema_warmup`` (power 0.75 and max
decay 0.9999 as in Diffusion Policy). The averaged copy is made once, at construction.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

STEP_KEY = "ema_step"


def _persistent_buffers(module: nn.Module) -> list[torch.Tensor]:
    """The buffers that go into ``module.state_dict()``, in a fixed order."""
    return [
        buffer
        for sub in module.modules()
        for name, buffer in sub._buffers.items()
        if buffer is not None and name not in sub._non_persistent_buffers_set
    ]


class EMA:
    """Holds the averaged copy ``module`` of a model (eval mode, no gradients)."""

    def __init__(
        self,
        model: nn.Module,
        power: float = 0.75,
        inv_gamma: float = 1.0,
        min_decay: float = 0.0,
        max_decay: float = 0.9999,
        update_after_step: int = 0,
    ):
        if not 0.0 <= min_decay <= max_decay <= 1.0:
            raise ValueError(f"EMA: need 0 <= min_decay <= max_decay <= 1, got {min_decay}, {max_decay}")
        self.power, self.inv_gamma = power, inv_gamma
        self.min_decay, self.max_decay = min_decay, max_decay
        self.update_after_step = update_after_step
        self.step = 0
        self.module = copy.deepcopy(model).eval().requires_grad_(False)
        self._params = [p for p in self.module.parameters() if p.dtype.is_floating_point]
        self._buffers = _persistent_buffers(self.module)

    def decay(self, step: int) -> float:
        """The decay used by the ``step``-th update (1-based)."""
        k = max(0, step - 1 - self.update_after_step)
        if k == 0:
            return 0.0
        value = 1.0 - (1.0 + k / self.inv_gamma) ** (-self.power)
        return min(max(value, self.min_decay), self.max_decay)

    @torch.no_grad()
    def update(self, model: nn.Module) -> float:
        """One averaging step towards ``model`` (same architecture); returns the decay used."""
        self.step += 1
        decay = self.decay(self.step)
        params = [p for p in model.parameters() if p.dtype.is_floating_point]
        if len(params) != len(self._params):
            raise ValueError(f"EMA.update: model has {len(params)} parameters, the average has {len(self._params)}")
        torch._foreach_lerp_(self._params, [p.detach() for p in params], 1.0 - decay)
        buffers = _persistent_buffers(model)
        if len(buffers) != len(self._buffers):
            raise ValueError(
                f"EMA.update: model has {len(buffers)} persistent buffers, the average has {len(self._buffers)}"
            )
        if buffers:
            torch._foreach_copy_(self._buffers, buffers)
        return decay

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        """Overwrite ``model``'s weights and buffers with the averaged ones."""
        model.load_state_dict(self.module.state_dict())

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Plain tensors (safetensors-ready): the averaged module's state plus ``ema_step``."""
        state = {k: v.detach() for k, v in self.module.state_dict().items()}
        if STEP_KEY in state:
            raise ValueError(f"EMA.state_dict: the model has an entry named {STEP_KEY!r}")
        state[STEP_KEY] = torch.tensor(self.step, dtype=torch.int64)
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        if STEP_KEY not in state:
            raise KeyError(f"EMA.load_state_dict: missing {STEP_KEY!r}")
        state = dict(state)
        self.step = int(state.pop(STEP_KEY))
        self.module.load_state_dict(state)
