"""Baselines behind the same interface (Section 4.1): PCA, NMF, k-means with re-projection."""

import numpy as np
import pytest

from ist_addon.errors import ISTError
from ist_addon.factor import Factorization, kmeans, kmeans_reproject, nmf, pca, sacls


def data(seed=0, n=400, m=30, k=3):
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 1, m)
    H0 = np.array([0.05 + np.exp(-((x - c) / 0.08) ** 2) for c in np.linspace(0.2, 0.8, k)])
    W0 = rng.dirichlet(np.full(k, 0.3), n)
    V = W0 @ H0 + 0.01 * rng.standard_normal((n, m))
    return V.astype(np.float32), rng


def test_pca_is_the_best_rank_k_approximation():
    V, _ = data()
    fit = pca(V, 3)
    s = np.linalg.svd(V.astype(np.float64), compute_uv=False)
    best = np.sqrt(np.sum(s[3:] ** 2) / V.size)
    assert fit.rms == pytest.approx(best, rel=1e-6)
    R = V - fit.W.astype(np.float64) @ fit.H
    assert np.sqrt(np.mean(R ** 2)) == pytest.approx(best, rel=1e-4)


def test_nmf_monotone_and_as_good_as_sklearn():
    from sklearn.decomposition import NMF
    V, _ = data(1)
    fit = nmf(V, 3, tol=1e-7, max_iter=2000)
    obj = np.asarray(fit.objective)
    assert np.all(np.diff(obj) <= 1e-12 * np.sum(V.astype(np.float64) ** 2) + 1e-10 * obj[:-1])
    assert (fit.W >= 0).all() and (fit.H >= 0).all()
    sk = NMF(3, solver="cd", init="nndsvda", tol=1e-6, max_iter=5000).fit(V)
    Wsk = sk.transform(V)
    rms_sk = np.sqrt(np.mean((V - Wsk @ sk.components_) ** 2))
    assert fit.rms <= 1.02 * rms_sk
    assert fit.rms >= pca(V, 3).rms * (1 - 1e-6)         # cannot beat the unconstrained optimum


def test_kmeans_reproject_beats_hard_assignment():
    V, rng = data(2)
    fit = kmeans_reproject(V, 3, seed=0)
    assert isinstance(fit, Factorization) and (fit.W >= 0).all()
    M, labels = kmeans(V, 3, np.random.default_rng(0))
    hard = np.sqrt(np.mean((V - M[labels]) ** 2))
    assert fit.rms <= hard * (1 + 1e-9)


def test_kmeans_deterministic_and_ignores_missing():
    V, rng = data(3)
    a = kmeans(V, 5, np.random.default_rng(4))
    b = kmeans(V, 5, np.random.default_rng(4))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    Wt = (rng.random(V.shape) > 0.3).astype(float)
    V2 = V.astype(np.float64).copy()
    V2[Wt == 0] = 1e4                                  # garbage where the weight is 0
    c1 = kmeans(V, 5, np.random.default_rng(4), weights=Wt)
    c2 = kmeans(V2, 5, np.random.default_rng(4), weights=Wt)
    assert np.allclose(c1[0], c2[0]) and np.array_equal(c1[1], c2[1])
    with pytest.raises(ISTError):
        kmeans(V, 0, np.random.default_rng(0))


def test_sacls_comparable_to_baselines():
    """Fig. 8 in small: SACLS accuracy comparable to PCA and NMF on the same data."""
    V, _ = data(5)
    s = sacls(V, 3, lam=1.0, mu=10.0, seed=0)
    assert s.rms <= 1.2 * nmf(V, 3).rms
    assert s.rms >= pca(V, 3).rms * (1 - 1e-6)
