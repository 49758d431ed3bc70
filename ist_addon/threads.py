"""BLAS thread control for phases made of many small solves (k x k, 200 x 200).

OpenBLAS threads help large products but cost more than they save on small matrices,
badly so on a loaded machine. threadpoolctl is optional: without it nothing changes.
"""

import contextlib


def single_thread():
    """Context manager limiting BLAS to one thread (a no-op without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")
