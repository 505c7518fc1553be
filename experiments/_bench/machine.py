"""Machine probing for the benchmark report: CPU, cores, numba threading, current load."""

from __future__ import annotations

import os
import time

from .._provenance import cpu_model


def _proc_times() -> tuple[dict[int, tuple[str, int]], list[int]]:
    """CPU ticks (user + system) of every process by pid with its name, and the ``cpu`` line
    of ``/proc/stat``."""
    procs: dict[int, tuple[str, int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                text = fh.read()
        except OSError:
            continue
        close = text.rindex(")")
        fields = text[close + 2:].split()  # fields 3.. of proc(5): utime, stime are 14, 15
        procs[int(d)] = (text[text.index("(") + 1 : close], int(fields[11]) + int(fields[12]))
    with open("/proc/stat") as fh:
        cpu = [int(v) for v in fh.readline().split()[1:]]
    return procs, cpu


def machine_state(interval: float = 1.0, k: int = 3) -> str:
    """The machine's load now: load averages, the CPU busy over ``interval`` seconds (in
    cores) and the ``k`` busiest other processes (name, % of one core), from ``/proc``."""
    try:
        load = "load average " + " / ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        load = "load average unknown"
    try:
        p0, c0 = _proc_times()
        time.sleep(interval)
        p1, c1 = _proc_times()
    except (OSError, ValueError, IndexError):
        return load
    total = sum(c1) - sum(c0)
    idle = (c1[3] + c1[4]) - (c0[3] + c0[4])  # idle + iowait
    cores = os.cpu_count() or 1
    busy = cores * (total - idle) / total if total > 0 else float("nan")
    tick = os.sysconf("SC_CLK_TCK")
    use = sorted(((p1[pid][1] - p0[pid][1]) / tick / interval, p1[pid][0])
                 for pid in p1 if pid in p0 and pid != os.getpid())[::-1][:k]
    top = ", ".join(f"{name} {100 * u:.0f}%" for u, name in use if u >= 0.05) or "none >= 5%"
    return f"{load}; CPU busy {busy:.2f} of {cores} cores over {interval:g} s; busiest: {top}"


def machine_info() -> dict[str, str]:
    """CPU, cores, numba's threading set-up, for the report header."""
    import numba

    cpu = cpu_model()
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 0
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel function has run yet
        layer = "not initialised"
    return {
        "CPU": cpu,
        "cores": f"{os.cpu_count()} logical, {usable} usable by this process",
        "numba threads": f"{numba.get_num_threads()}, threading layer {layer}, "
                         f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}",
    }
