"""decompose on Dask (issue 16, item 2): the same tree from a LocalCluster of 2 worker
processes as in process (bit-identical; Tree 3 within 1e-6, see its test for why), a
killed worker survived, bad --scheduler values refused.

One LocalCluster(n_workers=2, threads_per_worker=1, processes=True) serves the module
(closed at the end, its processes checked gone). The capture is small (24 x 24, 40
images); decompose runs in blocks of 64 texels (block_texels) so that its pass over the
images is ~9 Dask tasks, not one.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from ist_addon.blocks import DaskRunner, InProcess, ProcessesRunner, row_blocks  # noqa: E402
from ist_addon.capture import load_capture  # noqa: E402
from ist_addon.decompose import Options, decompose  # noqa: E402
from ist_addon.istfile import save_tree  # noqa: E402
from ist_addon.matrix import subsample  # noqa: E402
from ist_addon.synth import make_capture  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
from tree_hash import tree_hash  # noqa: E402

BLOCK = 64                 # texels a block: 24 x 24 -> 9 blocks
FAST = dict(terms=2, levels="tabular", pbr=False, n_rows=20)      # a short run


@pytest.fixture(scope="module")
def cluster():
    import psutil
    from distributed import Client, LocalCluster

    from ist_addon.cluster import kept_environ
    with kept_environ():              # later tests' subprocesses keep multithreaded BLAS
        lc = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(lc)
        try:
            yield client
        finally:
            procs = [psutil.Process(p) for p in client.run(os.getpid).values()]   # restarted too
            client.close()
            lc.close()
            gone, alive = psutil.wait_procs(procs, timeout=20)
            assert not alive, f"worker processes left running: {alive}"


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return load_capture(make_capture(tmp_path_factory.mktemp("dask") / "cap", preset="demo",
                                     n_images=40, size=(24, 24), seed=0))


def _tree(capture, out, progress=None, **opts):
    save_tree(decompose(capture, Options(**FAST, **opts), progress=progress, block_texels=BLOCK),
              out)
    return tree_hash(out)


@pytest.fixture(scope="module")
def in_process(capture, tmp_path_factory):
    return _tree(capture, tmp_path_factory.mktemp("ip") / "t.ist")


def test_the_tree_from_a_cluster_is_bit_identical(capture, cluster, in_process, tmp_path):
    """Bit-identical, not merely close: every block's values come from the same elementwise
    arithmetic in image order whatever runs it, and the parts are placed by texel (no sum
    across blocks), so neither the scheduler nor the block size changes a byte."""
    assert len(row_blocks(capture.mask, BLOCK)) >= 8
    address = cluster.scheduler.address
    assert _tree(capture, tmp_path / "dask.ist", scheduler=address) == in_process


def _numbers(doc):
    if isinstance(doc, dict):
        return [x for k in sorted(doc) for x in _numbers(doc[k])]
    if isinstance(doc, list):
        return [x for v in doc for x in _numbers(v)]
    return [doc]


def _close(a, b, rel=1e-6):
    """Two tree folders: the same files; EXR maps and tree.json numbers within `rel`
    (relative to each array's largest value), everything else equal."""
    import json
    from ist_addon.imageio import read_pixels
    from tree_hash import file_bytes, tree_hashes
    files = tree_hashes(a)
    assert list(files) == list(tree_hashes(b))
    for rel_path in files:
        x, y = Path(a) / rel_path, Path(b) / rel_path
        if rel_path.endswith(".exr"):
            u, v = read_pixels(x).rgb, read_pixels(y).rgb
            assert np.allclose(u, v, rtol=0, atol=rel * max(float(np.abs(u).max()), 1e-30)), rel_path
        elif rel_path.endswith(".json"):
            u, v = _numbers(json.loads(file_bytes(x, rel_path))), _numbers(json.loads(file_bytes(y, rel_path)))
            assert len(u) == len(v), rel_path
            for p, q in zip(u, v):
                if isinstance(p, float) and isinstance(q, float):
                    assert abs(p - q) <= rel * max(abs(p), abs(q), 1e-12), (rel_path, p, q)
                else:
                    assert p == q, (rel_path, p, q)
        else:
            assert x.read_bytes() == y.read_bytes(), rel_path


def test_a_tree3_from_a_cluster_is_the_same_tree(cluster, tmp_path):
    """--normals on: the Ward fit's and the frame refinement's blocks (alternate.py), the
    matrix in grid mode in the texel frames (splats per block, push-pull of the full rows)
    and the per-row grid-cell errors (scores.grid_level_errors) as tasks.

    Bit-identical to an in-process run when this process, too, runs one BLAS thread;
    within 1e-6 relative of one with the machine's BLAS threads (here ~1e-12 in the
    normals' error trace, 1e-8 in a tangent): the Ward fit, the refinement and the
    tabular H-steps (in this process either way) multiply matrices, and OpenBLAS sums in
    another order with another thread count, while Dask's nanny starts every worker with
    OMP/OPENBLAS/MKL_NUM_THREADS=1 (workers on other CPUs would differ the same way)."""
    from threadpoolctl import threadpool_limits
    cap = load_capture(make_capture(tmp_path / "cap", preset="demo", n_images=32, size=12,
                                    normals=True, seed=0))
    kw = dict(normals="on", normal_iterations=1)
    with threadpool_limits(limits=1):
        there = _tree(cap, tmp_path / "dask.ist", scheduler=cluster.scheduler.address, **kw)
        assert _tree(cap, tmp_path / "one_thread.ist", **kw) == there
        assert _tree(cap, tmp_path / "pool.ist", scheduler="processes", workers=2, **kw) == there
    _tree(cap, tmp_path / "here.ist", **kw)
    _close(tmp_path / "here.ist", tmp_path / "dask.ist")


def test_the_matrix_does_not_depend_on_the_block_size_or_the_runner(capture, cluster):
    one = subsample(capture, n_rows=20)                               # one block, in process
    for runner in (InProcess(), DaskRunner(cluster, "test")):
        many = subsample(capture, n_rows=20, runner=runner, texels_per_block=BLOCK)
        for a, b in zip(one, many):
            assert np.array_equal(a.V, b.V) and np.array_equal(a.C, b.C)
            assert np.array_equal(a.texels, b.texels)


def _square_or_die(x, marker):
    """x * x; on its first attempt for x == 3 the task kills its own worker process."""
    if x == 3 and not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))
        os._exit(1)
    return x * x


def test_a_block_whose_worker_dies_runs_again(cluster, tmp_path):
    marker = str(tmp_path / "killed")
    got = DaskRunner(cluster, "test").map(_square_or_die, list(range(8)), marker)
    assert got == [x * x for x in range(8)] == InProcess().map(_square_or_die, list(range(8)), marker)
    assert Path(marker).read_text().isdigit()            # a worker did die mid-run


def test_a_worker_killed_during_decompose_leaves_the_tree_unchanged(capture, cluster, in_process,
                                                                    tmp_path):
    """SIGKILL to a worker once the first block of the matrix is done (preferably one that is
    processing a block): Dask reruns its blocks on the other worker (and the restarted one)."""
    killed = []

    def progress(stage, fraction, message="", objective=None):
        if not killed and str(message).startswith("block 1/"):
            busy = [w for w, keys in cluster.processing().items() if keys]
            pids = cluster.run(os.getpid)
            victim = pids[busy[0] if busy else sorted(pids)[0]]
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    address = cluster.scheduler.address
    assert _tree(capture, tmp_path / "dask.ist", progress, scheduler=address) == in_process
    assert killed
    deadline, pids = time.monotonic() + 30, {}           # the nanny restarts the worker
    while time.monotonic() < deadline:
        try:
            pids = cluster.run(os.getpid)
        except Exception:                                # a worker still going away
            pids = {}
        if len(pids) == 2 and killed[0] not in pids.values():
            break
        time.sleep(0.2)
    assert len(pids) == 2 and killed[0] not in pids.values()


def _cli(*args, pre=""):
    code = pre + "import sys; from ist_addon.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("value, why", [
    ("bogus", "scheduler must be none, local, processes or tcp://HOST:PORT; got 'bogus'"),
    ("tcp://localhost", "scheduler must be"),
    ("tcp://127.0.0.1:1", "--scheduler tcp://127.0.0.1:1: no Dask scheduler answers there"),
])
def test_a_bad_scheduler_is_one_error_line_before_any_work(capture, tmp_path, value, why):
    out = tmp_path / "t.ist"
    p = _cli("decompose", str(capture.path), "-o", str(out), "--progress", "none",
             "--scheduler", value)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and why in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()


def test_without_dask_the_scheduler_is_refused_in_one_line(capture, tmp_path):
    """dask missing (an import that fails, as on a machine without it)."""
    p = _cli("decompose", str(capture.path), "-o", str(tmp_path / "t.ist"), "--scheduler", "local",
             pre="import sys; sys.modules['distributed'] = None; ")
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and "needs dask and distributed" in p.stderr


def _bad_image(x):
    from ist_addon.errors import CaptureError
    raise CaptureError(f"/data/img{x}.exr", "image file not found", f"entry {x}")


def test_a_bad_input_in_a_task_is_the_same_one_line_error(cluster):
    from ist_addon.errors import ISTError
    with pytest.raises(ISTError) as here:
        InProcess().map(_bad_image, [2])
    for runner in (DaskRunner(cluster, "test"), ProcessesRunner(2)):
        with pytest.raises(ISTError) as there:
            runner.map(_bad_image, [2])
        assert str(there.value) == str(here.value) and "img2.exr" in str(here.value)


def _square(x, k):
    return x * x + k


def test_the_process_pool_maps_in_item_order_with_progress():
    done = []
    got = ProcessesRunner(2).map(_square, list(range(6)), 1, progress=lambda d, t: done.append((d, t)))
    assert got == [x * x + 1 for x in range(6)]
    assert done == [(d, 6) for d in range(1, 7)]


def _die(x):
    os._exit(3)


def test_a_dead_pool_worker_is_one_clear_error():
    """--scheduler processes has no retries: a worker that dies ends the run with one
    message, not a BrokenProcessPool traceback."""
    from ist_addon.errors import ISTError
    with pytest.raises(ISTError, match="a worker process of --scheduler processes died"):
        ProcessesRunner(2).map(_die, [1, 2])
