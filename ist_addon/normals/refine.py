"""Refinement of each texel's normal and tangent against the factored basis BRDFs
(Section 5, step 3: "refine the normal and tangent at each texel against the
factorization; repeat until the error converges").

With the blending weights W and the tabular basis BRDFs rho_k fixed, texel p's
observations I_pm = pixel / E (samples.py) are predicted in its frame B_p (columns
t, b, n) as

    I'_pm(B_p) = max(n_p . wi_m, 0) * sum_k W[p, k] rho_k(B_p^T wi_m, B_p^T wo_m),

zero where wi or wo is below the texel's horizon (as evaluate.eval_svbrdf).  The
frame is refined by a batched Levenberg-Marquardt over two (isotropic bases: the
normal's tilt) or three (anisotropic bases: also the tangent's angle psi about the
normal) rotation angles about the frame's own axes (ward.rotate_frames), on the gray
signal Y = channel mean of I with confidence w (any saturated channel drops the
sample).  The tables are piecewise multilinear, so the Jacobian is a forward
difference; a texel only accepts steps that lower its own cost, so the refined cost
never exceeds the starting one.  All texels of a chunk iterate together.

The trace the alternation reports is `rms`: sqrt(sum_pm w (Y - I')^2 / sum_pm w).
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..evaluate import eval_basis, eval_leaf, half_diff_coords
from ..threads import map_chunks
from ..tree import Leaf
from . import ward as WD

MAX_STEP = 0.1          # radians per LM step
EPS = 2e-3              # radians, forward-difference step


@dataclass
class Observations:
    """Gray observations of N texels: Y, w (N,K) float32 and their directions: wi, wo
    (M,3) shared by every texel, picked per texel by `image` (N,K) when it is given (a
    subset of the M images, subset.py), or per texel (N,K,3)."""

    Y: np.ndarray
    w: np.ndarray
    wi: np.ndarray
    wo: np.ndarray
    index: np.ndarray       # (N,) flat texel indices
    anisotropy: Optional[np.ndarray] = None   # (N,) Ward-fit alpha ratio, if known
    image: Optional[np.ndarray] = None   # (N,K) image of each observation, if a subset
    ward: Optional[np.ndarray] = None    # (N,F) Ward-fit parameters (WardFit.features), if known

    @classmethod
    def from_samples(cls, samples, anisotropy=None, image=None, wi=None, wo=None, ward=None):
        """From a Samples; with image (N,K), its observations are those images of the
        shared directions wi, wo (M,3) (samples holds only the subset)."""
        Y, w = samples.gray()
        if image is None:
            wi, wo = samples.wi, samples.wo
        return cls(Y=Y.astype(np.float32), w=w.astype(np.float32),
                   wi=np.asarray(wi, np.float32), wo=np.asarray(wo, np.float32),
                   index=np.asarray(samples.index),
                   anisotropy=np.ones(len(Y)) if anisotropy is None else np.asarray(anisotropy),
                   image=image, ward=ward)

    @classmethod
    def concat(cls, parts):
        """One Observations of the texels of `parts` in order (blocks of one capture: the
        same shared directions, the same K)."""
        first = parts[0]
        cat = (lambda name: None if getattr(first, name) is None else
               np.concatenate([getattr(p, name) for p in parts]))
        shared = first.image is not None or first.wi.ndim == 2
        return cls(Y=cat("Y"), w=cat("w"), wi=first.wi if shared else cat("wi"),
                   wo=first.wo if shared else cat("wo"), index=cat("index"),
                   anisotropy=cat("anisotropy"), image=cat("image"), ward=cat("ward"))

    def directions(self, sl):
        if self.image is not None:
            im = self.image[sl]
            return self.wi[im], self.wo[im]
        pick = (lambda a: a if a.ndim == 2 else a[sl])
        return pick(self.wi), pick(self.wo)

    def take(self, sel):
        if self.image is not None:
            return Observations(Y=self.Y[sel], w=self.w[sel], wi=self.wi, wo=self.wo,
                                index=self.index[sel], anisotropy=self.anisotropy[sel],
                                image=self.image[sel], ward=_pick(self.ward, sel))
        pick = (lambda a: a if a.ndim == 2 else a[sel])
        return Observations(Y=self.Y[sel], w=self.w[sel], wi=pick(self.wi), wo=pick(self.wo),
                            index=self.index[sel], anisotropy=self.anisotropy[sel],
                            ward=_pick(self.ward, sel))


def _pick(a, sel):
    return None if a is None else a[sel]


class GrayModel:
    """sum_k W[p, k] rho_k on the gray signal, for the Observations' texels `index`.

    bases: the K Basis of one level of the tree (use_tabular: their tabular leaves,
    stacked into one (..., K) table so the interpolation weights are shared; the 2D/1D
    levels are baked onto the grid of `grid_leaf`, default their own tabular leaf, when
    their leaves sit on its knots, which is exact);
    weights: the tree's (K, H, W, C) weight maps.  Colour on the BRDFs (C = 1): W_k
    times the channel mean of rho_k; colour on the weights (gray rho_k): the channel
    mean of W_k times rho_k."""

    def __init__(self, bases, weights, index, use_tabular=False, grid_leaf=None):
        K = len(bases)
        Wf = np.asarray(weights, np.float64).reshape(K, -1, weights.shape[-1])[:, index]
        self.W = np.ascontiguousarray(Wf.mean(axis=-1).T)                # (N, K)
        self.bases, self.table = bases, None
        tab = [b.tabular for b in bases]
        if use_tabular:
            vals = np.stack([np.asarray(l.values, np.float64).mean(axis=-1) for l in tab], -1)
            self.table = Leaf(tab[0].axes, tab[0].coords, vals, role="tabular")
            return
        grid_leaf = grid_leaf if grid_leaf is not None else tab[0]
        if grid_leaf is not None and all(_on_knots(b, grid_leaf) for b in bases):
            self.table = _bake(bases, grid_leaf)

    def rho(self, coords):
        """(..., K) gray basis values at Rusinkiewicz coordinates."""
        if self.table is not None:
            return eval_leaf(self.table, coords)
        return np.stack([np.mean(eval_basis(b, coords), axis=-1) for b in self.bases], -1)

    def predict(self, B, wi, wo, rows):
        """I' (n,M) for frames B (n,3,3) of the texels `rows` (slice or indices)."""
        wi_l, wo_l = WD.local(B, wi), WD.local(B, wo)
        rho = self.rho(half_diff_coords(wi_l.astype(np.float64), wo_l.astype(np.float64)))
        f = np.maximum(np.einsum("nmk,nk->nm", rho, self.W[rows]), 0.0)
        ci = wi_l[..., 2].astype(np.float64)
        return np.where((ci > 0) & (wo_l[..., 2] > 0), f * ci, 0.0)


def _on_knots(basis, grid_leaf):
    """True when every leaf of the basis is linear and sampled on grid_leaf's knots: a
    product of such leaves is then exactly multilinear on the grid (so can be baked)."""
    knots = dict(zip(grid_leaf.axes, grid_leaf.coords))
    return all(leaf.space == "linear" and ax in knots and np.array_equal(c, knots[ax])
               for term in basis.terms for leaf in term.leaves
               for ax, c in zip(leaf.axes, leaf.coords))


def _bake(bases, grid_leaf):
    """One (..., K) gray table of the factored bases on the tabular grid: one lookup per
    prediction instead of one per leaf (exact, see _on_knots)."""
    mesh = np.meshgrid(*grid_leaf.coords, indexing="ij")
    coords = dict(zip(grid_leaf.axes, mesh))
    vals = np.stack([np.mean(eval_basis(b, coords), axis=-1) for b in bases], -1)
    return Leaf(grid_leaf.axes, grid_leaf.coords, vals, role="tabular")


def _cost(I, Y, w):
    r = I - Y
    return np.einsum("nm,nm->n", w * r, r)


def costs(model, obs, B, chunk=1024):
    """(N,) weighted squared residual of every texel in frames B (N,3,3)."""
    out = np.zeros(len(B))

    def one(sl):
        wi, wo = obs.directions(sl)
        out[sl] = _cost(model.predict(B[sl], wi, wo, sl), obs.Y[sl], obs.w[sl])
    map_chunks(one, len(B), chunk)
    return out


def rms(cost, obs):
    """The alternation's error: sqrt(sum cost / sum w) over every texel."""
    return float(np.sqrt(np.sum(cost) / max(float(obs.w.sum(dtype=np.float64)), 1e-300)))


def _rotate(B, d, n_angles):
    full = np.zeros((len(d), 3))
    full[:, :n_angles] = d
    return WD.rotate_frames(B, full)


def refine_chunk(model, B, wi, wo, Y, w, rows, n_angles=2, steps=4, tol=1e-4, lam0=1e-2):
    """LM on the frames B (n,3,3) of the texels `rows`; returns (B, cost before, cost
    after, accepted steps), each per texel."""
    B = np.array(B, dtype=np.float64)
    rows = np.arange(rows.start, rows.stop) if isinstance(rows, slice) else np.asarray(rows)
    Y, w = Y.astype(np.float64), w.astype(np.float64)
    n = len(B)
    pick = (lambda a, i: a if a.ndim == 2 else a[i])
    I = model.predict(B, wi, wo, rows)
    cost0 = _cost(I, Y, w)
    cost = cost0.copy()
    lam = np.full(n, lam0)
    accepted = np.zeros(n, dtype=np.int32)
    act = np.arange(n)
    J = None
    need_j = np.ones(n, dtype=bool)     # the Jacobian is only re-taken after a move
    Jall = np.zeros((n, Y.shape[1], n_angles))
    Iall = I
    for _ in range(steps):
        if act.size == 0:
            break
        jn = act[need_j[act]]
        if jn.size:
            for a in range(n_angles):
                d = np.zeros((jn.size, n_angles))
                d[:, a] = EPS
                Ia = model.predict(_rotate(B[jn], d, n_angles), pick(wi, jn), pick(wo, jn), rows[jn])
                Jall[jn, :, a] = (Ia - Iall[jn]) / EPS
            need_j[jn] = False
        J = Jall[act]
        wa = w[act]
        r = Iall[act] - Y[act]
        A = np.einsum("nma,nm,nmb->nab", J, wa, J)
        g = np.einsum("nma,nm,nm->na", J, wa, r)
        dg = np.einsum("naa->na", A)
        dg = np.maximum(dg, 1e-9 * dg.max(axis=1, keepdims=True) + 1e-30)
        A_l = A + (lam[act][:, None] * dg)[:, :, None] * np.eye(n_angles)
        step = -np.linalg.solve(A_l, g[..., None])[..., 0]
        big = np.abs(step).max(axis=1, keepdims=True)
        step *= np.minimum(1.0, MAX_STEP / np.maximum(big, 1e-300))
        B_new = _rotate(B[act], step, n_angles)
        I_new = model.predict(B_new, pick(wi, act), pick(wo, act), rows[act])
        c_new = _cost(I_new, Y[act], wa)
        c_old = cost[act]
        acc = c_new < c_old
        ia = act[acc]
        B[ia], cost[ia], Iall[ia] = B_new[acc], c_new[acc], I_new[acc]
        accepted[ia] += 1
        need_j[ia] = True
        lam[act] = np.where(acc, np.maximum(lam[act] * 0.3, 1e-7), np.minimum(lam[act] * 4.0, 1e8))
        rel = (c_old - np.minimum(c_new, c_old)) / np.maximum(c_old, 1e-30)
        done = (acc & (rel < tol)) | (big[:, 0] < 1e-6) | (lam[act] >= 1e8) | (c_old <= 1e-30)
        act = act[~done]
    return B, cost0, cost, accepted


def refine_frames(model, obs, B, n_angles=2, steps=4, tol=1e-4, chunk=1024, progress=None,
                  workers=None):
    """Refine every texel's frame (Section 5, step 3).  B (N,3,3) at the Observations'
    texels; n_angles 2 (normal only, isotropic bases) or 3 (normal and tangent); chunks run
    on `workers` threads (default one per CPU; the result does not depend on it).
    Returns (B, cost before (N,), cost after (N,), accepted steps (N,))."""
    if n_angles not in (2, 3):
        raise ValueError(f"n_angles must be 2 or 3, got {n_angles!r}")
    N = len(B)
    out_B = np.array(B, dtype=np.float64)
    c0, c1 = np.zeros(N), np.zeros(N)
    acc = np.zeros(N, dtype=np.int32)

    def one(sl):
        wi, wo = obs.directions(sl)
        out_B[sl], c0[sl], c1[sl], acc[sl] = refine_chunk(
            model, out_B[sl], wi, wo, obs.Y[sl], obs.w[sl], sl, n_angles, steps, tol)
    map_chunks(one, N, chunk, progress, workers)
    return out_B, c0, c1, acc


def refine_subset(model, obs, B, free, **kw):
    """refine_frames on the texels `free` (N,) bool only; the others keep their frames.
    Returns (B (N,3,3), cost after (N,))."""
    B = np.array(B, dtype=np.float64)
    cost = costs(model, obs, B)
    sel = np.nonzero(free)[0]
    if sel.size:
        sub = _Subset(model, sel)
        B[sel], _, cost[sel], _ = refine_frames(sub, obs.take(sel), B[sel], **kw)
    return B, cost


def refine_range(model, obs, B, free, lo, hi, **kw):
    """refine_subset on the texels [lo, hi) of obs (a block): (B, cost after) of those."""
    rows = np.arange(lo, hi)
    return refine_subset(_Subset(model, rows), obs.take(rows), B[lo:hi], free[lo:hi], **kw)


class _Subset:
    """A model restricted to the texels `sel` (its rows renumbered from 0)."""

    def __init__(self, model, sel):
        self.model, self.sel = model, sel

    def predict(self, B, wi, wo, rows):
        return self.model.predict(B, wi, wo, self.sel[rows])
