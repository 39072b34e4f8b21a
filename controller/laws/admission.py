"""Whether a law's tick may start in the time left of the tick's budget.

A law whose tick cannot be stopped once started (the mink peer's Python loops) is not
started when its recent ticks took longer than ``fit`` times the time left: the tick is then
a counted fallback without its cost (docs/architecture.md §2). The expectation is the median
of the times the law reports for the last ``window`` ticks that ran (the mink peer: its
tick's thread CPU time). The first ``learn`` ticks always run, to learn it (the first ticks
are several times slower than the next). A law held off starts one tick every ``retry_s``
anyway (a probe: at 1 kHz one tick in 2000, so that a law that cannot fit costs the control
loop no more than that); a probe that fits in the time it had starts a new window with its
own time alone, so the law runs again as long as its ticks keep fitting. (A new window whose
first ``window`` ticks all ran whatever the time left, as the mink peer's rule first had it,
let runs of 8 ticks of 0.9-1.3 ms of CPU through, measured on mink-links with ProxQP at 1,000
points.) Without a budget (offline runs) every tick runs.
"""

from __future__ import annotations

import statistics
from collections import deque

from controller.errors import ConfigError


class Admission:
    """The start rule of one law (module docstring).

    Args:
        window: Ticks whose times make the expectation (>= 1).
        learn: Ticks that run whatever the time left when the law starts (>= 0).
        fit: A tick starts when expected to take at most this many times the time left (> 0).
        retry_s: Interval between two ticks started although not expected to fit, s (> 0).

    Raises:
        ConfigError: Naming the first bad argument.
    """

    def __init__(self, window: int, learn: int, fit: float, retry_s: float) -> None:
        if window < 1:
            raise ConfigError("window", window, "an integer >= 1")
        if learn < 0:
            raise ConfigError("learn", learn, "an integer >= 0")
        if not fit > 0.0:
            raise ConfigError("fit", fit, "a factor > 0")
        if not retry_s > 0.0:
            raise ConfigError("retry_s", retry_s, "a time > 0 s")
        self._cpu_s: deque[float] = deque(maxlen=window)
        self._learn = learn
        self._fit = fit
        self._ran = 0
        self._retry_ns = int(retry_s * 1e9)
        self._last_start_ns = 0
        self._expected_s = 0.0
        #: Ticks not started.
        self.skipped = 0

    @property
    def expected_s(self) -> float:
        """Time a tick is expected to take, s (0 before the first)."""
        return self._expected_s

    def admits(self, left_s: float | None, now_ns: int) -> bool:
        """Whether a tick with ``left_s`` of its budget left (None: no budget) starts at
        ``now_ns`` (perf_counter ns); counts it in :attr:`skipped` when not."""
        if left_s is None or self._ran < self._learn or self._fit * left_s >= self._expected_s:
            return True  # no budget, still learning, or expected to end near enough
        if now_ns - self._last_start_ns >= self._retry_ns:
            return True  # a probe
        self.skipped += 1
        return False

    def started(self, now_ns: int) -> None:
        """Record that a tick starts at ``now_ns`` (perf_counter ns)."""
        self._last_start_ns = now_ns

    def ran(self, took_s: float, left_s: float | None) -> None:
        """Record a tick that ran, taking ``took_s``, given the time it had (None: no
        budget)."""
        self._ran += 1
        window = self._cpu_s
        if left_s is not None and took_s <= left_s and self._fit * left_s < self._expected_s:
            window.clear()  # a probe that fit: the older ticks no longer tell
        window.append(took_s)
        self._expected_s = statistics.median(window)


__all__ = ["Admission"]
