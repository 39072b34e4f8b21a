"""Stamps of the controller node's path per tick, off unless ``VEER_PATHTRACE=<file.npy>``.

For each tick the node adds one row of :data:`COLUMNS` to a preallocated array (no Python
object is kept per tick) and saves the array to the file when it stops. Times are
``time.monotonic()`` seconds, the clock every process of one machine shares, so the e2e
benchmark (``benchmarks/e2e_latency.py --breakdown``) joins the rows on ``state_stamp`` with
its own send and receive times and splits each latency into its stages.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

ENV_FILE = "VEER_PATHTRACE"
#: Rows kept at most (about 5 minutes at 1 kHz); later ticks are not recorded.
MAX_ROWS = 300_000
#: One row per tick.
COLUMNS = (
    "state_stamp",  # the joint state's own stamp (sender's time.time()), s: the join key
    "arrival",  # the state taken out of its ring
    "start",  # the tick's work starts (decode)
    "ticked",  # decoded and ticked (ControlService.on_joint_state returned)
    "command_out",  # the command encoded and handed to zenoh (put returned)
    "telemetry_out",  # the telemetry built, encoded and put
    "tick_us",  # the controller tick's own total (TickTimings.total_us), us
    "ticked_cpu_us",  # the control thread's CPU time from start to ticked, us
    "skipped",  # older states dropped for this one
)


class PathTrace:
    """Rows of :data:`COLUMNS`, saved to ``path`` by :meth:`save` (a no-op without one)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._rows = np.zeros((MAX_ROWS if path is not None else 0, len(COLUMNS)))
        self._n = 0

    @classmethod
    def from_env(cls) -> PathTrace:
        """The trace of ``VEER_PATHTRACE``, or a disabled one when it is unset."""
        value = os.environ.get(ENV_FILE)
        return cls(Path(value) if value else None)

    @property
    def enabled(self) -> bool:
        return self.path is not None

    def add(self, *values: float) -> None:
        """Record one tick's row (the values of :data:`COLUMNS`, in order)."""
        if self._n < len(self._rows):
            self._rows[self._n] = values
            self._n += 1

    def save(self) -> None:
        """Write the rows recorded so far to the file (``.npy``)."""
        if self.path is not None:
            np.save(self.path, self._rows[: self._n])
