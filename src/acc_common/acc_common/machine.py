"""What the machine did while a drive ran: the drive's own CPU against the rest (no ROS).

A drive with a process per node is bound by CPU on a small machine: its processes wake
for every message and fill both cores (docs/performance.md), so its wall time is its CPU
divided by the share of the cores it gets.  Other processes on the machine, and a
hypervisor that runs another guest on this one's cores (steal time), lengthen it without
anything in the graph's own statistics saying why.  This module tells them apart from
Linux's accounting: ``/proc/stat`` for the whole machine (busy and stolen ticks) and
``/proc/PID/stat`` for the drive's own processes.  Elsewhere :func:`snapshot` returns
``None`` and nothing is reported.
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import dataclass
from typing import Iterable

#: a drive whose machine gave others this share of the cores it could use is called busy
BUSY_SHARE = 0.25


@dataclass(frozen=True)
class Snapshot:
    """The machine's and the drive's accumulated CPU at one moment (seconds)."""

    at_s: float        # time.monotonic()
    busy_s: float      # every CPU's user, nice, system, irq and softirq time
    steal_s: float     # time the hypervisor ran something else on this guest's CPUs
    own_cpu_s: float   # the drive's processes' user and system time
    cores: int
    processes: int = 1  # the drive's processes running (a process is one core at most)


def machine_ticks(proc_stat: str) -> tuple[int, int]:
    """(busy, steal) ticks of the aggregate ``cpu`` line of ``/proc/stat``'s text."""
    for line in proc_stat.splitlines():
        fields = line.split()
        if fields and fields[0] == 'cpu':
            values = [int(v) for v in fields[1:]] + [0] * 8
            user, nice, system, _idle, _iowait, irq, softirq, steal = values[:8]
            return user + nice + system + irq + softirq, steal
    raise ValueError('no aggregate cpu line in /proc/stat')


def process_ticks(pid_stat: str) -> int:
    """utime + stime ticks of a ``/proc/PID/stat`` text (the name may hold spaces and ')')."""
    fields = pid_stat[pid_stat.rindex(')') + 2:].split()
    return int(fields[11]) + int(fields[12])  # fields 14 and 15 of proc(5)


def snapshot(children: Iterable[int] = ()) -> Snapshot | None:
    """The machine and the drive now: this process, its ``children`` still running, and the
    children it has already waited for (``RUSAGE_CHILDREN``: a node that ended and was reaped
    keeps counting)."""
    try:
        tick = os.sysconf('SC_CLK_TCK')
        with open('/proc/stat', encoding='ascii') as handle:
            busy, steal = machine_ticks(handle.read())
    except (OSError, ValueError, AttributeError):
        return None
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    own_s = time.process_time() + usage.ru_utime + usage.ru_stime
    own, running = 0, 1
    for pid in set(children) - {os.getpid()}:
        try:
            with open(f'/proc/{pid}/stat', encoding='utf-8', errors='replace') as handle:
                own += process_ticks(handle.read())
            running += 1
        except (OSError, ValueError, IndexError):
            continue
    return Snapshot(time.monotonic(), busy / tick, steal / tick, own_s + own / tick,
                    os.cpu_count() or 1, running)


def during(before: Snapshot | None, after: Snapshot | None) -> dict[str, float] | None:
    """What the machine's cores did between two snapshots, in core-seconds and shares of
    their capacity (``cores`` x the wall time): the drive's, other processes', stolen.

    ``busy``: other work crowded the drive, taking more than ``BUSY_SHARE`` of the cores the
    drive could use.  A drive of N processes can use N cores at most (its Python holds one
    core per process): what others ran on the cores beyond those did not slow it (one process
    on two cores beside one busy loop: 9.4-9.8 s against 9.0-10.3 s alone)."""
    if before is None or after is None or after.at_s <= before.at_s:
        return None
    wall = after.at_s - before.at_s
    capacity = wall * after.cores
    own = max(0.0, after.own_cpu_s - before.own_cpu_s)
    others = max(0.0, (after.busy_s - before.busy_s) - own)
    steal = max(0.0, after.steal_s - before.steal_s)
    usable = min(after.cores, max(1, before.processes))
    crowding = max(0.0, others + steal - (after.cores - usable) * wall)
    return {'wall_s': round(wall, 3), 'cores': after.cores,
            'drive_cpu_s': round(own, 2), 'other_cpu_s': round(others, 2),
            'steal_s': round(steal, 2),
            'drive_share': round(own / capacity, 3), 'other_share': round(others / capacity, 3),
            'steal_share': round(steal / capacity, 3),
            'busy': crowding > BUSY_SHARE * usable * wall}


def summary_line(m: dict[str, float]) -> str:
    """One line of acc-run's summary."""
    text = (f'{m["cores"]} cores x {m["wall_s"]:.1f} s: the drive {m["drive_cpu_s"]:.1f} core-s '
            f'({m["drive_share"]:.0%}), other processes {m["other_cpu_s"]:.1f} '
            f'({m["other_share"]:.0%}), stolen by the host {m["steal_s"]:.1f} '
            f'({m["steal_share"]:.0%})')
    if m['busy']:
        text += ('; a busy machine: other work crowded the drive, its wall time says little '
                 'of the stack\'s speed')
    return text
