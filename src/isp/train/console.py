"""The trainer's terminal output on rank 0: set-up messages and the progress bar of the steps.

While the bar is open, messages are written above it; its last line shows the latest training
figures (loss, learning rate, samples per second, epoch) followed by the pinned ones (the latest
action error).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any


class Console:
    """Prints on rank 0 only (``enabled``); ``echo`` prints a message when no bar is open."""

    def __init__(self, echo: Callable[[str], None], enabled: bool):
        self._echo = echo
        self.enabled = enabled
        self._bar: Any = None
        self._figures: dict[str, Any] = {}
        self._pinned: dict[str, Any] = {}

    def say(self, message: str) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(message)
        else:
            self._echo(message)

    def open_bar(self, total: int, initial: int, show: bool) -> None:
        """A bar over optimiser steps ``initial`` .. ``total`` (hidden unless ``show`` and rank 0)."""
        from tqdm.auto import tqdm

        self._bar = tqdm(
            total=total,
            initial=initial,
            unit="step",
            dynamic_ncols=True,
            desc="train",
            disable=not (self.enabled and show),
            mininterval=1.0 if sys.stderr.isatty() else 30.0,
        )

    def step(self) -> None:
        self._bar.update(1)

    def set_total(self, total: int) -> None:
        """Move the bar's end (and so its ETA)."""
        self._bar.total = total

    def show(self, **values: Any) -> None:
        """The bar's training figures (drawn at its next refresh)."""
        self._figures = values
        self._bar.set_postfix({**self._figures, **self._pinned}, refresh=False)

    def pin(self, **values: Any) -> None:
        """Figures that stay on the bar, after the training ones, until pinned again (drawn now)."""
        self._pinned = values
        self._bar.set_postfix({**self._figures, **self._pinned})

    def close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
