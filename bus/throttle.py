"""Log lines said at most once per key and interval, with how often they happened meanwhile.

A flood of hostile or broken messages must not become a flood of log lines: every service logs
what it receives through a `Throttle`. A key's first occurrence is said at once (`(x1)`); the
further ones within `every_s` are counted and said as one line with their count and the last
one's detail, when the interval is over (at the next occurrence, or by one thread shared by
every throttle that looks once a second), or when the service stops (`flush`).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass

TICK_S = 1.0
"""How often the shared thread says the counts whose interval is over."""

OVERFLOW = "warnings of further keys"
"""The key that occurrences of new keys share once `max_keys` keys are being counted."""


@dataclass(slots=True)
class _Count:
    """One key's state: when it may be said next, and what was not said yet."""

    level: int
    due: float
    since: float
    """When the last line of the key was said: the start of the interval its count covers."""
    pending: int = 0
    detail: str = ""
    exc: BaseException | None = None
    total: int = 0


_Line = tuple[int, str, bool | BaseException | None]
"""(level, text, exc_info) of one line to say, once the lock is released."""


class Throttle:
    """Says `what` at most once per `every_s` (per key), with a count, on `logger`; at most
    `max_keys` keys are counted apart (the rest share `OVERFLOW`)."""

    def __init__(self, logger: logging.Logger, every_s: float = 10.0, max_keys: int = 1024,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger, self.every_s, self.max_keys, self.clock = logger, every_s, max_keys, clock
        self._counts: dict[str, _Count] = {}
        self._lock = threading.Lock()
        _watch(self)

    def warn(self, what: str, detail: str = "", *, exc_info: bool = False) -> None:
        """A warning `what` (the key; e.g. "malformed result batch on KEY"), `detail` appended
        as is (e.g. ": the reason"); `exc_info` adds the exception being handled."""
        self._note(logging.WARNING, what, detail, exc_info)

    def error(self, what: str, detail: str = "", *, exc_info: bool = False) -> None:
        """The same at error level."""
        self._note(logging.ERROR, what, detail, exc_info)

    def seen(self, what: str) -> int:
        """How often `what` happened since this throttle was made (said or not)."""
        with self._lock:
            count = self._counts.get(what)
            return count.total if count is not None else 0

    def flush(self) -> None:
        """Say every count not said yet, now (a service that stops)."""
        self._say(self._take(lambda c, now: True))

    def say_due(self) -> None:
        """Say the counts whose interval is over (what the shared thread calls)."""
        self._say(self._take(lambda c, now: now >= c.due))

    def _note(self, level: int, what: str, detail: str, exc_info: bool) -> None:
        exc = sys.exc_info()[1] if exc_info else None
        with self._lock:
            now = self.clock()
            count = self._counts.get(what)
            if count is None:
                if len(self._counts) >= self.max_keys:
                    self._forget(now)
                if len(self._counts) >= self.max_keys:
                    what, detail = OVERFLOW, f" [the last: {what[:200]}]{detail}"
                    count = self._counts.get(what)
                if count is None:
                    count = self._counts[what] = _Count(level, due=now, since=now)
            count.total += 1
            count.pending += 1
            count.level, count.detail, count.exc = level, detail, exc
            lines = [self._line(what, count, now, count.pending == 1)] if now >= count.due else []
        self._say(lines, stacklevel=4)  # the line of the caller of `warn` or `error`

    def _forget(self, now: float) -> None:
        """Drop the keys with nothing to say whose interval is over (they start anew)."""
        for what in [w for w, c in self._counts.items() if not c.pending and now >= c.due]:
            del self._counts[what]

    def _take(self, ready: Callable[[_Count, float], bool]) -> list[_Line]:
        with self._lock:
            now = self.clock()
            return [self._line(what, c, now, False) for what, c in self._counts.items()
                    if c.pending and ready(c, now)]

    def _line(self, what: str, count: _Count, now: float, at_once: bool) -> _Line:
        """The line of a key's pending count, which starts its next interval (lock held):
        `(x1)` for an occurrence said as it happens, else the count and the time it covers."""
        n, span = count.pending, now - count.since
        times = "x1" if at_once else f"x{n} in the last {span:.1f} s"
        line = (count.level, f"{what} ({times}){count.detail}", count.exc)
        count.pending, count.detail, count.exc = 0, "", None
        count.due, count.since = now + self.every_s, now
        return line

    def _say(self, lines: list[_Line], stacklevel: int = 1) -> None:
        for level, text, exc in lines:
            self.logger.log(level, "%s", text, exc_info=exc, stacklevel=stacklevel)


_live: weakref.WeakSet[Throttle] = weakref.WeakSet()
_live_lock = threading.Lock()
_ticker: list[threading.Thread] = []


def _watch(throttle: Throttle) -> None:
    """Have the shared thread (started with the first throttle) say `throttle`'s due counts."""
    with _live_lock:
        _live.add(throttle)
        if not _ticker:
            _ticker.append(threading.Thread(target=_tick, name="log-throttle", daemon=True))
            _ticker[0].start()


def _tick() -> None:
    """Say every live throttle's due counts, once every `TICK_S`, for the process's life."""
    while True:
        time.sleep(TICK_S)
        try:
            with _live_lock:
                throttles = list(_live)
            for throttle in throttles:
                throttle.say_due()
        except Exception:  # a broken log handler must not end the thread
            logging.getLogger(__name__).debug("could not say counts", exc_info=True)
