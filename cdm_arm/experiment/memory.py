"""What a run's recording may take: the memory available (:func:`available_memory`), the
fraction a recording may use (:data:`MEMORY_FRACTION`), and whether the engines can decimate
the recording (:func:`engine_records_every`).
"""

from __future__ import annotations

import os

from ..simulation.closed_loop import simulate

#: Fraction of the available memory a run's recording may take.
MEMORY_FRACTION = 0.8


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo [bytes] (physical memory elsewhere; None if unknown)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def _bytes(x: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if x < 1024 or unit == "PiB":
            return f"{x:.3g} {unit}"
        x /= 1024
    raise AssertionError


def engine_records_every() -> bool:
    """Whether the engines accept ``record_every`` (recording decimation)."""
    import inspect

    from ..engine import simulate_fast

    return all("record_every" in inspect.signature(f).parameters
               for f in (simulate, simulate_fast))
