"""Texel blocks, and the runner that maps per-block work over them (issue 16).

The per-texel stages (reading image rows, the Ward fits, the frame refinement, the
per-texel scores) are pure functions of one block of capture rows. A block is a
range of image rows [r0, r1), so that each task reads only those scanlines of each
image. The blocks depend on the mask and the block size alone, never on the
scheduler: the in-process run and a Dask run do the same arithmetic on the same
blocks, and give the same tree.

    blocks = row_blocks(capture.mask, texels_per_block)
    with runner_for(opts.scheduler, opts.workers) as run:
        parts = run.map(fn, blocks, shared1, shared2)   # [fn(b, shared1, shared2) for b in blocks]
        for i, part in run.imap(fn, blocks, shared1):   # in completion order: place, drop
            ...

Runners: InProcess (the default), DaskRunner (a dask.distributed Client: --scheduler local
or tcp://HOST:PORT; shared arguments sent once, retries), ProcessesRunner (a pool of local
processes: --scheduler processes). fn must be a module-level function and
deterministic (seeded inside): a retried block must give the same result.
"""

from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Optional, Sequence

import numpy as np

from .errors import ISTError

# 65,536 texels: 128 rows of a 512-wide capture, 8 chunks of 16 scanlines of a zip EXR. A
# block's rows then cost about their share of decoding the whole image (32-row blocks
# cost 1.5-2x: OpenImageIO's per-call and per-open overheads), while a worker holds ~50 MB
# of matrix columns per block (matrix.py) and one block of image rows.
DEFAULT_TEXELS_PER_BLOCK = 65536
RETRIES = 3             # a Dask task that fails is run again this many times
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class RowBlock:
    """Rows [r0, r1) of the capture's (H, W) texel grid, and how many masked texels
    they hold."""

    r0: int
    r1: int
    n_texels: int

    def flat_range(self, width: int) -> tuple[int, int]:
        """The block's flat texel indices [r0 * W, r1 * W)."""
        return self.r0 * width, self.r1 * width


def row_blocks(mask: np.ndarray, texels_per_block: int = DEFAULT_TEXELS_PER_BLOCK) -> list[RowBlock]:
    """Split the rows of `mask` (H, W) into consecutive ranges of about
    `texels_per_block` masked texels each (at least one row a block; rows with no
    masked texel join their neighbours; no empty block)."""
    counts = np.count_nonzero(np.asarray(mask, bool), axis=1)
    blocks: list[RowBlock] = []
    r0, n = 0, 0
    for r, c in enumerate(counts.tolist()):
        n += c
        if n >= texels_per_block:
            blocks.append(RowBlock(r0, r + 1, n))
            r0, n = r + 1, 0
    if n > 0:
        blocks.append(RowBlock(r0, len(counts), n))
    elif blocks:                           # trailing unmasked rows join the last block
        last = blocks[-1]
        blocks[-1] = RowBlock(last.r0, len(counts), last.n_texels)
    return blocks


class InProcess:
    """The default runner: every block in this process, in order."""

    name = "in-process"
    n_workers = 1

    def imap(self, fn: Callable, items: Sequence, *shared: Any,
             progress: Optional[Progress] = None) -> Iterator[tuple[int, Any]]:
        """(i, fn(items[i], *shared)) for each item, progress(done, total) after each."""
        for i, item in enumerate(items):
            yield i, fn(item, *shared)
            if progress is not None:
                progress(i + 1, len(items))

    def map(self, fn: Callable, items: Sequence, *shared: Any,
            progress: Optional[Progress] = None) -> list:
        """[fn(item, *shared) for item in items], progress(done, total) after each."""
        return _in_order(self.imap(fn, items, *shared, progress=progress), len(items))

    def worker_peaks(self) -> list:
        """Peak RSS (MiB) of each worker process: none here."""
        return []


def _in_order(pairs: Iterator[tuple[int, Any]], n: int) -> list:
    out: list = [None] * n
    for i, r in pairs:
        out[i] = r
    return out


class _Failed:
    """An ISTError raised in a task, carried back as its text (an ISTError subclass with
    its own constructor arguments does not always unpickle)."""

    def __init__(self, message: str):
        self.message = message


def _call(fn: Callable, item: Any, *shared: Any) -> Any:
    """fn(item, *shared) on a worker; a bad input comes back as _Failed (not retried)."""
    try:
        return fn(item, *shared)
    except ISTError as exc:
        return _Failed(str(exc))


def _peak_rss_mib() -> float:
    """This process's peak RSS: VmHWM, which starts afresh at exec (ru_maxrss, the fallback,
    carries over the RSS of the process that forked it)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        pass
    import resource
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def _same(a: Any) -> Any:
    return a


def _result(r: Any) -> Any:
    if isinstance(r, _Failed):
        raise ISTError(r.message)
    return r


class DaskRunner:
    """Blocks as tasks of a dask.distributed Client: the shared arguments sent once, each
    block submitted with `retries` (a block whose worker dies, or that fails, runs again
    elsewhere), results taken as they complete."""

    def __init__(self, client: Any, name: str, retries: int = RETRIES):
        self.client, self.name, self.retries = client, name, retries

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info()["workers"])

    def imap(self, fn: Callable, items: Sequence, *shared: Any,
             progress: Optional[Progress] = None) -> Iterator[tuple[int, Any]]:
        """(i, fn(items[i], *shared)) in completion order, progress(done, total) after each."""
        from distributed import as_completed
        items = list(items)
        if not items:
            return
        client = self.client
        # Each shared argument once, as the result of a task: a worker fetches it once and
        # keeps it for all its blocks, and unlike client.scatter data it is recomputed when
        # the worker holding it dies (scattered data is lost with its worker).
        big = [client.submit(_same, a, pure=False) for a in shared]
        futures = [client.submit(_call, fn, item, *big, retries=self.retries, pure=False)
                   for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            done = 0
            for fut, res in as_completed(futures, with_results=True):
                if isinstance(res, BaseException):        # a cancelled task
                    raise res
                i = index[fut.key]
                futures[i] = None                  # the worker may drop the result now
                yield i, _result(res)
                done += 1
                if progress is not None:
                    progress(done, len(items))
        finally:
            client.cancel([f for f in futures if f is not None] + big)

    def map(self, fn: Callable, items: Sequence, *shared: Any,
            progress: Optional[Progress] = None) -> list:
        """[fn(item, *shared) for item in items] in item order."""
        return _in_order(self.imap(fn, items, *shared, progress=progress), len(items))

    def worker_peaks(self) -> list:
        """Peak RSS (MiB) of each worker process over its life (a LocalCluster's: this run)."""
        return sorted(self.client.run(_peak_rss_mib).values())


class ProcessesRunner:
    """Blocks on a pool of `n_workers` local processes (concurrent.futures, spawned; no
    Dask needed): the way to use every CPU of one machine (4 Ward-fit blocks of the
    paper-size capture: 25.5 s on 2 processes, 48.9 s in process; 34.5 s on 2 threads,
    which are not safe here besides: imageio silences fd 2 around each read; Dask's
    multiprocessing scheduler ran them one at a time, 50.2 s).  Each map starts its own
    pool, whose workers receive fn and the shared arguments once (the initializer) and
    run one BLAS thread; a killed worker fails the run (no retry: the Dask runners')."""

    name = "processes"

    def __init__(self, n_workers: int):
        self.n_workers = max(1, int(n_workers))
        self._peaks: dict = {}

    def imap(self, fn: Callable, items: Sequence, *shared: Any,
             progress: Optional[Progress] = None) -> Iterator[tuple[int, Any]]:
        """(i, fn(items[i], *shared)) in completion order, progress(done, total) after each."""
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool
        items = list(items)
        if not items:
            return
        pool = ProcessPoolExecutor(min(self.n_workers, len(items)),
                                   mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_pool_start, initargs=(fn, shared))
        futures = [pool.submit(_pool_call, item) for item in items]
        index = {f: i for i, f in enumerate(futures)}
        try:
            for done, fut in enumerate(as_completed(futures), 1):
                try:
                    res, pid, peak = fut.result()
                except BrokenProcessPool:
                    raise ISTError("a worker process of --scheduler processes died (out of "
                                   "memory?); fewer --workers, or --scheduler none") from None
                self._peaks[pid] = max(peak, self._peaks.get(pid, 0.0))
                yield index[fut], _result(res)
                if progress is not None:
                    progress(done, len(items))
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def map(self, fn: Callable, items: Sequence, *shared: Any,
            progress: Optional[Progress] = None) -> list:
        """[fn(item, *shared) for item in items] in item order."""
        return _in_order(self.imap(fn, items, *shared, progress=progress), len(items))

    def worker_peaks(self) -> list:
        """Peak RSS (MiB) of each pool process this runner started."""
        return sorted(self._peaks.values())


_POOL: dict = {}


def _pool_start(fn: Callable, shared: tuple) -> None:
    """A pool worker's initializer: its fn and shared arguments, one BLAS thread, and
    Ctrl-C left to the main process (its cancel stops the pool between blocks)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _POOL["fn"], _POOL["shared"] = fn, shared
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(limits=1)
    except ImportError:
        pass


def _pool_call(item: Any) -> tuple:
    """(_call's result, pid, peak RSS MiB) of one item on a pool worker."""
    import os
    return _call(_POOL["fn"], item, *_POOL["shared"]), os.getpid(), _peak_rss_mib()


@contextmanager
def runner_for(scheduler: Optional[str] = None, workers: int = 2) -> Iterator[Any]:
    """A runner for `scheduler` (options.DecomposeOptions.scheduler): None or 'none' runs
    in this process; 'processes' on a pool of local processes; 'local' and
    'tcp://HOST:PORT' on Dask (cluster.py).
    A bad value, dask missing or an unreachable scheduler: ISTError, before any work."""
    from .cluster import dask_client, parse_scheduler
    kind = parse_scheduler(scheduler)
    if kind == "none":
        yield InProcess()
    elif kind == "processes":
        yield ProcessesRunner(int(workers))
    else:
        with dask_client(str(scheduler), int(workers)) as client:
            yield DaskRunner(client, str(scheduler))
