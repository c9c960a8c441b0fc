"""Worker threads that compute with the thread counts of the thread that made them.

torch's and numba's thread counts are per thread: ``torch.set_num_threads`` sets the calling
thread's OpenMP team size and ``numba.set_num_threads`` a thread-local mask, and a thread started
later begins with the library defaults (every core). The scan sets one thread each on its main
thread (``drake_us.scan.run``); without this, the segmenter's worker ran the OF-UNet on an OpenMP
team of two whose second thread spun at its barrier (a sixth of a core, on a 2-core machine that
the plant needs), and a result computed on the worker could differ in its last bits from the
same job computed on the main thread.
"""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor


def CallerThreadCounts() -> dict:
    """The calling thread's torch and numba thread counts, for the libraries already imported
    (a worker never imports one just to size it)."""
    counts = {}
    torch = sys.modules.get("torch")
    if torch is not None:
        counts["torch"] = int(torch.get_num_threads())
    numba = sys.modules.get("numba")
    if numba is not None:
        counts["numba"] = int(numba.get_num_threads())
    return counts


def ApplyThreadCounts(counts: dict) -> None:
    """Sets this thread's torch and numba thread counts (see ``CallerThreadCounts``)."""
    if "torch" in counts:
        import torch

        if torch.get_num_threads() != counts["torch"]:
            torch.set_num_threads(counts["torch"])
    if "numba" in counts:
        import numba

        if numba.get_num_threads() != counts["numba"]:
            numba.set_num_threads(counts["numba"])


def SingleWorkerExecutor(name: str) -> ThreadPoolExecutor:
    """One worker thread named ``name_0`` whose torch and numba thread counts are those of the
    thread calling this, as they are now."""
    return ThreadPoolExecutor(1, thread_name_prefix=name, initializer=ApplyThreadCounts,
                              initargs=(CallerThreadCounts(),))
