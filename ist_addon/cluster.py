"""Which Dask scheduler a run uses (--scheduler, issue 16), and its client.

    none              this process (the default; the Blender extension runs so)
    local             a dask.distributed LocalCluster started for the run: --workers
                      processes of one thread each, closed at the end
    processes         a pool of --workers local processes, no Dask (blocks.ProcessesRunner)
    tcp://HOST:PORT   a running `dask scheduler`, whose workers see the capture's files

dask and distributed are command-line extras (requirements.txt), imported only here and
only when a scheduler is asked for. Every problem (a bad value, dask missing, a scheduler
that does not answer or has no worker) is one ISTError before any work.
"""

import importlib
import os
import re
from contextlib import contextmanager
from typing import Any, Iterator, Optional

from .errors import ISTError

KINDS = ("none", "local", "processes")
CONNECT_TIMEOUT = 5.0     # seconds to reach a tcp:// scheduler and find a worker there
# A shared argument goes to the scheduler once as one small graph (blocks.DaskRunner): the
# bases' tables of a task that scores errors are ~10 MB, Dask's default warning size.
LARGE_GRAPH = "256MiB"
_TCP = re.compile(r"^tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def parse_scheduler(value: Optional[str]) -> str:
    """'none', 'local', 'processes' or 'tcp' for a valid --scheduler value; ISTError else."""
    v = "none" if value is None or not str(value).strip() else str(value).strip()
    if v in KINDS:
        return v
    m = _TCP.match(v)
    if m and 0 < int(m.group(2)) < 65536:
        return "tcp"
    raise ISTError(f"scheduler must be none, local, processes or tcp://HOST:PORT; got {value!r}")


def need_dask(scheduler: str) -> None:
    """ISTError unless dask and distributed can be imported."""
    try:
        for module in ("dask", "distributed"):
            importlib.import_module(module)
    except ImportError as exc:
        raise ISTError(f"--scheduler {scheduler} needs dask and distributed ({exc.name} is not "
                       "installed: pip install -r requirements.txt); without them use "
                       "--scheduler none") from None


@contextmanager
def dask_client(scheduler: str, workers: int) -> Iterator[Any]:
    """A distributed.Client on a LocalCluster ('local') or connected to a tcp:// scheduler,
    with at least one worker; closed (and the LocalCluster shut down) on exit."""
    need_dask(scheduler)
    import dask
    with dask.config.set({"distributed.admin.large-graph-warning-threshold": LARGE_GRAPH}):
        with _client(scheduler, workers) as client:
            yield client


@contextmanager
def kept_environ() -> Iterator[None]:
    """os.environ as it was, after the block. A LocalCluster's nannies leave
    OMP/OPENBLAS/MKL_NUM_THREADS=1 (and more) in this process's environment, so every
    process started later would run single-threaded BLAS, whose round-off differs."""
    saved = dict(os.environ)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


@contextmanager
def _client(scheduler: str, workers: int) -> Iterator[Any]:
    with kept_environ():
        with _connected(scheduler, workers) as client:
            yield client


@contextmanager
def _connected(scheduler: str, workers: int) -> Iterator[Any]:
    from distributed import Client, LocalCluster
    if parse_scheduler(scheduler) == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        cluster = None
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise ISTError(f"--scheduler {scheduler}: no Dask scheduler answers there "
                           f"({type(exc).__name__}); start one with `dask scheduler`") from None
    try:
        if cluster is None:
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
            except TimeoutError:
                raise ISTError(f"--scheduler {scheduler}: the scheduler has no worker; start "
                               f"some with `dask worker {scheduler}`") from None
            check_versions(client, scheduler)
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _version() -> str:
    from . import __version__
    return __version__


def check_versions(client: Any, scheduler: str) -> None:
    """ISTError unless the scheduler and every worker import this package at this version
    (the scheduler unpickles the tasks' arguments; another version could give another tree)."""
    mine = _version()
    try:
        seen = {"the scheduler": client.run_on_scheduler(_version)}
        seen.update(client.run(_version))
    except Exception as exc:            # an unpicklable task: the package is not there
        first = (str(exc).strip().splitlines() or [""])[0]
        raise ISTError(f"--scheduler {scheduler}: the Dask scheduler or a worker cannot import "
                       f"ist_addon ({type(exc).__name__}: {first}); start them in a Python "
                       "environment that has this package") from None
    other = {w: v for w, v in seen.items() if v != mine}
    if other:
        w, v = next(iter(other.items()))
        raise ISTError(f"--scheduler {scheduler}: {w} runs ist_addon {v}, this is {mine}; "
                       "start the cluster with the same version")
