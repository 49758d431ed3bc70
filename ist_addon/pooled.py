"""Blending weights from pooled samples: Tree 3 on the anisotropic grid (issue 15, s.1).

Section 4.4 builds one matrix row per texel by resampling that texel's own samples onto
the grid (push-pull), then factors the rows.  On the anisotropic grid in per-texel
frames this fails for a material whose tangent turns: each texel's samples sit at its
own rotated cells, so its row is mostly extrapolation, and a brushed metal's rows are
no longer one basis.  Measured on the virtual gantry's aniso4 sample (48 x 48, 288
shots, tools/aniso_pooled.py): in the per-texel matrix the true masks fit worse than
SACLS's answer (relative residual 0.48 against 0.37), so no optimiser finds them.

Here the matrix is not resampled.  Every raw sample s of texel t(s) stays at the
nearest grid cell c(s) of its own frame's coordinates, and each basis is one table
shared by every texel, so a cell pools the samples of every texel that saw it:

    v_s ~ sum_k W[t(s), k] rho_k[c(s)]          (per colour channel)

An ACLS alternation (Section 4.2) solves it exactly by both halves: the H-step is one
K-unknown NNLS per cell (its pooled samples), the W-step one per texel with the
SACLS penalty of Eq. 4-5 (steps.gram_add, nnqp).  Each cell's samples are scaled to
unit RMS, as rows_for_fit scales columns.

Where it starts decides where it ends: on aniso4 the alternation on the 64 x 64 grid
stays near the true masks from them (separation 0.951) but keeps SACLS's split from
SACLS's weights (0.255).  Two things make it find the materials:
* the start is k-means of the per-texel Ward parameters (Section 5's fit;
  WardFit.features), which do not depend on the tangent (0.904 from there);
* the alternation runs first on a coarse grid (COARSE, 8 x 8 x 4 x 2 cells: thousands
  of samples a cell, so every texel's samples meet every other's), then on the tree's
  grid from those weights, in the spirit of push-pull's coarse-to-fine (Section 4.4.1):
  0.974 after the coarse level, 0.983 after the fine one.  (A 16 x 16 x 8 x 4 middle
  level loses the lacquer: 0.625.)

The pooled samples also feed step 3: their normal equations (cell_stats) are added to
the full rows' in levels.tabular_bases, and a basis's cells with few samples are
push-pulled from their neighbours rather than taken from the few full rows'
extrapolation (held-out relative RMS of the tabular level on aniso4 0.844 -> 0.797,
median image 0.507 -> 0.245).  On the isotropic grid, for a curved sample, they feed
step 3 alone (feeds_bases; the weights stay SACLS's), splatted to the cells around each
sample as the full rows are (splat_stats): on a sphere the ~100 full rows hold a
highlight a few degrees wide in a few dozen samples, every texel in thousands.
DiLiGenT ball, 80 of 96 lights, the 16 others relit (`heldout --every 6`): held-out
relative RMS of the 1D tree 0.106 -> 0.093, of the tabular level 0.121 -> 0.084; with
the true normals in place of the Ward fit's, 1D 0.095 -> 0.065, its brightest 2%
0.32 -> 0.18 (the peak at theta_h < 4 deg had been 25-38% low).
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .errors import ISTError
from .grid import AnisoGrid
from .factor.kmeans import kmeans
from .factor.nnqp import nnqp
from .factor.result import Factorization
from .factor.steps import gram_add

MAX_SAMPLES = 40_000_000   # texel-images pooled at most (budget.py: ~100 B each at the peak)
ITERATIONS = 150
TOL = 1e-4                 # relative decrease of the objective per alternation
SPARSITY = 0.1             # the sparsity weight against SACLS's (see pooled_acls)
SUM_TO_ONE = 10.0          # the sum-to-one weight against SACLS's
STARTS = 10                # k-means restarts of the Ward start
RIDGE = 1e-6               # per-cell Gram ridge, relative to its trace
POOL_FULL = 4.0            # a basis's W-weighted samples at which a cell counts as measured
COARSE = AnisoGrid(8, 4, 2)   # the first level of coarse_to_fine


@dataclass
class Pooled:
    """Samples (texel t, cell index ci into `cells`, values v (S, 3) scaled per cell)."""

    t: np.ndarray
    ci: np.ndarray
    cells: np.ndarray
    v: np.ndarray
    scale: np.ndarray       # (S,) sqrt(confidence) / the cell's RMS, applied to each sample
    rms: np.ndarray         # (n_cells,) the cells' confidence-weighted RMS of the data
    n_texels: int

    @property
    def n_cells(self):
        return len(self.cells)


def corners(grid_kind: str) -> int:
    """Pooled samples per raw sample: 1 (the nearest cell) on the anisotropic grid, whose
    weights pool too (applies); the 2^3 cells around it, splatted, on the isotropic one."""
    return 1 if grid_kind == "anisotropic" else 8


def fits(grid_kind: str, color_on: str, use_frames: bool, n_texels: int, n_images: int) -> bool:
    """Tree 3 (per-texel frames) with colour on the BRDFs, and the pooled samples fit
    (MAX_SAMPLES, corners)."""
    return (use_frames and color_on == "brdf"
            and n_texels * n_images * corners(grid_kind) <= MAX_SAMPLES)


def feeds_bases(grid_kind: str, color_on: str, use_frames: bool, planar: bool, n_texels: int,
                n_images: int) -> bool:
    """Whether step 3's tabular bases take every texel's pooled samples: with pooled
    weights (applies), or on the isotropic grid for a curved sample (not planar:
    splat_stats). On a flat sample the texel frames stay near the sample's, so the full
    rows already see every texel's cells; measured on the virtual gantry's aniso4 (48 x 48,
    288 shots, --terms 4 --normals on, isotropic grid, every 6th held out) the pooled
    bases moved the overall held-out figure 0.876 -> 0.769 but the median image
    0.416 -> 0.649 and the worst 3.0 -> 10.4. On a sphere the texels spread over the grid."""
    if grid_kind == "anisotropic":
        return applies(grid_kind, color_on, use_frames, n_texels, n_images)
    return not planar and fits(grid_kind, color_on, use_frames, n_texels, n_images)


def applies(grid_kind: str, color_on: str, use_frames: bool, n_texels: int, n_images: int) -> bool:
    """Whether step 2's weights come from pooled samples too: Tree 3 on the anisotropic
    grid (fits); otherwise SACLS on the per-texel matrix."""
    return grid_kind == "anisotropic" and fits(grid_kind, color_on, use_frames, n_texels, n_images)


def nearest_cells(grid, x: np.ndarray) -> np.ndarray:
    """Flat index of the nearest cell of continuous cell coordinates x (S, d)
    (grid.coords: centres at integers), periodic axes wrapped, the others clamped."""
    idx = np.zeros(len(x), np.int64)
    for a, (s, per) in enumerate(zip(grid.shape, grid.periodic)):
        xi = np.rint(x[:, a]).astype(np.int64)
        idx = idx * s + (np.mod(xi, s) if per else np.clip(xi, 0, s - 1))
    return idx


def corners_of(grid, x: np.ndarray):
    """The 2^d cells around continuous cell coordinates x (S, d) with multilinear weights,
    as the full rows are splatted (Section 4.4.1): one (flat cell (S,), share (S,)) per
    corner, the shares of a sample summing to 1; periodic axes wrapped, the others
    clamped (nearest_cells)."""
    lo = np.floor(x)
    frac = x - lo
    for corner in range(2 ** x.shape[1]):
        up = np.array([(corner >> a) & 1 for a in range(x.shape[1])], bool)
        yield nearest_cells(grid, lo + up), np.prod(np.where(up, frac, 1.0 - frac), axis=1)


def _usable(raw):
    """(flat indices of the usable raw samples, their wi, wo, min-channel confidence):
    both directions above the texel's horizon and every channel's confidence > 0."""
    wi, wo = raw.wi.reshape(-1, 3), raw.wo.reshape(-1, 3)
    c = raw.c.reshape(-1, 3).min(axis=1)
    keep = np.nonzero((c > 0) & (wi[:, 2] > 0) & (wo[:, 2] > 0))[0]
    if len(keep) == 0:
        raise ISTError("no sample of any texel is above its horizon with confidence > 0")
    return keep, wi[keep], wo[keep], c[keep].astype(np.float64)


def pool(raw, grid) -> Pooled:
    """The samples of matrix.raw_samples on `grid` (_usable), each at its nearest cell,
    confidence-weighted."""
    n_img, n, _ = raw.f.shape
    keep, wi, wo, c = _usable(raw)
    cell = nearest_cells(grid, grid.coords(wi, wo))
    del wi, wo
    cells, ci = np.unique(cell, return_inverse=True)
    del cell
    v = raw.f.reshape(-1, 3)[keep]
    w = np.sqrt(c)                                    # least squares weights c (Section 4.4.1)
    ms = np.bincount(ci, weights=w ** 2 * (v.astype(np.float64) ** 2).mean(axis=1), minlength=len(cells))
    cw = np.bincount(ci, weights=w ** 2, minlength=len(cells))
    rms = np.sqrt(ms / np.maximum(cw, 1e-300))
    scale = w / np.where(rms > 0, rms, 1.0)[ci]
    return Pooled(t=(keep % n).astype(np.int32), ci=ci.astype(np.int32), cells=cells,
                  v=(v * scale[:, None]).astype(np.float32), scale=scale.astype(np.float32),
                  rms=np.where(rms > 0, rms, 1.0), n_texels=n)


def splat_stats(raw, grid, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """cell_stats of the raw samples (_usable) splatted to the cells around them
    (corners_of), each corner's share times the sample's confidence c, W (n_texels, K)
    fixed: the same four arrays. Sums on the whole grid, corner by corner, so no copy
    of the samples per corner is held.

    A sample between cells does not move to the nearest one: on a sparse capture in
    texel frames (synth --normals, 16x16, 50 training images; measured while flat samples
    pooled too) the nearest cell raised the 1D tree's held-out relative RMS
    0.848 -> 0.923, the splat to 0.853."""
    n_img, n, _ = raw.f.shape
    keep, wi, wo, c = _usable(raw)
    x = grid.coords(wi, wo)
    del wi, wo
    Wt = W[keep % n].astype(np.float64)                      # (S, K)
    v = raw.f.reshape(-1, 3)[keep].astype(np.float64)
    K, m = Wt.shape[1], grid.n_cells
    G, B, cnt = np.zeros((m, K, K)), np.zeros((m, K, 3)), np.zeros((K, m))
    for cell, share in corners_of(grid, x):
        r = np.sqrt(c * share)[:, None]              # sqrt of the corner's weight c * share
        Ws = Wt * r
        _sums(Ws, Ws, cell, m, out=G)
        _sums(Ws, v * r, cell, m, out=B)
        cnt += _sums(Wt * r * r, np.ones((len(cell), 1)), cell, m)[:, :, 0].T
    cells = np.flatnonzero(cnt.sum(axis=0) > 0)
    return cells, G[cells], B[cells], np.minimum(cnt[:, cells] / POOL_FULL, 1.0)


def _sums(X, Y, rows, n, out=None):
    """Per group of `rows`: sum over its samples of X[:, p] Y[:, q], added to `out`
    (n, P, Q) float64 (new if None)."""
    if out is None:
        out = np.zeros((n, X.shape[1], Y.shape[1]))
    for p in range(X.shape[1]):
        for q in range(Y.shape[1]):
            out[:, p, q] += np.bincount(rows, weights=X[:, p] * Y[:, q], minlength=n)
    return out


def h_step(P: Pooled, W: np.ndarray) -> np.ndarray:
    """Per cell and channel, the K table entries from its pooled samples (NNLS):
    (n_cells, K, 3), unscaled."""
    K = W.shape[1]
    Ws = W[P.t] * P.scale[:, None].astype(np.float64)
    G = _sums(Ws, Ws, P.ci, P.n_cells)
    G += RIDGE * (np.trace(G, axis1=1, axis2=2)[:, None, None] / K + 1e-12) * np.eye(K)
    return np.stack([nnqp(G, _sums(Ws, P.v[:, ch:ch + 1], P.ci, P.n_cells)[:, :, 0])[0]
                     for ch in range(3)], axis=2)


def w_step(P: Pooled, R: np.ndarray, lam: float, mu: float) -> tuple[np.ndarray, float]:
    """Per texel, W against the tables at its own samples' cells, with the SACLS
    penalty (absolute lam, mu): (W (n, K), objective).  Channel by channel: one
    (samples, K) design in memory."""
    K = R.shape[1]
    G = np.zeros((P.n_texels, K, K))
    B = np.zeros((P.n_texels, K, 1))
    for ch in range(3):
        A = R[P.ci, :, ch] * P.scale[:, None].astype(np.float64)      # (S, K)
        _sums(A, A, P.t, P.n_texels, out=G)
        _sums(A, P.v[:, ch:ch + 1], P.t, P.n_texels, out=B)
        del A
    Gadd, sacls = gram_add(K, lam, mu)
    W, f, _ = nnqp(G, B[:, :, 0] + mu, Gadd, sacls=sacls)
    # f = 1/2 w^T (G + Gadd) w - (b + mu) . w; the objective adds 1/2 (|v|^2 + mu) per texel
    obj = float(2 * f.sum() + np.square(P.v, dtype=np.float64).sum() + mu * P.n_texels)
    return W, obj


def cell_stats(P: Pooled, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pooled samples' normal equations for the tree's bases with W fixed, in data
    units and confidence weights c (levels.tabular_bases adds them to its full rows'):
    (cells (M,), G (M, K, K), B (M, K, 3), conf (K, M)), conf = min(1, sum of W c over
    a cell's samples / POOL_FULL)."""
    r = P.rms[P.ci].astype(np.float64)
    Ws = W[P.t] * (P.scale * r)[:, None]                   # sqrt(c) W
    G = _sums(Ws, Ws, P.ci, P.n_cells)
    B = np.concatenate([_sums(Ws, P.v[:, ch:ch + 1] * r[:, None], P.ci, P.n_cells)
                        for ch in range(3)], axis=2)      # sqrt(c) W . sqrt(c) v
    c = (P.scale * r) ** 2
    cnt = np.stack([np.bincount(P.ci, weights=W[P.t, k] * c, minlength=P.n_cells)
                    for k in range(W.shape[1])])
    return P.cells, G, B, np.minimum(cnt / POOL_FULL, 1.0)


def ward_start(features: np.ndarray, K: int, seed: int) -> np.ndarray:
    """Hard weights (n, K) from k-means (best of STARTS seeded runs) of the standardised
    Ward features (WardFit.features)."""
    F = np.asarray(features, np.float64)
    F = (F - F.mean(axis=0)) / np.maximum(F.std(axis=0), 1e-12)
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(STARTS):
        M, lab = kmeans(F, K, rng)
        d = float(((F - M[lab]) ** 2).sum())
        if best is None or d < best[0]:
            best = (d, lab)
    W = np.zeros((len(F), K), np.float64)
    W[np.arange(len(F)), best[1]] = 1.0
    return W


def pooled_acls(P: Pooled, W0: np.ndarray, lam: float, mu: float, n_columns: int,
                progress=None, max_iter: int = ITERATIONS, tol: float = TOL) -> Factorization:
    """The alternation from W0, until the objective falls by less than tol in one.

    lam and mu are SACLS's (options.py), in units of var(V) per entry of a sub-matrix
    row of n_columns cells; they are scaled to a texel's entries here (3 per sample) so
    that they weigh the same against its data term; then the sparsity weight is taken
    at SPARSITY times and the sum-to-one weight at SUM_TO_ONE times SACLS's.  Measured
    on aniso4 (Ward frames, tangent_fill, the 64 grid alone from the Ward start;
    separation at convergence, lam / mu as used): 10 / 1000: 0.904; 100 / 1000: 0.84;
    1 / 1000: 0.842; 10 / 100: 0.654; 1 / 100: 0.535.  A strong sum-to-one term keeps
    the tables' scale from drifting into the weights; a weak sparsity term leaves the
    masks soft, as they are.
    progress(done, total, value) after each alternation."""
    per_texel = 3 * len(P.t) / P.n_texels
    var = float(P.v.astype(np.float64).var())
    k = per_texel / (3 * n_columns) * var
    lam_a, mu_a = SPARSITY * lam * k, SUM_TO_ONE * mu * k
    W, trace = np.asarray(W0, np.float64), []
    for it in range(max_iter):
        R = h_step(P, W)
        W, obj = w_step(P, R, lam_a, mu_a)
        trace.append(obj)
        if progress is not None:
            progress(it + 1, max_iter, obj)
        if it and trace[-2] - obj <= tol * abs(trace[-2]):
            break
    R = h_step(P, W)
    sq = sum(float(np.square(P.v[:, ch] - (W[P.t] * R[P.ci, :, ch]).sum(axis=1) * P.scale).sum())
             for ch in range(3))
    rms = float(np.sqrt(sq / P.v.size))
    return Factorization(W=W.astype(np.float32), H=R.transpose(1, 0, 2).reshape(W.shape[1], -1),
                         objective=trace, n_iter=len(trace), converged=len(trace) < max_iter,
                         method="pooled-acls", rms=rms,
                         params={"lam": lam_a, "mu": mu_a, "var_V": var, "samples": int(len(P.t)),
                                 "cells": int(P.n_cells)})


def coarse_to_fine(raw, grid, W0: np.ndarray, lam: float, mu: float, n_columns: int,
                   progress=None) -> tuple[Factorization, Pooled]:
    """pooled_acls on COARSE, then on `grid` from its weights: (fit, the samples on
    `grid`).  progress(done, total, value) over both."""
    W, fit, P = W0, None, None
    levels = (COARSE, grid)
    for i, g in enumerate(levels):
        P = pool(raw, g)
        step = None if progress is None else (
            lambda d, t, v, i=i: progress(i * t + d, len(levels) * t, v))
        fit = pooled_acls(P, W, lam, mu, n_columns, progress=step)
        W = fit.W.astype(np.float64)
    return fit, P


def texel_features(index: np.ndarray, ward: Optional[np.ndarray], order: np.ndarray) -> np.ndarray:
    """The Ward features of the texels `order` (flat indices), from those of `index`."""
    if ward is None:
        raise ISTError("pooled weights need the Ward fit's parameters (Observations.ward)")
    at = -np.ones(int(max(index.max(), order.max())) + 1, np.int64)
    at[index] = np.arange(len(index))
    pos = at[order]
    if (pos < 0).any():
        raise ISTError("pooled weights: a texel has no Ward fit")
    return ward[pos]
