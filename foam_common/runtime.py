"""Process plumbing every program shares: logging, signals, loops, staleness, counters."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

NS_PER_S = 1_000_000_000


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s")


CLOCK_OFFSET_FILE_ENV = "FOAM_FAULT_CLOCK_OFFSET_FILE"
CLOCK_OFFSET_REREAD_S = 0.01


class _SteppedClock:
    """The wall clock plus an offset read from a file: a step of the host's clock (an NTP
    step) injected in a test, in every process given the file at once. Re-read at most
    every 10 ms; a missing or unreadable file is no step. Monotonic time is untouched, as
    in a real step."""

    def __init__(self, path: str) -> None:
        self.path, self.offset_ns, self._next_read = path, 0, 0.0

    def __call__(self) -> int:
        mono = time.monotonic()
        if mono >= self._next_read:
            self._next_read = mono + CLOCK_OFFSET_REREAD_S
            try:
                with open(self.path) as f:
                    self.offset_ns = int(float(f.read().strip() or 0) * NS_PER_S)
            except (OSError, ValueError):
                self.offset_ns = 0
        return time.time_ns() + self.offset_ns


def _wall_clock() -> Callable[[], int]:
    path = os.environ.get(CLOCK_OFFSET_FILE_ENV)
    return _SteppedClock(path) if path else time.time_ns


now_ns: Callable[[], int] = _wall_clock()
"""Wall-clock ns for stamps (shared across processes on one machine). Stamps order and
pair messages; how long ago something *arrived* is measured on the monotonic clock
(:class:`foam_common.bus.Latest`), which a step of the wall clock leaves alone."""


def clock_step_ns() -> int:
    """The injected step now in :func:`now_ns` (0 without one)."""
    if isinstance(now_ns, _SteppedClock):
        now_ns()
        return now_ns.offset_ns
    return 0


def age_s(stamp_ns: int, now: int) -> float:
    return (now - stamp_ns) / NS_PER_S


FUTURE_TOLERANCE_S = 0.5  # a stamp this far ahead of now was made before the clock stepped back


def is_stale(stamp_ns: int | None, now: int, max_age_s: float) -> bool:
    """True when there is no data, it is older than ``max_age_s``, or it is stamped more
    than ``FUTURE_TOLERANCE_S`` ahead of ``now``: made before the wall clock stepped back,
    its age is unknown (a dead sensor's last message would otherwise look fresh for as long
    as the step)."""
    if stamp_ns is None:
        return True
    age = age_s(stamp_ns, now)
    return age > max_age_s or age < -FUTURE_TOLERANCE_S


class Shutdown:
    """SIGTERM/SIGINT set an event that loops poll, so a program stops cleanly."""

    def __init__(self, install: bool = True) -> None:
        self.event = threading.Event()
        if install and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, _frame: Any) -> None:
        logging.getLogger(__name__).info("signal %s: shutting down", signal.Signals(signum).name)
        self.event.set()

    def set(self) -> None:
        self.event.set()

    @property
    def requested(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout_s: float) -> bool:
        return self.event.wait(timeout_s)


class RateLimitedLog:
    """Logs a recurring problem at most once per ``interval_s``, with the count since."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0) -> None:
        self.logger, self.interval_s = logger, interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def warning(self, key: str, msg: str, *args: Any) -> None:
        now = time.monotonic()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self.interval_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return
            n = self._suppressed.pop(key, 0)
            self._last[key] = now
        self.logger.warning(msg + (f" (+{n} similar suppressed)" if n else ""), *args)


@dataclass
class Counters:
    """Messages in, out, dropped (superseded or late) and rejected (malformed)."""

    received: int = 0
    published: int = 0
    dropped: int = 0
    rejected: int = 0
    extra: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            if hasattr(self, name) and name != "extra":
                setattr(self, name, getattr(self, name) + n)
            else:
                self.extra[name] = self.extra.get(name, 0) + n

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return {"received": self.received, "published": self.published,
                    "dropped": self.dropped, "rejected": self.rejected, **self.extra}


class Transitions:
    """Logs a mode change once (not every tick) and remembers the current mode."""

    def __init__(self, logger: logging.Logger, initial: str) -> None:
        self.logger, self.mode = logger, initial

    def set(self, mode: str, reason: str = "") -> bool:
        if mode == self.mode:
            return False
        self.logger.warning("mode %s -> %s%s", self.mode, mode, f": {reason}" if reason else "")
        self.mode = mode
        return True


TRIM_EVERY_S = 60.0


class HeapTrim:
    """Hands the C heap's free pages back to the system every ``TRIM_EVERY_S`` (glibc's
    ``malloc_trim``; elsewhere nothing). A service's heap in use stays flat, but each burst
    of allocations that needs more leaves glibc a new stretch of heap, which it keeps once
    freed: over a soak the planner's RSS grew in steps, all of it free heap."""

    def __init__(self) -> None:
        self._next = time.monotonic() + TRIM_EVERY_S
        self._trim: Callable[[int], int] | None = None
        try:
            import ctypes

            self._trim = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):  # not glibc
            pass

    def maybe(self) -> None:
        if self._trim is not None and time.monotonic() >= self._next:
            self._next = time.monotonic() + TRIM_EVERY_S
            self._trim(0)
