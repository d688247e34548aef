"""The window manager's progress counter for long operators, and the log beside it."""

import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import bpy

__all__ = ["window_progress"]


@contextmanager
def window_progress(context: bpy.types.Context, logger: logging.Logger, what: str, *,
                    steps: int = 100,
                    level: int = logging.INFO) -> Iterator[Callable[[float, str], None]]:
    """A ``progress(fraction, text)`` callback for the ``with`` block: each call is logged on
    ``logger`` ("what: 40% text") and, with a window (not in background mode), moves the cursor
    counter over ``steps`` steps; the counter is ended when the block is left."""
    wm = None if bpy.app.background else context.window_manager
    if wm is not None:
        wm.progress_begin(0, steps)

    def progress(fraction: float, text: str) -> None:
        logger.log(level, "%s: %3.0f%% %s", what, 100 * fraction, text)
        if wm is not None:
            wm.progress_update(int(steps * fraction))

    try:
        yield progress
    finally:
        if wm is not None:
            wm.progress_end()
