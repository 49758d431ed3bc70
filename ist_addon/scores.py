"""Scores of a tree: the number of terms K, energy conservation and the error at each level.

choose_terms       K when terms='auto' (the paper leaves K to the user): the smallest rank
                   whose bi-cross-validated held-out RMS reaches the data's noise floor
basis_energy       sum_c rho_c dw_c of a basis (Section 4.3.1)
conserve_energy    excess energy moved into the weight maps, so that it is <= 1
level_errors       the paper's cosine-weighted RMS (Section 7) of each level on the full
                   rows' observations; grid_level_errors when only grid cells are kept
"""

from functools import partial
from typing import Any, Callable, Optional

import numpy as np

from .blocks import InProcess
from .evaluate import centre_coords, eval_basis, eval_svbrdf
from .hints import Grid
from .hints import Progress as Counter
from .matrix import ReflectanceMatrix, centre_dirs
from .model import Capture
from .options import DecomposeOptions
from .relight import CosineRMS
from .tree import Basis, ShadeTree

TERMS_ROWS = 4096       # rows used to score each K when terms='auto'
TERMS_FOLDS = 2         # bi-cross-validation: 2 x 2 blocks, each held out once
TERMS_FLOOR = 0.1       # K is sufficient once its held-out RMS is within 10% of the floor


# ---------------------------------------------------------------- the number of terms

def filled_matrix(V: np.ndarray, C: np.ndarray, rank: int, min_seen: float = 0.5,
                  n_iter: int = 3, min_cols: Optional[int] = None) -> tuple[np.ndarray, np.ndarray]:
    """(V, seen) over the columns observed (C > 0) in at least `min_seen` of the rows (or,
    when fewer than min_cols, default 2 (rank + 1), are, that many of the most observed), each
    missing entry (0 in V, which would add rank) filled by its column's mean and then
    `n_iter` times by the rank-`rank` truncated SVD of the filled matrix (EM imputation).
    Flat captures (C > 0 everywhere) keep V as it is."""
    seen = C > 0
    frac = seen.mean(axis=0)
    cols = frac >= min_seen
    few = 2 * (rank + 1) if min_cols is None else min_cols   # bi-CV: columns on both sides
    if cols.sum() < few:            # e.g. grid mode on a small capture with normals
        cols = np.zeros(len(frac), bool)
        cols[np.argsort(-frac, kind="stable")[:few]] = True
        cols &= frac > 0
    V, seen = np.asarray(V, dtype=np.float64)[:, cols], seen[:, cols]
    if seen.all():
        return V, seen
    mean = np.sum(V * seen, axis=0) / np.maximum(seen.sum(axis=0), 1)
    F = np.where(seen, V, mean)
    for _ in range(n_iter):
        U, s, Vt = np.linalg.svd(F, full_matrices=False)
        F = np.where(seen, V, (U[:, :rank] * s[:rank]) @ Vt[:rank])
    return F, seen


def bcv_rms(V: np.ndarray, k_max: int, seed: int = 0, folds: int = TERMS_FOLDS,
            seen: Optional[np.ndarray] = None) -> np.ndarray:
    """Held-out RMS of the best rank-K model, K = 0..k_max, by bi-cross-validation
    (Owen and Perry 2009): rows and columns are split into `folds` random groups; each
    block A = V[I, J] is predicted from the rest, A ~ B D_K^+ C with B = V[I, ~J],
    C = V[~I, J], D = V[~I, ~J] and D_K^+ the rank-K pseudo-inverse. No fit sees the
    block it predicts, so past the rank of the signal the error stays at the noise
    level of the data (their held-out error against themselves) instead of falling.
    seen: (n, m) bool, the entries that count in the held-out RMS (default all)."""
    rng = np.random.default_rng(seed)
    V = np.asarray(V, dtype=np.float64)
    n, m = V.shape
    rg, cg = rng.permutation(n) % folds, rng.permutation(m) % folds
    seen = np.ones((n, m), bool) if seen is None else seen
    err = np.zeros(k_max + 1)
    for a in range(folds):
        for b in range(folds):
            I, J = rg == a, cg == b
            A, B, Cb, D = V[I][:, J], V[I][:, ~J], V[~I][:, J], V[~I][:, ~J]
            ok = seen[I][:, J]
            U, s, Vt = np.linalg.svd(D, full_matrices=False)
            BV, UC = B @ Vt.T, U.T @ Cb
            pred = np.zeros_like(A)
            err[0] += np.sum(ok * A * A)
            for k in range(1, k_max + 1):
                if k <= len(s) and s[k - 1] > s[0] * 1e-12:
                    pred += np.outer(BV[:, k - 1] / s[k - 1], UC[k - 1])
                err[k] += np.sum(ok * (A - pred) ** 2)
    return np.sqrt(err / max(np.count_nonzero(seen), 1))


def smallest_at_floor(scores: dict[int, float], tol: float = TERMS_FLOOR) -> int:
    """The smallest K whose held-out RMS is within `tol` of the lowest one (the noise
    floor: what no number of terms can predict). Beyond it a term fits noise only."""
    floor = min(scores.values())
    return min(k for k, v in scores.items() if v <= (1.0 + tol) * floor)


def choose_terms(V: np.ndarray, C: np.ndarray, opts: DecomposeOptions,
                 progress: Callable[..., None]) -> tuple[int, dict[int, float]]:
    """terms='auto': the held-out RMS of rank K = 1..max_terms by bi-cross-validation
    (bcv_rms) on the observed entries of up to TERMS_ROWS rows (seeded; missing ones
    filled by filled_matrix at rank K for the score of K), and the smallest K at the noise floor (smallest_at_floor).
    The number of linearly independent
    basis BRDFs that the data show above their noise is the K of Tree 1 (Section 3).
    Returns (K, {K: held-out RMS})."""
    rng = np.random.default_rng(opts.seed + 1)
    if V.shape[0] > TERMS_ROWS:          # choosing K needs far fewer rows than fitting W
        rows = np.sort(rng.choice(V.shape[0], TERMS_ROWS, replace=False))
        V, C = V[rows], C[rows]
    progress("terms", 0.0, f"K=1..{opts.max_terms}: bi-cross-validation")
    k_max = opts.max_terms
    seed = int(rng.integers(2 ** 31))
    fill = partial(filled_matrix, V, C, min_cols=2 * (k_max + 1))
    F, seen = fill(k_max)
    if seen.all():
        rms = bcv_rms(F, k_max, seed=seed, seen=seen)
        scores = {k: float(rms[k]) for k in range(1, k_max + 1)}
    else:       # each K scored on data filled at rank K: a fill of higher rank adds its rank
        scores = {k: float(bcv_rms(F if k == k_max else fill(k)[0], k, seed=seed, seen=seen)[k])
                  for k in range(1, k_max + 1)}
    K = smallest_at_floor(scores)
    progress("terms", 1.0, f"K={K}: held-out RMS {scores[K]:.4g}")
    return K, scores


# ---------------------------------------------------------------- energy (Section 4.3.1)

def basis_energy(basis: Basis, grid: Grid, use_tabular: bool = False) -> np.ndarray:
    """(3,) sum_c rho_c dw_c per channel at the grid's cell centres (Section 4.3.1)."""
    rho = eval_basis(basis, centre_coords(grid), use_tabular=use_tabular)
    w = grid.dw() * grid.horizon_ok()
    return np.einsum("c,cl->l", w, np.broadcast_to(rho, (len(w), 3)))


def _scale_leaf(leaf, s):
    """Divide the function a leaf stands for by s (HSV: only V scales)."""
    if leaf.space == "hsv":
        leaf.values[..., 2] /= np.float32(s)
    else:
        leaf.values /= np.float32(s)


def conserve_energy(levels: dict[str, list[Basis]], weights: np.ndarray, grid: Grid) -> None:
    """Move any excess energy of basis t into its weight map (T_t rho_t unchanged), so
    that at every level sum_c rho_c dw_c <= 1 holds exactly (Section 4.3.1)."""
    K = weights.shape[0]
    for t in range(K):
        e = [basis_energy(bases[t], grid, use_tabular=(lv == "tabular")).max()
             for lv, bases in levels.items()]
        s = max(e + [1.0])
        if s <= 1.0:
            continue
        s *= 1.0 + 1e-6
        for lv, bases in levels.items():
            b = bases[t]
            if lv == "tabular":
                _scale_leaf(b.tabular, s)
            for term in b.terms:
                _scale_leaf(next(l for l in term.leaves if l.role in ("g_d", "s_theta_d")), s)
        weights[t] *= np.float32(s)


# ---------------------------------------------------------------- errors (Section 7)

ERROR_ROWS = 10          # full rows per task of grid_level_errors


def _grid_row_errors(job: tuple, levels: dict[str, list[Basis]], wi: np.ndarray, wo: np.ndarray,
                     cos_i: np.ndarray) -> dict:
    """One task of grid_level_errors: {level: [(sq, ref, n) of each full row]} for the rows
    of `job` = (their weights (K, n, 1, C), Vg, Cg)."""
    weights, Vg, Cg = job
    out = {}
    for lv, bases in levels.items():
        tree = ShadeTree(weights=weights, bases=bases, level=lv)
        sums = []
        for b in range(len(Vg)):
            ok = Cg[b] > 0.5
            cells = np.nonzero(ok.any(axis=1))[0]
            pred = eval_svbrdf(tree, wi[cells], wo[cells], np.full(len(cells), b),
                               use_tabular=(lv == "tabular"))
            c = cos_i[cells, None]
            acc = CosineRMS()
            acc.add(Vg[b, cells] * c, pred * c, cos_i[cells], ok[cells])
            sums.append((acc.sq, acc.ref, acc.n))
        out[lv] = sums
    return out


def grid_level_errors(levels: dict[str, list[Basis]], weights: np.ndarray, capture: Capture,
                      full: ReflectanceMatrix, grid: Grid, Vg: np.ndarray, Cg: np.ndarray,
                      progress: Optional[Counter] = None, runner: Optional[Any] = None) -> dict:
    """Grid mode: cosine-weighted RMS of each level on the full rows' resampled cells with
    confidence > 0.5 (E = 1), since the rows' raw samples are not kept. The rows go in
    tasks of ERROR_ROWS on `runner` (blocks.py; default in process), each with only its
    rows' weights; their sums are added in row order, as one loop would.
    progress(done, total) after each task."""
    wi, wo = grid.centre_dirs()
    cos_i = np.clip(wi[:, 2], 0.0, None)
    tex = full.texels[:, 0].astype(np.int64) * capture.width + full.texels[:, 1]
    K = weights.shape[0]
    flat_w = weights.reshape(K, -1, weights.shape[-1])
    jobs = [(flat_w[:, tex[s:s + ERROR_ROWS]][:, :, None], Vg[s:s + ERROR_ROWS], Cg[s:s + ERROR_ROWS])
            for s in range(0, len(tex), ERROR_ROWS)]
    parts = (runner or InProcess()).map(_grid_row_errors, jobs, levels, wi, wo, cos_i,
                                        progress=progress)
    out = {}
    for lv in levels:
        acc = CosineRMS()
        for part in parts:
            for sq, ref, n in part[lv]:
                acc.sq += sq
                acc.ref += ref
                acc.n += n
        out[lv] = {"rms": acc.rms, "relative": acc.relative, "on": "grid cells, confidence > 0.5"}
    return out


def level_errors(levels: dict[str, list[Basis]], weights: np.ndarray, capture: Capture,
                 full: ReflectanceMatrix, progress: Optional[Counter] = None) -> dict:
    """Cosine-weighted RMS (Section 7) of each level on the full rows' observations.
    progress(done, total) after each level."""
    wi, wo = centre_dirs(capture)
    cells = full.cells
    n, nc = full.V.shape[0], len(cells)
    W = capture.width
    tex = full.texels[:, 0].astype(np.int64) * W + full.texels[:, 1]
    E = np.array([capture.entries[c].intensity for c in cells], dtype=np.float64)
    cos_i = np.clip(wi[cells, 2], 0.0, None)
    scale = np.tile(E * cos_i[:, None], (n, 1))                         # (n*nc, 3)
    orig = full.V.reshape(n * nc, 3) * scale
    valid = full.C.reshape(n * nc, 3) > 0
    wi_r, wo_r = np.tile(wi[cells], (n, 1)), np.tile(wo[cells], (n, 1))
    out = {}
    for i, (lv, bases) in enumerate(levels.items()):
        tree = ShadeTree(weights=weights, bases=bases, level=lv)
        pred = eval_svbrdf(tree, wi_r, wo_r, np.repeat(tex, nc), use_tabular=(lv == "tabular"))
        acc = CosineRMS()
        acc.add(orig, pred * scale, np.tile(cos_i, n), valid)
        out[lv] = {"rms": acc.rms, "relative": acc.relative}
        if progress is not None:
            progress(i + 1, len(levels))
    return out
