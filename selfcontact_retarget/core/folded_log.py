"""Repeated messages folded: the first of a kind per source per window, then one line of counts.

A tracking source that flickers (a tracker hidden for a few frames, again and again) would
otherwise log a line per loss and per return: 146 lines for the demo's four avatars. A
:class:`FoldedLog` logs the first event of a window (5 s of the wall clock) as it comes, keeps
the others of that window at debug level (``-v`` shows them), and says how many there were and
of what when the window closes (the next event after it, or :meth:`FoldedLog.flush`), at the
level of the most serious event it counted.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable

__all__ = ["FoldedLog"]


class FoldedLog:
    """Folds ``logger``'s repeated events of one ``source`` into one line per ``window``
    seconds (see the module docstring); ``clock`` gives seconds (monotonic)."""

    def __init__(self, logger: logging.Logger, source: str, window: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger, self.source, self.window, self.clock = logger, source, window, clock
        self._start: float | None = None
        self._last = 0.0
        self._kinds: Counter[str] = Counter()
        self._names: dict[str, None] = {}
        self._level = logging.INFO

    def event(self, level: int, kind: str, name: str, message: str, *args: object) -> None:
        """One event of ``kind`` ("lost", "back") about ``name``: logged at ``level`` if it
        opens a window, else counted (and logged at debug level)."""
        now = self.clock()
        if self._start is not None and now - self._start < self.window:
            self._kinds[kind] += 1
            self._level = max(self._level, level)
            self._names[name] = None
            self._last = now
            self.logger.debug(message, *args)
            return
        self.flush()
        self._start = self._last = now
        self.logger.log(level, message, *args)

    def flush(self) -> None:
        """Say what the open window counted (nothing if it counted nothing) and close it."""
        if self._kinds:
            total = sum(self._kinds.values())
            kinds = ", ".join(f"{kind} {count}" for kind, count in sorted(self._kinds.items()))
            self.logger.log(self._level, "%s: %d more %s events within %.1f s (%s: %s; -v "
                            "lists them)", self.source, total, self.source,
                            self._last - (self._start or 0), kinds, ", ".join(self._names))
        self._start = None
        self._level = logging.INFO
        self._kinds.clear()
        self._names.clear()
