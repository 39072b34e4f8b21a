"""A memory probe for a long-running node, off unless ``VEER_MEMTRACE=<file>`` is set.

Every ``VEER_MEMTRACE_PERIOD`` seconds (default 30) the probe appends one JSON line to the
file: VmRSS and ``/proc/self/smaps_rollup`` (anonymous vs file-backed), glibc's
``mallinfo2`` (bytes in use and free inside malloc's arenas, mmapped chunks), the count of
Python objects by type (the 15 types that grew most since the first line), and, when
``VEER_TRACEMALLOC=1`` (it slows the node down), the 15 source lines whose Python allocations
grew most. Python growth shows in tracemalloc and the type counts; native growth (zenoh's
Rust allocations, numba, BLAS) only in ``mallinfo2``; malloc fragmentation as free bytes in
the arenas that RSS keeps.

Call :meth:`MemProbe.maybe_dump` from the node's loop; it costs one clock read when not due.
:meth:`MemProbe.time_us` collects durations (the controller node times its receive → tick →
publish path with it) whose percentiles go into the next line.
"""

from __future__ import annotations

import collections
import ctypes
import gc
import json
import os
import time
from pathlib import Path
from typing import Any

ENV_FILE = "VEER_MEMTRACE"
ENV_PERIOD = "VEER_MEMTRACE_PERIOD"
ENV_TRACEMALLOC = "VEER_TRACEMALLOC"
TOP = 15


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in (
            "arena",
            "ordblks",
            "smblks",
            "hblks",
            "hblkhd",
            "usmblks",
            "fsmblks",
            "uordblks",
            "fordblks",
            "keepcost",
        )
    ]


def mallinfo2() -> dict[str, int]:
    """glibc's malloc statistics of the main and the thread arenas, bytes (empty off glibc)."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        fn = libc.mallinfo2
    except (OSError, AttributeError):
        return {}
    fn.restype = _MallInfo2
    info = fn()
    return {name: int(getattr(info, name)) for name, _ in _MallInfo2._fields_}


def smaps_rollup() -> dict[str, int]:
    """``/proc/self/smaps_rollup`` as {field: kB}."""
    out: dict[str, int] = {}
    try:
        text = Path("/proc/self/smaps_rollup").read_text()
    except OSError:
        return out
    for line in text.splitlines()[1:]:
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            out[parts[0].rstrip(":")] = int(parts[1])
    return out


def _type_counts() -> collections.Counter[str]:
    return collections.Counter(type(o).__name__ for o in gc.get_objects())


class MemProbe:
    """Appends memory figures to ``VEER_MEMTRACE`` every period (a no-op when unset)."""

    def __init__(self) -> None:
        path = os.environ.get(ENV_FILE)
        self.path = Path(path) if path else None
        self.period_s = float(os.environ.get(ENV_PERIOD, "30"))
        self._next = time.monotonic()
        self._t0 = time.monotonic()
        self._types0: collections.Counter[str] | None = None
        self._snap0: Any = None
        self.extra: dict[str, Any] = {}
        self._times: dict[str, list[float]] = {}
        if self.path is not None and os.environ.get(ENV_TRACEMALLOC) == "1":
            import tracemalloc

            tracemalloc.start(8)

    @property
    def enabled(self) -> bool:
        return self.path is not None

    def time_us(self, name: str, value_us: float) -> None:
        """Add one duration to the ``name`` series (percentiles in the next line), us."""
        series = self._times.setdefault(name, [])
        if len(series) < 200_000:
            series.append(value_us)

    def maybe_dump(self) -> None:
        """Write one line if the period elapsed."""
        if self.path is None:
            return
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.period_s
        self.dump(now)

    def dump(self, now: float) -> None:
        """Write one line now."""
        if self.path is None:
            return
        import tracemalloc

        rec: dict[str, Any] = {"t_s": round(now - self._t0, 1)}
        roll = smaps_rollup()
        rec["smaps_kB"] = {k: roll.get(k, 0) for k in ("Rss", "Anonymous", "Private_Dirty")}
        rec["mallinfo2"] = mallinfo2()
        types = _type_counts()
        if self._types0 is None:
            self._types0 = types
        grown = {k: types[k] - self._types0.get(k, 0) for k in types}
        rec["objects"] = sum(types.values())
        rec["types_grown"] = dict(
            sorted(((k, v) for k, v in grown.items() if v), key=lambda kv: -kv[1])[:TOP]
        )
        rec["gc_count"] = gc.get_count()
        rec["gc_frozen"] = gc.get_freeze_count()
        if tracemalloc.is_tracing():
            snap = tracemalloc.take_snapshot().filter_traces(
                (tracemalloc.Filter(False, tracemalloc.__file__),)
            )
            rec["traced_mb"] = tracemalloc.get_traced_memory()[0] / 1e6
            if self._snap0 is None:
                self._snap0 = snap
            stats = snap.compare_to(self._snap0, "traceback")[:TOP]
            rec["tracemalloc_grown"] = [
                {
                    "kB": round(s.size_diff / 1e3, 1),
                    "count": s.count_diff,
                    "where": [f"{f.filename}:{f.lineno}" for f in s.traceback][:4],
                }
                for s in stats
            ]
        rec.update(self.extra)
        if self._times:
            import numpy as np

            rec["times_us"] = {
                name: {
                    "n": len(v),
                    "p50": round(float(np.percentile(v, 50)), 1),
                    "p99": round(float(np.percentile(v, 99)), 1),
                    "max": round(float(np.max(v)), 1),
                }
                for name, v in self._times.items()
                if v
            }
            self._times = {}
        with self.path.open("a") as f:
            f.write(json.dumps(rec) + "\n")
