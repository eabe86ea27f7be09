"""How many CPU cores are idle now, measured over a second (``python -m sb3_dsr.zoo.cores`` prints it).

``make train`` gives torch one thread per idle core. The 1-minute load average lags: right after an install it
still counts the install's load and made an idle 2-core machine train on one thread. Two samples of
``/proc/stat`` a second apart say how busy the cores are now.
"""

from __future__ import annotations

import argparse
import os
import time

__all__ = ["busy_cores", "idle_cores", "read_cpu_times"]


def read_cpu_times(path: str = "/proc/stat") -> tuple[int, int] | None:
    """``(busy, total)`` jiffies summed over all cores since boot (the ``cpu`` line of ``/proc/stat``), or None
    where there is no such file (not Linux)."""
    try:
        with open(path) as file:
            fields = file.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    values = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    idle = values[3] + values[4]  # idle and iowait: time no process ran
    return sum(values) - idle, sum(values)


def busy_cores(before: tuple[int, int], after: tuple[int, int], n_cores: int) -> float:
    """Cores' worth of work done between two :func:`read_cpu_times` samples (0 = all idle, ``n_cores`` = all busy)."""
    busy, total = after[0] - before[0], after[1] - before[1]
    return 0.0 if total <= 0 else n_cores * busy / total


def idle_cores(interval: float = 1.0, path: str = "/proc/stat") -> int:
    """Cores not busy over the next ``interval`` seconds, at least 1 (all cores where this cannot be measured)."""
    n_cores = os.cpu_count() or 1
    before = read_cpu_times(path)
    if before is None:
        return n_cores
    time.sleep(interval)
    after = read_cpu_times(path)
    if after is None:
        return n_cores
    return max(1, min(n_cores, n_cores - round(busy_cores(before, after, n_cores))))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--interval", type=float, default=1.0, help="seconds to measure over (default 1)")
    print(idle_cores(parser.parse_args(argv).interval))


if __name__ == "__main__":
    main()
