"""glibc malloc settings for a daemon that runs for months on a small board.

Each capture allocates and frees image-sized arrays (0.3-7 MB) on worker threads. With
glibc's defaults every thread that touches them may get its own arena (up to 8 per core),
and the mmap threshold rises to the largest block freed, so later big arrays come from
those arenas and stay resident. Measured over 80 simulated calibrations on the 2-core dev
machine: 216 MB RSS with the defaults, 125 MB with two arenas and a 256 KiB threshold. At
256 KiB the marker and US steps got 4-8 ms slower (page faults on every big array); at 1 MiB
they ran as fast as with the defaults, so 1 MiB it is: 200 back-to-back calibrations then
grew RSS by 3.3 MB after the first (about 9 kB each, of which SQLite's page cache, capped at
2 MB, is roughly a third). `uscal bench soak` records what was applied.
Elsewhere (musl, macOS) nothing is changed.
"""

from __future__ import annotations

import ctypes
import logging

log = logging.getLogger("uscal.memory")

M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter numbers (malloc.h)
M_ARENA_MAX = -8
SETTINGS = {
    # Blocks this big are mmapped and given back when freed; setting it also stops glibc
    # from raising the threshold on its own.
    "M_MMAP_THRESHOLD": (M_MMAP_THRESHOLD, 1024 * 1024),
    "M_ARENA_MAX": (M_ARENA_MAX, 2),  # worker threads share two arenas
}


def tune_malloc() -> dict[str, int]:
    """Apply SETTINGS where the C library is glibc; returns those that took effect."""
    libc = ctypes.CDLL(None)
    if not hasattr(libc, "gnu_get_libc_version"):
        log.debug("not glibc: malloc left as it is")
        return {}
    applied = {}
    for name, (param, value) in SETTINGS.items():
        if libc.mallopt(param, value) == 1:
            applied[name] = value
        else:
            log.warning("mallopt(%s, %d) was refused", name, value)
    return applied
