"""Seeded work in worker processes (spawn), dispatched lazily and returned in submission order.

Each worker builds its expensive state once (an environment, an agent) with ``initializer`` and
then maps ``fn`` over the items it is sent. Only ``workers * 2`` items are in flight at a time, so
an endless item stream (seeds until enough demos succeed) is fine and stopping early wastes little.
With ``workers <= 1`` everything runs in the calling process.
"""

from __future__ import annotations

import multiprocessing as mp
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


_INIT_ERROR: str | None = None


def _guarded_init(initializer: Callable[..., None], initargs: tuple[Any, ...]) -> None:
    """Run the worker initializer; keep its error for the first task (a raising initializer would
    make the pool restart the worker forever)."""
    global _INIT_ERROR
    try:
        initializer(*initargs)
    except BaseException:  # noqa: BLE001 - reported through the first task
        import traceback

        _INIT_ERROR = traceback.format_exc()


def _guarded_call(fn: Callable[[T], R], item: T) -> R:
    if _INIT_ERROR is not None:
        raise RuntimeError(f"worker initialisation failed:\n{_INIT_ERROR}")
    return fn(item)


def ordered_map(
    initializer: Callable[..., None],
    initargs: tuple[Any, ...],
    fn: Callable[[T], R],
    items: Iterable[T],
    workers: int = 1,
) -> Iterator[tuple[T, R]]:
    """Yield ``(item, fn(item))`` in the order of ``items``; closing the iterator stops the workers."""
    items = iter(items)
    if workers <= 1:
        initializer(*initargs)
        for item in items:
            yield item, fn(item)
        return
    context = mp.get_context("spawn")
    pool = context.Pool(workers, initializer=_guarded_init, initargs=(initializer, initargs))
    try:
        pending: deque = deque()

        def submit() -> None:
            for item in items:
                pending.append((item, pool.apply_async(_guarded_call, (fn, item))))
                return

        for _ in range(2 * workers):
            submit()
        while pending:
            item, handle = pending.popleft()
            result = handle.get()
            submit()
            yield item, result
        pool.close()
        pool.join()
    finally:
        pool.terminate()
