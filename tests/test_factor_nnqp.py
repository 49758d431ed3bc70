"""The batched k-dim subproblem solvers against scipy references (Section 4.2, Eq. 2-5; 4.4.1)."""

import numpy as np
import pytest
from scipy.optimize import nnls

from ist_addon.factor.nnqp import SharedEnumerator, kkt_violation, nnqp
from ist_addon.factor.steps import WStep, gram_add, penalty
from ist_addon.factor.wupdate import w_update


def rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


@pytest.mark.parametrize("k", [1, 2, 4, 6, 8])
def test_shared_gram_matches_nnls_and_kkt(k):
    rng = np.random.default_rng(k)
    H = rng.standard_normal((k, 20))
    V = rng.standard_normal((60, 20)) * 2
    G, B = H @ H.T, V @ H.T
    X, f, _ = nnqp(G, B)
    ref = np.array([nnls(H.T, v)[0] for v in V])
    assert rel(X, ref) < 1e-6
    assert kkt_violation(G, B, X) < 1e-9
    assert (X >= 0).all()
    assert np.allclose(f, 0.5 * np.einsum("ni,ij,nj->n", X, G, X) - (B * X).sum(1), atol=1e-9 * np.abs(f).max())


@pytest.mark.parametrize("k", [2, 3, 5, 7])
def test_per_row_gram_matches_weighted_nnls(k):
    """Confidence rows: b_j = c_j v_j, M_jk = c_j H_kj (Section 4.4.1); zeros are missing."""
    rng = np.random.default_rng(10 + k)
    m = 25
    H = rng.random((k, m))
    V = rng.random((40, m))
    C = rng.random((40, m)) * (rng.random((40, m)) > 0.3)
    C2 = C ** 2
    Gr = np.einsum("nc,ic,jc->nij", C2, H, H)
    B = (C2 * V) @ H.T
    X, _, _ = nnqp(Gr, B)
    ref = np.array([nnls((c[:, None] * H.T), c * v)[0] for c, v in zip(C, V)])
    assert rel(X, ref) < 1e-6
    assert kkt_violation(Gr, B, X) < 1e-8


def sacls_reference(H, v, lam, mu, c=None):
    """Eq. 5 literally: append sqrt(mu) [1..1] and sqrt(lam) e_i (i != j) rows; best j."""
    k, m = H.shape
    c = np.ones(m) if c is None else c
    best = None
    for j in range(k):
        rows = [c[:, None] * H.T, np.sqrt(mu) * np.ones((1, k))]
        rhs = [c * v, [np.sqrt(mu)]]
        for i in range(k):
            if i != j:
                e = np.zeros((1, k))
                e[0, i] = np.sqrt(lam)
                rows.append(e)
                rhs.append([0.0])
        M, b = np.vstack(rows), np.concatenate(rhs)
        w, r = nnls(M, b)
        if best is None or r < best[1]:
            best = (w, r)
    return best[0]


@pytest.mark.parametrize("k,weighted", [(2, False), (4, False), (4, True), (7, False)])
def test_sacls_w_step_matches_eq5_reference(k, weighted):
    rng = np.random.default_rng(20 + k)
    m = 30
    H = rng.random((k, m)) ** 3
    W0 = rng.dirichlet(np.full(k, 0.4), 50)
    V = W0 @ H + 0.02 * rng.standard_normal((50, m))
    C = rng.random((50, m)) * (rng.random((50, m)) > 0.2) if weighted else None
    lam, mu = 0.7, 2.0
    ws = WStep(H, lam, mu, weighted)
    W, G0, B0 = ws.solve(V, None if C is None else C ** 2)
    ref = np.array([sacls_reference(H, v, lam, mu, None if C is None else c)
                    for v, c in zip(V, C if C is not None else [None] * 50)])
    assert rel(W, ref) < 1e-6
    # The objective per row (Eq. 4) is optimal: no other j or w does better than the reference.
    obj = lambda w, v, c: np.sum(((v - w @ H) * (1 if c is None else c)) ** 2) + penalty(w[None], lam, mu)[0]
    for r in range(50):
        c = None if C is None else C[r]
        assert obj(W[r], V[r], c) <= obj(ref[r], V[r], c) + 1e-9 * (1 + obj(ref[r], V[r], c))


def test_pruned_enumeration_equals_full():
    rng = np.random.default_rng(3)
    k = 5
    H = rng.random((k, 30))
    Gadd, sacls = gram_add(k, 1.5, 0.5)
    assert sacls
    Gs = H @ H.T + Gadd
    B = rng.random((500, k)) * 10 - 2
    X1, f1, j1 = SharedEnumerator(Gs, sacls=True).solve(B)
    X2, f2, _ = SharedEnumerator(Gs, sacls=False).solve(B)
    assert np.allclose(f1, f2, rtol=0, atol=1e-9 * np.abs(f2).max())
    assert rel(X1, X2) < 1e-9


def test_w_update_units_and_errors():
    from ist_addon.errors import ISTError
    rng = np.random.default_rng(4)
    V = rng.random((30, 12)).astype(np.float32)
    H = rng.random((3, 12))
    W = w_update(V, H)
    ref = np.array([nnls(H.T, v.astype(np.float64))[0] for v in V])
    assert rel(W, ref) < 1e-6
    with pytest.raises(ISTError):
        w_update(V, H, lam=1.0)            # needs var_V
    with pytest.raises(ISTError):
        w_update(V, rng.random((3, 11)))
