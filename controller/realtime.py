"""Process settings for a control loop: heap reuse and real-time scheduling.

Heap (:func:`keep_heap`). A point cloud of 10,000 points gives (K, M) distance arrays of
~1.2 MB per tick. glibc's ``malloc`` serves such a block with a fresh ``mmap`` and returns it
with ``munmap`` when it is freed, so every tick pays a page fault per 4 KiB page it writes:
measured here, two fresh (15, 10000) float64 arrays filled once cost ~830 µs, the same arrays
reused ~65 µs. :func:`keep_heap` raises glibc's mmap threshold to its maximum and turns heap
trimming off, so freed blocks stay mapped and the next tick reuses them (~90 µs for the same
two fresh arrays). The process's resident size then stays at its high-water mark instead of
breathing with each tick, which is what a real-time loop wants anyway (docs/architecture.md
§9).

Scheduling (:func:`enter_realtime`). On a machine that other processes share, a joint state
that arrives while the controller's threads wait behind them for a core is answered late:
on the 2-core test machine, with the benchmark's other processes and a compile job beside
it, that wait was most of the end-to-end p99 (docs/architecture.md §9). ``enter_realtime``
puts the calling thread under ``SCHED_FIFO`` at a modest priority (it then runs as soon as
it is runnable, ahead of every normal process, and keeps the core until it blocks), so every
thread it starts afterwards inherits it: the controller node calls it before it opens its
zenoh session, so zenoh's network threads that receive the state and send the command run
under it too. Threads that compute off the control path (the planner, the query worker)
go back to normal scheduling with :func:`normal_thread`. It also locks the process's pages
in memory as they are touched (``mlockall`` with ``MCL_ONFAULT``: nothing is populated
ahead, so the resident size does not grow), so no page of the loop's code or data is
reclaimed and faulted back in mid-tick. Without the permission (``CAP_SYS_NICE`` or an
``RLIMIT_RTPRIO`` at least the priority; ``CAP_IPC_LOCK`` or an unlimited
``RLIMIT_MEMLOCK`` for the lock) nothing is changed and :class:`RealtimeStatus` says why.

The kernel's real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % of each
second by default) still bounds what ``SCHED_FIFO`` threads may take, so a runaway loop
cannot lock the machine up.

Idle states (``cpu_latency_us``, opt-in). A CPU that idles between two ticks halts, and the
next state finds it slow to wake and cold: on the 2-core test VM the service's tick after
1 ms of sleep took twice its back-to-back time, CPU time included, and each thread hop of
the round trip paid a wake-up. Holding a PM QoS request on ``/dev/cpu_dma_latency`` (as
``cyclictest`` does) keeps every CPU out of idle states slower than that to leave, with 0
polling instead of halting, for as long as the process keeps the file open (it is released
when the process exits). It costs power on a real machine and host CPU in a VM, so nothing
asks for it by default. Needs write access to the device (root).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import resource
import struct
import sys
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "DEFAULT_PRIORITY",
    "RealtimeStatus",
    "enter_realtime",
    "keep_heap",
    "normal_thread",
]

# glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# glibc caps the mmap threshold at 32 MiB on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX).
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024
# Trim the heap top only when this much is free at its end.
_TRIM_THRESHOLD = 512 * 1024 * 1024
# mlockall flags (sys/mman.h, Linux).
_MCL_CURRENT = 1
_MCL_FUTURE = 2
_MCL_ONFAULT = 4
# Capability bit of CAP_IPC_LOCK (linux/capability.h).
_CAP_IPC_LOCK = 14

#: SCHED_FIFO priority of the controller node by default: above the kernel's own low
#: real-time helpers (priority 1), well below its interrupt threads (50) and watchdogs (99).
DEFAULT_PRIORITY = 10

_applied: bool | None = None
#: The PM QoS request's open file, kept for the life of the process (closing it releases it).
_latency_fd: int | None = None
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
#: The CPUs the process could use before :func:`enter_realtime` bound it (None: not bound).
_cpus_before: set[int] | None = None


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name, use_errno=True) if name else None


def keep_heap() -> bool:
    """Keep large freed blocks in the heap for reuse (glibc only; idempotent).

    Returns:
        True when glibc accepted both settings; False elsewhere (another libc, another
        platform), where nothing is changed.
    """
    global _applied
    if _applied is None:
        _applied = False
        if sys.platform.startswith("linux"):
            libc = _libc()
            mallopt = getattr(libc, "mallopt", None)
            if mallopt is not None:
                mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
                mallopt.restype = ctypes.c_int
                ok_mmap = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) == 1
                ok_trim = mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) == 1
                _applied = ok_mmap and ok_trim
    return _applied


@dataclass(frozen=True)
class RealtimeStatus:
    """What :func:`enter_realtime` changed.

    Attributes:
        priority: The real-time priority now in force for the calling thread (set here, or
            inherited when ``priority=0`` left it as it was), 0 under normal scheduling.
        memory_locked: Whether the process's pages are locked as they are touched.
        cpus: The CPUs the calling thread is now bound to, or None when left as it was.
        reasons: Why a part that was asked for was not applied (empty when all was).
        cpu_latency_us: The CPU wake-up latency this process holds a request for, us, or
            None when it holds none.
    """

    priority: int
    memory_locked: bool
    cpus: tuple[int, ...] | None
    reasons: tuple[str, ...]
    cpu_latency_us: int | None = None

    @property
    def fifo(self) -> bool:
        """Whether the calling thread runs under a real-time policy."""
        return self.priority > 0

    def describe(self) -> str:
        """One log line: what is in force, then why anything asked for is not."""
        parts = [f"real-time priority {self.priority}" if self.fifo else "normal scheduling"]
        parts.append("memory locked" if self.memory_locked else "memory not locked")
        if self.cpus is not None:
            parts.append("CPUs " + ",".join(str(c) for c in self.cpus))
        if self.cpu_latency_us is not None:
            parts.append(f"CPU wake-up latency <= {self.cpu_latency_us} us")
        text = ", ".join(parts)
        if self.reasons:
            text += " (" + "; ".join(self.reasons) + ")"
        return text


def _max_fifo_priority() -> int:
    return os.sched_get_priority_max(os.SCHED_FIFO)


def _set_fifo(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for the calling thread; None, or why not."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        limit = "unlimited" if soft == resource.RLIM_INFINITY else str(soft)
        return (
            f"SCHED_FIFO priority {priority} refused: needs CAP_SYS_NICE or "
            f"RLIMIT_RTPRIO >= {priority} (RLIMIT_RTPRIO is {limit})"
        )
    except OSError as e:
        return f"SCHED_FIFO priority {priority} refused: {e.strerror}"
    return None


def _has_capability(bit: int) -> bool:
    """Whether the process's effective capability set holds ``bit`` (/proc/self/status)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except (OSError, ValueError, IndexError):
        pass
    return False


def _lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT); None, or why not."""
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft != resource.RLIM_INFINITY and not _has_capability(_CAP_IPC_LOCK):
        # With MCL_FUTURE a later allocation past the limit would fail: do not lock.
        return (
            f"memory not locked: RLIMIT_MEMLOCK is {soft} bytes and no CAP_IPC_LOCK "
            "(a later allocation past the limit would fail)"
        )
    libc = _libc()
    mlockall = getattr(libc, "mlockall", None)
    if mlockall is None:
        return "memory not locked: no mlockall in this libc"
    mlockall.argtypes = (ctypes.c_int,)
    mlockall.restype = ctypes.c_int
    if mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) == 0:
        return None
    code = ctypes.get_errno()
    return f"memory not locked: mlockall failed ({errno.errorcode.get(code, code)})"


def _hold_cpu_latency(us: int) -> str | None:
    """Hold a PM QoS request for ``us`` on /dev/cpu_dma_latency; None, or why not."""
    global _latency_fd
    try:
        fd = os.open(CPU_LATENCY_DEVICE, os.O_WRONLY)
    except OSError as e:
        return f"CPU wake-up latency not requested: {CPU_LATENCY_DEVICE}: {e.strerror}"
    try:
        os.write(fd, struct.pack("i", us))
    except OSError as e:
        os.close(fd)
        return f"CPU wake-up latency not requested: {CPU_LATENCY_DEVICE}: {e.strerror}"
    if _latency_fd is not None:
        os.close(_latency_fd)  # the newer request replaces the older one
    _latency_fd = fd
    return None


def enter_realtime(
    priority: int = DEFAULT_PRIORITY,
    *,
    lock_memory: bool = True,
    cpus: Sequence[int] | None = None,
    cpu_latency_us: int | None = None,
) -> RealtimeStatus:
    """Real-time settings for the calling thread and the threads it starts from now on.

    Args:
        priority: ``SCHED_FIFO`` priority, 1 to the system's maximum (99 on Linux); 0
            leaves the scheduling as it is.
        lock_memory: Lock the process's pages in memory as they are touched (only where a
            later allocation cannot fail for it: ``RLIMIT_MEMLOCK`` unlimited, or
            ``CAP_IPC_LOCK``).
        cpus: Bind the calling thread (and the threads it starts) to these CPUs; None: keep
            the current set.
        cpu_latency_us: Hold a request that keeps every CPU out of idle states slower than
            this to wake from, us (0: poll when idle), until the process exits; None: none.

    Returns:
        What was applied and, for each part asked for but not applied, why (permission,
        platform). Nothing raises for a refused permission.

    Raises:
        ValueError: ``priority`` out of range, ``cpus`` empty or naming a CPU this
            process may not use, or ``cpu_latency_us`` negative.
    """
    reasons: list[str] = []
    linux = sys.platform.startswith("linux") and hasattr(os, "sched_setscheduler")
    top = _max_fifo_priority() if linux else 99
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= top:
        raise ValueError(f"priority={priority!r}: expected 0 (off) or 1..{top}")
    if priority and not linux:
        reasons.append(f"no SCHED_FIFO on {sys.platform}")
    if cpu_latency_us is not None and (
        isinstance(cpu_latency_us, bool)
        or not isinstance(cpu_latency_us, int)
        or not 0 <= cpu_latency_us <= 2_000_000_000
    ):
        raise ValueError(f"cpu_latency_us={cpu_latency_us!r}: expected None or an integer >= 0")
    bound: tuple[int, ...] | None = None
    if cpus is not None:
        allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
        wanted = tuple(sorted({int(c) for c in cpus}))
        if not wanted or not set(wanted) <= allowed:
            raise ValueError(
                f"cpus={list(cpus)!r}: expected a non-empty subset of "
                f"{sorted(allowed) or 'the CPUs of a Linux process'}"
            )
        global _cpus_before
        if _cpus_before is None:
            _cpus_before = set(allowed)
        os.sched_setaffinity(0, wanted)
        bound = wanted
    if linux and priority > 0:
        why = _set_fifo(priority)
        if why is not None:
            reasons.append(why)
    locked = False
    if lock_memory and linux:
        why = _lock_memory()
        locked = why is None
        if why is not None:
            reasons.append(why)
    latency = None
    if cpu_latency_us is not None:
        why = _hold_cpu_latency(cpu_latency_us) if linux else "no PM QoS on " + sys.platform
        if why is None:
            latency = cpu_latency_us
        else:
            reasons.append(why)
    return RealtimeStatus(_fifo_priority() if linux else 0, locked, bound, tuple(reasons), latency)


def _fifo_priority() -> int:
    """The calling thread's SCHED_FIFO / SCHED_RR priority, 0 under another policy."""
    if os.sched_getscheduler(0) not in (os.SCHED_FIFO, os.SCHED_RR):
        return 0
    return os.sched_getparam(0).sched_priority


def normal_thread() -> bool:
    """Put the calling thread (a helper started by a real-time thread: the planner, a query
    worker) back under normal scheduling, on every CPU the process could use before
    :func:`enter_realtime` bound it, so that its work never holds up the control thread's
    core. Lowering the policy is always permitted; a no-op under normal scheduling.

    Returns:
        Whether the thread's policy or CPUs were changed.
    """
    changed = False
    if _cpus_before is not None and os.sched_getaffinity(0) != _cpus_before:
        os.sched_setaffinity(0, _cpus_before)
        changed = True
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) in (
        os.SCHED_FIFO,
        os.SCHED_RR,
    ):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        changed = True
    return changed
