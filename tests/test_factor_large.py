"""Large data (Section 4.4.2): streaming projection with H fixed, and subsample-then-project."""

import tracemalloc

import numpy as np
import pytest

from ist_addon.errors import ISTError
from ist_addon.factor import acls, fit_subsampled, project, w_update


def low_rank(seed, n, m=40, k=3):
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 1, m)
    H0 = np.array([0.05 + np.exp(-((x - c) / 0.1) ** 2) for c in np.linspace(0.2, 0.8, k)])
    return rng, H0


class ChunkSource:
    """V generated chunk by chunk (never whole in memory): chunk(i0, i1) -> rows i0..i1."""

    def __init__(self, seed, n, H0, noise=0.01):
        self.seed, self.n, self.H0, self.noise = seed, n, H0, noise
        self.max_rows = 0

    def block(self, b):
        """Rows 64 b .. 64 b + 63, the same whatever the chunking."""
        rng = np.random.default_rng([self.seed, b])
        V = rng.dirichlet(np.full(self.H0.shape[0], 0.3), 64) @ self.H0
        return V + self.noise * rng.standard_normal(V.shape)

    def __call__(self, i0, i1):
        self.max_rows = max(self.max_rows, i1 - i0)
        b0, b1 = i0 // 64, (i1 - 1) // 64 + 1
        rows = np.concatenate([self.block(b) for b in range(b0, b1)])
        return rows[i0 - 64 * b0:i1 - 64 * b0].astype(np.float32)


def test_project_matches_in_memory_update_for_every_source_kind():
    rng, H0 = low_rank(0, 0)
    src = ChunkSource(1, 3000, H0)
    V = src(0, 3000)
    H = H0 * rng.uniform(0.9, 1.1, H0.shape)
    ref = w_update(V, H, lam=2.0, mu=3.0, var_V=0.05)
    src.max_rows = 0
    by_call = project(H, src, lam=2.0, mu=3.0, var_V=0.05, n_rows=3000, chunk_rows=700)
    assert src.max_rows <= 700
    by_gen = project(H, (V[i:i + 500] for i in range(0, 3000, 500)), lam=2.0, mu=3.0, var_V=0.05)
    by_arr = project(H, V, lam=2.0, mu=3.0, var_V=0.05)
    for r in (by_call, by_gen, by_arr):
        assert np.allclose(r.W, ref, atol=1e-6)
    R = V.astype(np.float64) - ref @ H
    assert by_arr.rms == pytest.approx(np.sqrt(np.mean(R ** 2)), rel=1e-6)


def test_project_with_confidence_chunks():
    rng, H0 = low_rank(2, 0)
    V = ChunkSource(3, 1000, H0)(0, 1000)
    C = (rng.random(V.shape) > 0.3).astype(np.float32)
    ref = w_update(V, H0, C=C)
    got = project(H0, iter(np.array_split(V, 7)), C=iter(np.array_split(C, 7)))
    assert np.allclose(got.W, ref, atol=1e-6)
    with pytest.raises(ISTError, match="C chunk"):
        project(H0, iter(np.array_split(V, 7)), C=iter(np.array_split(C, 3)))


def test_streaming_keeps_one_chunk_in_memory():
    """Project 200,000 rows generated on the fly: the peak stays far below the size of V."""
    _, H0 = low_rank(4, 0, m=50)
    n = 200_000
    src = ChunkSource(5, n, H0)
    v_bytes = n * 50 * 4
    tracemalloc.start()
    res = project(H0, src, n_rows=n, chunk_rows=4096)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert res.W.shape == (n, 3)
    assert peak < 0.25 * v_bytes, (peak, v_bytes)
    assert res.rms < 0.02


def test_fit_subsampled_close_to_full_fit(tmp_path):
    _, H0 = low_rank(6, 0)
    src = ChunkSource(7, 8000, H0)
    full = acls(src(0, 8000), 3, seed=0)
    src.max_rows = 0
    out = np.lib.format.open_memmap(tmp_path / "W.npy", mode="w+", dtype=np.float32, shape=(8000, 3))
    sub = fit_subsampled(src, 3, n_sub=500, n_rows=8000, seed=0, chunk_rows=2048, out=out)
    assert src.max_rows <= 2048
    assert sub.W is out and sub.params["fit"].W.shape == (500, 3)
    assert sub.rms <= 1.05 * full.rms
    s2 = fit_subsampled(src(0, 8000), 3, n_sub=500, lam=1.0, mu=5.0, seed=0)
    assert s2.method == "sacls+project" and s2.params["var_V"] == s2.params["fit"].params["var_V"]


def test_project_errors():
    _, H0 = low_rank(8, 0)
    with pytest.raises(ISTError, match="var_V"):
        project(H0, np.ones((5, 40)), lam=1.0)
    with pytest.raises(ISTError, match="n_rows"):
        project(H0, lambda i0, i1: np.ones((i1 - i0, 40)))
    with pytest.raises(ISTError, match="columns"):
        project(H0, np.ones((5, 39)))
    with pytest.raises(ISTError, match="n_sub"):
        fit_subsampled(np.ones((5, 40)), 2, n_sub=10)
