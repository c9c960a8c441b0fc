"""Worker threads that compute with the numba thread count of the thread that made them.

``numba.set_num_threads`` sets a thread-local mask: a thread started later begins with numba's
default (every core). The B-mode simulator sets its count (``SimulatorConfig.threads``) on the
thread that builds it, but runs on the ultrasound source's worker, which so ignored the setting.
torch's count is process-wide (a new thread sees ``torch.set_num_threads``'s value), so it needs
nothing here.
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor


def _SetNumbaThreads(count: int | None) -> None:
    if count is None:
        return
    import numba

    if numba.get_num_threads() != count:
        numba.set_num_threads(count)


def SingleWorkerExecutor(name: str) -> ThreadPoolExecutor:
    """One worker thread named ``name_0`` whose numba thread count is that of the thread calling
    this, as it is now (numba not imported yet: left alone, never imported just to size it)."""
    numba = sys.modules.get("numba")
    count = int(numba.get_num_threads()) if numba is not None else None
    return ThreadPoolExecutor(1, thread_name_prefix=name, initializer=_SetNumbaThreads,
                              initargs=(count,))
