"""Batched exact solvers for the k-dimensional subproblems of ACLS (Section 4.2, Eq. 2).

With H fixed, every row of W solves  min_w 1/2 w^T G w - b^T w  subject to w >= 0,
where G = H H^T (plus the sparsity and sum terms of Eq. 4 folded in, Section 4.2.2)
and b = H v^T. The columns of H solve the same problem with W fixed. All rows are
solved together with array operations; there is no Python loop over rows.

- Shared G, k <= ENUM_MAX_K: enumerate every free set S. Each candidate
  x_S = G_SS^-1 b_S is a gemm over all rows; its objective is -1/2 b_S . x_S. The
  optimum is the best primal-feasible candidate (the optimum's own support is one of
  them, and every feasible candidate is a feasible point), so the answer is exact.
- Per-row G (confidence weights, Section 4.4.1): the same enumeration with a batch of
  s x s Cholesky solves per free set.
- k > ENUM_MAX_K: a batched block-principal-pivoting active set (Kim and Park 2011).

A stack of additive terms `Gadd` (J, k, k) is minimized over as well: the result is the
best (j, w) over all j, as SACLS needs for its choice of j per row.
"""

import itertools
from typing import Optional

import numpy as np

from ..hints import ArrayLike

ENUM_MAX_K = 6
_TINY = 1e-300


def _subsets(k):
    """Non-empty subsets of range(k), grouped by size."""
    return [S for s in range(1, k + 1) for S in itertools.combinations(range(k), s)]


class SharedEnumerator:
    """Exact batched NNQP for a stack of J shared k x k matrices (all free sets precomputed).

    With `sacls=True` the stack is the SACLS one (J = k, term j unpenalized): then only
    candidates with j in S are kept. For any w with support S the penalty
    lam (|w|^2 - w_j^2) is smallest for j = argmax w, which lies in S, so candidates
    with j outside S never win (Section 4.2.2).
    """

    def __init__(self, Gs, sacls=False):
        Gs = np.asarray(Gs, dtype=np.float64)
        if Gs.ndim == 2:
            Gs = Gs[None]
        self.J, self.k = Gs.shape[0], Gs.shape[1]
        k = self.k
        iu = np.triu_indices(k)
        self.iu = iu
        offdiag2 = np.where(iu[0] == iu[1], 1.0, 2.0)
        self.groups = []          # (col0, n_cand, s, cand0)
        blocks, cand_j, cand_S, fcols = [], [], [], []
        col = 0
        for s in range(1, k + 1):
            cols = []
            cand0 = len(cand_j)
            pairs = [(S, j) for S in itertools.combinations(range(k), s) for j in (S if sacls else range(self.J))]
            invs = _inverses(np.stack([Gs[j][np.ix_(S, S)] for S, j in pairs]))
            for (S, j), Minv in zip(pairs, invs):
                M = np.zeros((k, s))
                M[list(S), :] = Minv
                cols.append(M)
                cand_j.append(j)
                cand_S.append(S)
                P = np.zeros((k, k))
                P[np.ix_(S, S)] = Minv
                fcols.append(-0.5 * offdiag2 * P[iu])   # f = -1/2 b^T P b
            blocks.append(np.concatenate(cols, axis=1))
            self.groups.append((col, len(cols), s, cand0))
            col += len(cols) * s
        blocks.append(np.zeros((k, 1)))      # the empty set: x = 0
        self.zero_col = col
        self.Mbig = np.ascontiguousarray(np.concatenate(blocks, axis=1))
        fcols.append(np.zeros(len(iu[0])))
        self.Fmat = np.ascontiguousarray(np.stack(fcols, axis=1))
        self.n_cand = len(cand_j) + 1        # last candidate is the empty set
        self.cand_j = np.array(cand_j + [0])
        # colmap[c, i]: column of XA holding coordinate i of candidate c (zero column if i not in S)
        colmap = np.full((self.n_cand, k), self.zero_col, dtype=np.intp)
        for col0, n_c, s, cand0 in self.groups:
            for c in range(n_c):
                for t, i in enumerate(cand_S[cand0 + c]):
                    colmap[cand0 + c, i] = col0 + c * s + t
        self.colmap = colmap

    def solve(self, B):
        """Exact min over j and w >= 0 for each row of B (n, k). Returns X, f, j."""
        B = np.asarray(B, dtype=np.float64)
        n = B.shape[0]
        XA = B @ self.Mbig
        F = (B[:, self.iu[0]] * B[:, self.iu[1]]) @ self.Fmat
        for col0, n_c, s, cand0 in self.groups:
            xs = XA[:, col0:col0 + n_c * s]
            lo = xs[:, 0::s]
            for t in range(1, s):
                lo = np.minimum(lo, xs[:, t::s])
            np.putmask(F[:, cand0:cand0 + n_c], lo < 0.0, np.inf)
        best = F.argmin(1)
        f = F[np.arange(n), best]
        X = np.take_along_axis(XA, self.colmap[best], axis=1)
        return X, f, self.cand_j[best]


def _inverses(A):
    """Inverses of a stack of small symmetric matrices; pseudo-inverse where singular."""
    try:
        inv = np.linalg.inv(A)
        eye = np.eye(A.shape[1])
        ok = np.isfinite(inv).all(axis=(1, 2)) & (np.abs(A @ inv - eye).max(axis=(1, 2)) < 1e-8)
    except np.linalg.LinAlgError:
        inv, ok = np.empty_like(A), np.zeros(A.shape[0], bool)
    for i in np.nonzero(~ok)[0]:
        inv[i] = np.linalg.pinv(A[i], rcond=1e-13, hermitian=True)
    return inv


def spd_solve(A, b):
    """Batched solve of SPD systems A (n, s, s) x = b (n, s): vectorized Cholesky over n."""
    n, s = b.shape
    L = np.zeros_like(A)
    for i in range(s):
        for j in range(i + 1):
            t = A[:, i, j] - np.einsum("nk,nk->n", L[:, i, :j], L[:, j, :j])
            if i == j:
                L[:, i, i] = np.sqrt(np.maximum(t, _TINY))
            else:
                L[:, i, j] = t / L[:, j, j]
    y = np.empty_like(b)
    for i in range(s):
        y[:, i] = (b[:, i] - np.einsum("nk,nk->n", L[:, i, :i], y[:, :i])) / L[:, i, i]
    x = np.empty_like(b)
    for i in range(s - 1, -1, -1):
        x[:, i] = (y[:, i] - np.einsum("nk,nk->n", L[:, i + 1:, i], x[:, i + 1:])) / L[:, i, i]
    return x


def ridge(Gr):
    """A relative ridge (1e-12 of the mean diagonal) so per-row G are strictly positive definite."""
    tr = np.einsum("nii->n", Gr) / Gr.shape[1]
    return Gr + (1e-12 * tr + _TINY)[:, None, None] * np.eye(Gr.shape[1])


def _enum_rows(Gr, B):
    """Exact NNQP with per-row G (n, k, k) by enumerating free sets. Returns X, f."""
    n, k = B.shape
    Gr = ridge(Gr)
    X = np.zeros((n, k))
    f = np.zeros(n)
    for S in _subsets(k):
        S = list(S)
        bS = B[:, S]
        xS = spd_solve(np.ascontiguousarray(Gr[:, S][:, :, S]), bS)
        fS = -0.5 * np.einsum("ns,ns->n", bS, xS)
        better = (xS.min(1) >= 0.0) & (fS < f)
        if better.any():
            f[better] = fS[better]
            X[better] = 0.0
            X[np.ix_(better, S)] = xS[better]
    return X, f


def _bpp(Gr, B, max_iter=None):
    """Batched block principal pivoting (Kim and Park 2011) for per-row G (n, k, k)."""
    n, k = B.shape
    Gr = ridge(Gr)
    scale = np.abs(B).max(1, keepdims=True) + _TINY
    tol = 1e-12 * scale
    Fset = np.zeros((n, k), bool)
    X = np.zeros((n, k))
    Y = -B.copy()
    alpha = np.full(n, 3)
    beta = np.full(n, k + 1)
    eye = np.eye(k, dtype=bool)
    for _ in range(max_iter or 50 * k):
        inf = (Fset & (X < -tol)) | (~Fset & (Y < -tol))
        ninf = inf.sum(1)
        rows = np.nonzero(ninf)[0]
        if rows.size == 0:
            break
        r_inf, r_n = inf[rows], ninf[rows]
        full = r_n < beta[rows]
        beta[rows[full]] = r_n[full]
        alpha[rows[full]] = 3
        dec = ~full & (alpha[rows] >= 1)
        alpha[rows[dec]] -= 1
        single = ~full & ~dec
        flip = r_inf.copy()
        if single.any():
            last = k - 1 - np.argmax(r_inf[single][:, ::-1], axis=1)
            flip[single] = False
            flip[np.nonzero(single)[0], last] = True
        Fset[rows] ^= flip
        Fr = Fset[rows]
        mask = Fr[:, :, None] & Fr[:, None, :]
        Gm = np.where(mask, Gr[rows], 0.0) + np.where(~Fr[:, :, None] & eye, 1.0, 0.0)
        x = np.linalg.solve(Gm, (B[rows] * Fr)[..., None])[..., 0]
        y = np.einsum("nij,nj->ni", Gr[rows], x) - B[rows]
        X[rows] = np.where(Fr, x, 0.0)
        Y[rows] = np.where(Fr, 0.0, y)
    X = np.maximum(X, 0.0)
    f = 0.5 * np.einsum("ni,nij,nj->n", X, Gr, X) - np.einsum("ni,ni->n", B, X)
    return X, f


def nnqp(G: ArrayLike, B: ArrayLike, Gadd: Optional[ArrayLike] = None,
         sacls: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve min_w 1/2 w^T (G + Gadd_j) w - b^T w, w >= 0, for every row b of B, over every j.

    G: (k, k) shared or (n, k, k) per row; B: (n, k); Gadd: optional (J, k, k).
    Returns X (n, k) float64, f (n,) the optimal values, and j (n,) the chosen term.
    `sacls=True` declares Gadd the SACLS stack (see SharedEnumerator) for pruning.
    The solution is exact (Section 4.2, Eq. 2 with l = 0, u = inf).
    """
    B = np.asarray(B, dtype=np.float64)
    G = np.asarray(G, dtype=np.float64)
    n, k = B.shape
    if Gadd is None:
        Gadd = np.zeros((1, k, k))
    Gadd = np.asarray(Gadd, dtype=np.float64)
    if G.ndim == 2 and k <= ENUM_MAX_K:
        return SharedEnumerator(G[None] + Gadd, sacls=sacls).solve(B)
    def solve(j):
        Gr = np.broadcast_to((G if G.ndim == 3 else G[None]) + Gadd[j], (n, k, k))
        return _enum_rows(Gr, B) if k <= ENUM_MAX_K else _bpp(np.ascontiguousarray(Gr), B)

    best_X, best_f = solve(0)
    best_j = np.zeros(n, dtype=np.intp)
    for j in range(1, Gadd.shape[0]):
        X, f = solve(j)
        better = f < best_f
        best_X[better], best_f[better], best_j[better] = X[better], f[better], j
    return best_X, best_f, best_j


def kkt_violation(G: ArrayLike, B: np.ndarray, X: np.ndarray) -> float:
    """Largest KKT violation of w >= 0 NNQP solutions X, relative to the size of B.

    Checks primal feasibility (X >= 0), dual feasibility (gradient >= 0 where X = 0),
    stationarity (gradient = 0 where X > 0) and complementarity.
    """
    G = np.asarray(G, dtype=np.float64)
    grad = (X @ G if G.ndim == 2 else np.einsum("nij,nj->ni", G, X)) - B
    scale = np.abs(B).max() + _TINY
    xs = np.abs(X).max() + _TINY
    pos = X > 1e-9 * xs
    v = max(
        float(np.maximum(-X, 0).max() / xs),
        float(np.maximum(-grad, 0).max() / scale),
        float(np.abs(np.where(pos, grad, 0)).max() / scale),
    )
    return v
