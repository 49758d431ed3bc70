"""Access to V and C in chunks of rows, so one chunk is in memory at a time (Section 4.4.2).

A source is an array (n, m) (memory maps included), a callable chunk(i0, i1) -> array
of rows i0..i1 (needs n_rows), or an iterable of row chunks (read once, in order).
"""

import numpy as np

from ..errors import ISTError

CHUNK_ROWS = 1024


def as_array2d(V, name="V"):
    if not hasattr(V, "shape") or len(V.shape) != 2:
        raise ISTError(f"{name} must be a 2-D array (rows x columns); got shape {getattr(V, 'shape', None)}")
    return V


def array_chunks(V, C=None, chunk_rows=CHUNK_ROWS):
    """Yield (i0, i1, Vc, C2c) with Vc float64 and C2c = C^2 float64 (or None)."""
    n, m = V.shape
    buf = np.empty((min(chunk_rows, n), m)) if V.dtype != np.float64 else None
    for i0 in range(0, n, chunk_rows):
        i1 = min(n, i0 + chunk_rows)
        if buf is None:
            Vc = np.asarray(V[i0:i1])
        else:
            Vc = buf[:i1 - i0]
            np.copyto(Vc, V[i0:i1])
        C2c = None
        if C is not None:
            C2c = np.asarray(C[i0:i1], dtype=np.float64) ** 2
        yield i0, i1, Vc, C2c


def stream(source, n_rows=None, chunk_rows=CHUNK_ROWS, name="V"):
    """Yield row chunks (float64) from an array, a callable chunk(i0, i1) or an iterable."""
    if hasattr(source, "shape"):
        as_array2d(source, name)
        for i0 in range(0, source.shape[0], chunk_rows):
            yield np.asarray(source[i0:i0 + chunk_rows], dtype=np.float64)
    elif callable(source):
        if n_rows is None:
            raise ISTError(f"{name} is a function chunk(i0, i1): pass n_rows too")
        for i0 in range(0, n_rows, chunk_rows):
            i1 = min(n_rows, i0 + chunk_rows)
            c = np.asarray(source(i0, i1), dtype=np.float64)
            if c.ndim != 2 or c.shape[0] != i1 - i0:
                raise ISTError(f"{name}({i0}, {i1}) returned shape {c.shape}; expected {i1 - i0} rows")
            yield c
    else:
        try:
            it = iter(source)
        except TypeError:
            raise ISTError(f"{name} must be an array, a function chunk(i0, i1) or an iterable of row chunks") from None
        for c in it:
            c = np.asarray(c, dtype=np.float64)
            if c.ndim == 1:
                c = c[None, :]
            if c.ndim != 2:
                raise ISTError(f"a chunk of {name} has shape {c.shape}; expected (rows, columns)")
            yield c
