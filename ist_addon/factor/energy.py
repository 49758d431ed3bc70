"""The H-update under energy conservation (Section 4.3.1, Eq. 6), exact and batched.

    min_H sum_c 1/2 h_c^T G_c h_c - b_c^T h_c   s.t.  H >= 0,  sum_c dw_pc H_jc <= 1 (each j, p)

The energy rows couple the columns only through p x k multipliers nu >= 0. For fixed
nu every column is an independent NNQP with linear term b_c - sum_p dw_pc nu_p
(solved batched); nu maximizes the concave, piecewise-quadratic dual, found by
projected Newton with backtracking. The dual Hessian is
-sum_c dw_pc dw_qc (G_c restricted to the free set)^-1.
"""

import numpy as np

from .nnqp import nnqp


def _inner(G, Bh, dw, nu):
    Q = Bh - dw.T @ nu
    X, f, _ = nnqp(G, Q)
    D = float(f.sum() - nu.sum())
    return X, D


def _dual_hessian(G, X, dw):
    m, k = X.shape
    Fr = X > 0
    Gc = np.broadcast_to(G, (m, k, k))
    mask = Fr[:, :, None] & Fr[:, None, :]
    Gm = np.where(mask, Gc, 0.0) + np.where(~Fr[:, :, None] & np.eye(k, dtype=bool), 1.0, 0.0)
    P = np.linalg.inv(Gm)
    P = np.where(mask, P, 0.0)
    p = dw.shape[0]
    return np.einsum("pc,qc,cij->piqj", dw, dw, P).reshape(p * k, p * k)


def energy_h_step(G, Bh, dw, tol=1e-11, max_iter=100):
    """Exact H-update with energy conservation. G: (k, k) or (m, k, k); Bh: (m, k); dw: (m,) or (p, m).

    Returns Ht (m, k), feasible (energies <= 1 after a final guard scaling), and the
    multipliers nu (p, k), one per energy row and basis.
    """
    Bh = np.asarray(Bh, dtype=np.float64)
    dw = np.atleast_2d(np.asarray(dw, dtype=np.float64))
    m, k = Bh.shape
    p = dw.shape[0]
    nu = np.zeros((p, k))
    X, D = _inner(G, Bh, dw, nu)
    for _ in range(max_iter):
        g = dw @ X - 1.0                           # dual gradient
        free = (nu > 0) | (g > 0)
        kkt = np.where(nu > 0, np.abs(g), np.maximum(g, 0.0))
        if kkt.max() <= tol:
            break
        fr = free.ravel()
        J = _dual_hessian(G, X, dw)[np.ix_(fr, fr)]
        step = np.zeros(p * k)
        step[fr] = np.linalg.lstsq(J + 1e-14 * (np.trace(J) + 1e-300) * np.eye(J.shape[0]), g.ravel()[fr],
                                   rcond=None)[0]
        step = step.reshape(p, k)
        t = 1.0
        for _ in range(60):
            nu_t = np.maximum(nu + t * step, 0.0)
            X_t, D_t = _inner(G, Bh, dw, nu_t)
            if D_t >= D + 1e-4 * np.sum(g * (nu_t - nu)) - 1e-15 * abs(D):
                break
            t *= 0.5
        if np.array_equal(nu_t, nu):
            break
        nu, X, D = nu_t, X_t, D_t
    e = (dw @ X).max(0)
    X = X / np.maximum(e, 1.0)[None, :]            # guard: exact feasibility
    return X, nu
