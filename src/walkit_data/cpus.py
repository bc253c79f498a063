"""How many worker processes a run may start: the CPUs this process may use, times a cap.

Below both `parallel` (the local process pool) and `cluster` (a `local:N` Dask cluster), which
each start workers and must agree on the cap.
"""

from __future__ import annotations

import os

# The most worker processes per usable CPU: enough to cover tasks that wait on the disk, few
# enough that a typo in --jobs does not start thousands.
WORKERS_PER_CPU = 4


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity, else the machine's count)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def worker_limit() -> int:
    """The most worker processes a run starts: `WORKERS_PER_CPU` per usable CPU."""
    return WORKERS_PER_CPU * usable_cpus()
