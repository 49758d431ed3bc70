"""Thread control: BLAS threads for phases made of many small solves (k x k, 200 x 200),
and texel chunks on a thread per CPU.

OpenBLAS threads help large products but cost more than they save on small matrices,
badly so on a loaded machine. threadpoolctl is optional: without it nothing changes.
"""

import contextlib
import os
from concurrent.futures import ThreadPoolExecutor


def map_chunks(fn, N, chunk, progress=None, workers=None):
    """fn(slice) over [0, N) in chunks of `chunk`, on `workers` threads (default one per
    CPU, at most 8; numpy releases the GIL in the heavy loops); progress(done, N) in order.
    fn writes its own results, so the outcome does not depend on `workers`."""
    slices = [slice(s, min(s + chunk, N)) for s in range(0, N, chunk)]
    workers = min(os.cpu_count() or 1, 8) if workers is None else max(1, int(workers))
    pool = ThreadPoolExecutor(max_workers=workers) if workers > 1 and len(slices) > 1 else None
    try:
        done = 0
        for sl, _ in zip(slices, pool.map(fn, slices) if pool else map(fn, slices)):
            done += sl.stop - sl.start
            if progress is not None:
                progress(done, N)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def single_thread():
    """Context manager limiting BLAS to one thread (a no-op without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")
