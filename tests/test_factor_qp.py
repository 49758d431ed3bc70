"""H-step subproblems with constraints (Sections 4.3.1, 4.3.2) against independent references."""

import numpy as np
import pytest
from scipy.optimize import minimize, nnls

from ist_addon.errors import ISTError
from ist_addon.factor.constraints import HConstraints, brdf_constraints, energy_constraint
from ist_addon.factor.energy import energy_h_step
from ist_addon.factor.qp import solve_qp
from ist_addon.factor.steps import HStats, col_fsum, dense_h_step, h_step


def rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def slsqp(Q, q, A, l, u, lb, ub):
    n = q.size
    cons = []
    fu, fl = np.isfinite(u), np.isfinite(l)
    if fu.any():
        cons.append({"type": "ineq", "fun": lambda x: u[fu] - A[fu] @ x, "jac": lambda x: -A[fu]})
    if fl.any():
        cons.append({"type": "ineq", "fun": lambda x: A[fl] @ x - l[fl], "jac": lambda x: A[fl]})
    r = minimize(lambda x: 0.5 * x @ Q @ x - q @ x, np.clip(np.zeros(n), lb, ub), jac=lambda x: Q @ x - q,
                 bounds=list(zip(lb, ub)), constraints=cons, method="SLSQP",
                 options={"ftol": 1e-16, "maxiter": 3000})
    return r.x


@pytest.mark.parametrize("seed", range(4))
def test_dense_qp_matches_slsqp_and_kkt(seed):
    rng = np.random.default_rng(seed)
    n = 10
    M = rng.standard_normal((15, n))
    Q, q = M.T @ M, rng.standard_normal(n) * 3
    A = rng.standard_normal((5, n))
    l, u = -rng.random(5), rng.random(5) * 0.3
    lb, ub = np.zeros(n), np.full(n, 1.5)
    x = solve_qp(Q, q, A, l, u, lb, ub)
    ref = slsqp(Q, q, A, l, u, lb, ub)
    assert rel(x, ref) < 1e-6
    assert (A @ x <= u + 1e-9).all() and (A @ x >= l - 1e-9).all()
    assert (x >= -1e-12).all() and (x <= 1.5 + 1e-12).all()
    # KKT: the gradient is a non-negative combination of active constraint normals.
    g = Q @ x - q
    Cm = np.vstack([A, -A, np.eye(n), -np.eye(n)])
    d = np.concatenate([u, -l, ub, -lb])
    act = np.abs(Cm @ x - d) < 1e-8
    y, r = nnls(Cm[act].T, -g) if act.any() else (None, np.linalg.norm(g))
    assert r < 1e-6 * (1 + np.abs(q).max())


def test_infeasible_constraints_raise():
    with pytest.raises(ISTError):
        solve_qp(np.eye(2), np.ones(2), A=np.array([[1.0, 1.0]]), l=[3.0], u=[np.inf], lb=[0, 0], ub=[1, 1])


def energy_problem(seed, k=3, m=12, shared=True):
    rng = np.random.default_rng(seed)
    W = rng.random((30, k))
    V = rng.random((30, m)) * 4
    C = None if shared else rng.random((30, m)) * (rng.random((30, m)) > 0.2)
    st = HStats(k, m, weighted=not shared)
    st.add(W, V, None if shared else C ** 2)
    dw = rng.random(m) * 0.15
    return st, dw, W, V, C


@pytest.mark.parametrize("seed,shared", [(0, True), (1, True), (2, False), (3, False)])
def test_energy_h_step_matches_references(seed, shared):
    """Eq. 6: sum_i H_ji dw_i <= 1, H >= 0; dual Newton vs SLSQP and vs the dense LDP path."""
    st, dw, W, V, C = energy_problem(seed, shared=shared)
    G, Bh = st.gram(), st.Bh
    Ht, nu = energy_h_step(G, Bh, dw)
    H = Ht.T
    k, m = H.shape
    cons = energy_constraint(dw).checked(k, m)
    assert cons.violation(H) <= 1e-9
    assert (H @ dw <= 1 + 1e-9).all() and (H >= 0).all()
    A, l, u = HConstraints(dw=dw).general_rows(k, m)
    Qc = np.broadcast_to(G, (m, k, k))
    Q = np.zeros((k * m, k * m))
    for a in range(k):
        for b in range(k):
            Q[a * m + np.arange(m), b * m + np.arange(m)] = Qc[:, a, b]
    ref = slsqp(Q, Bh.T.ravel(), A, l, u, np.zeros(k * m), np.full(k * m, np.inf))
    assert rel(H.ravel(), ref) < 1e-6
    dense = dense_h_step(G, Bh, HConstraints(lower=0.0, upper=np.inf, dw=dw, A=np.zeros((1, k * m)), l=[-1.0], u=[1.0]).checked(k, m))
    assert rel(Ht, dense) < 1e-6
    # Some energies are active in these problems, so the multipliers matter.
    assert (nu > 0).any() == ((H @ dw) > 1 - 1e-9).any()


def monotone_reference(G, Bh, const_term, mono_term):
    """Reparameterize: f_const = a * 1, f_mono = reverse cumsum of d >= 0 -> one NNLS."""
    m, k = Bh.shape
    # x = H.ravel(); H = T z with z >= 0 (z: a, d_0..d_{m-1}, free terms' entries).
    cols = []
    for t in range(k):
        if t == const_term:
            c = np.zeros((k, m)); c[t] = 1.0; cols.append(c.ravel())
        elif t == mono_term:
            for i in range(m):
                c = np.zeros((k, m)); c[t, : i + 1] = 1.0; cols.append(c.ravel())
        else:
            for i in range(m):
                c = np.zeros((k, m)); c[t, i] = 1.0; cols.append(c.ravel())
    T = np.array(cols).T
    Qc = np.broadcast_to(G, (m, k, k))
    Q = np.zeros((k * m, k * m))
    for a in range(k):
        for b in range(k):
            Q[a * m + np.arange(m), b * m + np.arange(m)] = Qc[:, a, b]
    q = Bh.T.ravel()
    Qz, qz = T.T @ Q @ T, T.T @ q
    L = np.linalg.cholesky(Qz + 1e-13 * np.trace(Qz) * np.eye(len(qz)))
    z, _ = nnls(L.T, np.linalg.solve(L, qz))
    return (T @ z).reshape(k, m)


@pytest.mark.parametrize("k,shared", [(2, True), (2, False), (3, True)])
def test_value_and_monotone_h_step(k, shared):
    """Section 4.3.2: term 0 constant, term 1 non-increasing; LDP vs a cumulative-sum NNLS."""
    rng = np.random.default_rng(7 + k)
    m = 15
    th = np.linspace(0, 1, m)
    Htrue = np.vstack([np.ones(m) * 0.5, np.exp(-(th / 0.2) ** 2)] + [rng.random(m) for _ in range(k - 2)])
    W = rng.random((40, k))
    V = W @ Htrue + 0.05 * rng.standard_normal((40, m))
    C = None if shared else rng.random((40, m))
    st = HStats(k, m, weighted=not shared)
    st.add(W, V, None if shared else C ** 2)
    cons = brdf_constraints(k, m, 0, (1,)).checked(k, m)
    H_old = cons.project(rng.random((k, m)))
    assert cons.violation(H_old) < 1e-9
    H, f, kept = h_step(st, H_old, cons)
    assert not kept
    assert cons.violation(H) < 1e-9
    assert np.ptp(H[0]) < 1e-9 and np.diff(H[1]).max() < 1e-9
    ref = monotone_reference(st.gram(), st.Bh, 0, 1)
    assert rel(H, ref) < 1e-6
    assert f <= col_fsum(st.gram(), st.Bh, ref.T) + 1e-9 * abs(f)


def test_constraint_validation():
    with pytest.raises(ISTError):
        energy_constraint(np.ones(5)).checked(2, 6)
    with pytest.raises(ISTError):
        HConstraints(A=np.ones((2, 7))).checked(2, 3)
    with pytest.raises(ISTError):
        brdf_constraints(2, 10, 0, (0,))
    with pytest.raises(ISTError):
        brdf_constraints(2, 10, 0, (2,))


def test_energy_per_colour_channel():
    """dw as (p, m): one energy row per channel (columns interleaved as cells x RGB)."""
    rng = np.random.default_rng(9)
    k, cells = 2, 6
    m = 3 * cells
    W = rng.random((25, k))
    V = rng.random((25, m)) * 5
    st = HStats(k, m)
    st.add(W, V)
    dw = np.zeros((3, m))
    for ch in range(3):
        dw[ch, ch::3] = rng.random(cells) * 0.3
    Ht, nu = energy_h_step(st.gram(), st.Bh, dw)
    H = Ht.T
    assert nu.shape == (3, k) and (nu > 0).sum() >= 2
    assert (H @ dw.T).max() <= 1 + 1e-9 and (H >= 0).all()
    A, l, u = HConstraints(dw=dw).checked(k, m).general_rows(k, m)
    Q = np.zeros((k * m, k * m))
    G = st.gram()
    for a in range(k):
        for b in range(k):
            Q[a * m + np.arange(m), b * m + np.arange(m)] = G[a, b]
    ref = slsqp(Q, st.Bh.T.ravel(), A, l, u, np.zeros(k * m), np.full(k * m, np.inf))
    assert rel(H.ravel(), ref) < 1e-6
    cons = energy_constraint(dw).checked(k, m)
    assert cons.violation(H) <= 1e-9 and cons.violation(H * 1.01) > 0


def test_a_cone_set_projects_exactly_where_the_dense_qp_gives_up():
    """An H0 spanning 11 orders of magnitude (a 2D fit's f at 2e11 beside entries of 2, from
    a theta_h row with almost no data, seen on the aniso4 capture): solve_qp's least-distance
    problem calls the value + monotone set infeasible; project() then takes the exact
    cone projection (constant: clipped mean; monotone: isotonic regression, clipped)."""
    from scipy.optimize import isotonic_regression
    m = 100
    H0 = np.vstack([np.linspace(2.5, 2.0, m), np.linspace(3.0, -0.5, m)])
    H0[1, 96] = 2e11
    cons = brdf_constraints(2, m, 0, (1,))
    A, l, u = cons.general_rows(2, m)
    with pytest.raises(ISTError, match="infeasible"):
        solve_qp(np.eye(2 * m), H0.ravel(), A, l, u, np.zeros(2 * m), np.full(2 * m, np.inf))
    H = cons.project(H0)
    assert cons.violation(H) == 0.0
    assert np.allclose(H[0], H0[0].mean())
    assert np.allclose(H[1], np.maximum(isotonic_regression(H0[1], increasing=False).x, 0))
    assert H[1, -1] == 0.0 and np.all(np.diff(H[1]) <= 0)
