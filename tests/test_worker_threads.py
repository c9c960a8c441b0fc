"""Worker threads take their creator's numba thread count (numba's is thread-local: a new
thread would start with every core); torch's is process-wide and stays as set."""

import threading

import numba
import torch

from drake_us.worker_threads import SingleWorkerExecutor


def _Counts():
    return torch.get_num_threads(), numba.get_num_threads()


def test_a_worker_computes_with_its_creators_thread_counts():
    before = _Counts()
    try:
        torch.set_num_threads(1)
        numba.set_num_threads(1)
        # A plain thread shows what the worker would otherwise get.
        plain = []
        t = threading.Thread(target=lambda: plain.append(_Counts()))
        t.start()
        t.join()
        executor = SingleWorkerExecutor("test_worker")
        try:
            assert executor.submit(_Counts).result() == (1, 1)
        finally:
            executor.shutdown()
        assert _Counts() == (1, 1)
        if numba.config.NUMBA_NUM_THREADS > 1:
            # numba's count is thread-local: without the initializer the worker had every core.
            assert plain[0][1] == numba.config.NUMBA_NUM_THREADS
    finally:
        torch.set_num_threads(before[0])
        numba.set_num_threads(before[1])
