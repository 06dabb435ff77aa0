"""CPU time of ``facecast bench fanout``'s processes and of the machine, read around a window.

The server's CPU comes from Linux's per-process CPU clock (ns, every thread) when this kernel
has one, else psutil's 10 ms ticks (:class:`CpuClock`). A :class:`Snapshot` is read at each end
of a step's window; :func:`server_figures` and :func:`machine_figures` turn two of them into the
step's CPU figures, including what processes other than the benchmark's used of the machine.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


def process_cpu_clock(pid: int) -> int:
    """Linux's CPU-time clock id of process ``pid`` (what ``clock_getcpuclockid(3)`` returns).

    The kernel encodes it as the complemented pid shifted left by 3, or'ed with the clock type;
    type 2 (``CPUCLOCK_SCHED``) is the scheduler's runtime of every thread of the process,
    exited threads included, in ns, updated to the instant it is read.
    """
    return ((~pid) << 3) | 2


@dataclass
class CpuClock:
    """CPU seconds one process (all its threads) has used, at the best resolution available.

    ``source`` says which clock: ``"process-cpu-clock"`` (the kernel's per-process CPU clock,
    :func:`process_cpu_clock`, ns) or ``"psutil"`` (user+system from ``/proc/<pid>/stat``,
    counted in clock ticks, 10 ms); ``resolution_s`` its resolution in seconds.
    """

    pid: int
    source: str = "psutil"
    resolution_s: float = 0.01
    _clock: int | None = None

    def __post_init__(self) -> None:
        import psutil

        self._proc = psutil.Process(self.pid)
        if self.pid > 0 and _process_clock_works():
            clock = process_cpu_clock(self.pid)
            try:
                time.clock_gettime(clock)
                self.resolution_s = max(time.clock_getres(clock), 1e-9)
            except OSError:  # gone, or a kernel without per-process clocks: psutil
                return
            self._clock, self.source = clock, "process-cpu-clock"

    def seconds(self) -> float:
        """CPU seconds used so far (a process that has exited keeps its last reading)."""
        if self._clock is not None:
            try:
                return time.clock_gettime(self._clock)
            except OSError:
                self._clock, self.source, self.resolution_s = None, "psutil", 0.01
        t = self._proc.cpu_times()
        return float(t.user + t.system)

    def user_system(self) -> tuple[float, float]:
        """psutil's (user, system) seconds (ticks): only their share is used."""
        t = self._proc.cpu_times()
        return float(t.user), float(t.system)

    def describe(self) -> dict[str, Any]:
        return {"source": self.source, "resolution_s": self.resolution_s}


def _process_clock_works() -> bool:
    """Whether this kernel's per-process CPU clock reads this very process right: its reading
    must bracket ``time.process_time()`` (the same clock, read through its own id)."""
    clock = process_cpu_clock(os.getpid())
    try:
        before = time.clock_gettime(clock)
        mine = time.process_time()
        after = time.clock_gettime(clock)
    except (OSError, OverflowError, ValueError):
        return False
    return before <= mine <= after


@dataclass(frozen=True, slots=True)
class Snapshot:
    """What the driver reads at each end of the window (seconds; ``wall`` is Unix time).

    Attributes:
        wall: ``time.time()`` of the reading.
        server: the server's CPU seconds (:class:`CpuClock`).
        server_user, server_system: the same from psutil (ticks), for the kernel's share.
        busy: the machine's user+nice+system+irq+softirq seconds, all cores.
        steal: the machine's steal seconds (the hypervisor running other guests).
        driver: this process's CPU seconds.
        bench: CPU seconds of ``Step.bench_pids`` together.
    """

    wall: float
    server: float
    server_user: float
    server_system: float
    busy: float
    steal: float
    driver: float
    bench: float


def machine_busy() -> tuple[float, float]:
    """(busy, steal) CPU seconds of the machine since boot, all cores."""
    import psutil

    m = psutil.cpu_times()
    # As bench upload: not sum() minus idle. Guest time is already inside user on Linux, and
    # steal (the hypervisor running someone else) is no work of this machine's processes.
    busy = sum(getattr(m, k, 0.0) for k in ("user", "nice", "system", "irq", "softirq"))
    return float(busy), float(getattr(m, "steal", 0.0))


def cpu_of(procs: Sequence[Any]) -> float:
    """User + system CPU seconds of the psutil processes ``procs`` together."""
    total = 0.0
    for proc in procs:
        with contextlib.suppress(Exception):  # gone: it used nothing more
            t = proc.cpu_times()
            total += t.user + t.system
    return total


def snapshot(clock: CpuClock, driver: Any, bench: Sequence[Any]) -> Snapshot:
    """The readings at one end of a window: the server (``clock``), this driver and ``bench``
    (psutil processes) and the machine."""
    wall = time.time()
    server = clock.seconds()
    user, system = clock.user_system()
    busy, steal = machine_busy()
    d = driver.cpu_times()
    return Snapshot(
        wall, server, user, system, busy, steal, float(d.user + d.system), cpu_of(bench)
    )


def server_figures(
    a: Snapshot, b: Snapshot, frames: int, window: tuple[float, float], clock: CpuClock
) -> dict[str, Any]:
    """The server's CPU over the window [t0, t1) from the readings ``a`` and ``b`` around it.

    The readings fall a little after the window's edges (the driver's loop wakes late), so the
    CPU per frame is the server's CPU *rate* between them times the window's length, over the
    frames counted in the window. ``cpu_s`` is what was read between ``a`` and ``b``.
    """
    t0, t1 = window
    wall = max(b.wall - a.wall, 1e-9)
    cpu_s = b.server - a.server
    in_window = cpu_s / wall * (t1 - t0)
    user_system = (b.server_user - a.server_user) + (b.server_system - a.server_system)
    return {
        "cpu_s": round(cpu_s, 6),
        "wall_s": round(wall, 4),
        "cores": round(cpu_s / wall, 3),
        "cpu_us_per_frame": round(1e6 * in_window / frames, 2) if frames else None,
        # kernel time is mostly the socket syscalls, which no user-space change removes
        "system_share": (
            round((b.server_system - a.server_system) / user_system, 3) if user_system > 0 else None
        ),
        "cpu_clock": clock.source,
        "cpu_resolution_s": clock.resolution_s,
        "sampled_after_edges_ms": [round(1e3 * (a.wall - t0), 1), round(1e3 * (b.wall - t1), 1)],
    }


def machine_figures(a: Snapshot, b: Snapshot, clients_cores: float) -> dict[str, Any]:
    """Cores the machine was busy between ``a`` and ``b``, and how many of them were not this
    benchmark's: busy minus the server, the load workers (``clients_cores``, their own CPU
    measurement), this driver and the other benchmark processes; steal reported apart."""
    wall = max(b.wall - a.wall, 1e-9)
    busy = (b.busy - a.busy) / wall
    mine = ((b.server - a.server) + (b.driver - a.driver) + (b.bench - a.bench)) / wall
    mine += clients_cores
    return {
        "busy_cores": round(busy, 2),
        "bench_cores": round(mine, 2),
        "other_processes_cores": round(max(0.0, busy - mine), 2),
        "steal_cores": round(max(0.0, (b.steal - a.steal) / wall), 2),
        "load_average_1m": round(os.getloadavg()[0], 2),
    }
