"""The levels of a shade tree below the blending weights (Sections 4.3, 4.4.2).

tabular   rho_t on the grid from the full rows, W fixed: one energy-constrained
          H-step per channel (Sections 4.3.1, 4.4.2)                  tabular_bases
2d        rho_t ~ f_0 g_0(theta_d, phi_d) + f_1(theta_h) g_1(theta_d, phi_d), f_0 = 1
          (value constraint, diffuse) and f_1 monotone (specular) (Section 4.3.2);
          anisotropic grid: f_1 a 64x64 parabolic map of w_h        brdf_terms, aniso_terms
1d        g_l ~ s_l0(theta_d, lambda) + s_l1(theta_d, lambda) r_l(phi_d): two
          terms per g_l, s_l0 and s_l1 free or tied to one curve by the
          phi_d fade at theta_d = 0, chosen by cross-validation  curves_d
          then f_1 and the theta_d curves of both terms refitted together
          on the table, the phi_d curves kept                   backfit.backfit

At both levels an entry that the data barely determine (a g_d cell whose observations all
lie where f_1 is small, a theta_d row of a curve with little weight) is not left to the
fit: it is push-pulled from its neighbours (Section 4.4.1's reconstruction, on the
factor), in proportion to the weight it lacks                         fill_weak
"""

from typing import Any, Callable, Optional

import numpy as np
from scipy.optimize import least_squares

from .backfit import Curves, backfit
from .evaluate import rgb_to_hsv
from .factor import acls, factor_brdf, nnqp
from .factor.energy import energy_h_step
from .factor.steps import HStats
from .hints import Grid, Seed
from .hints import Progress as Counter
from .matrix import ReflectanceMatrix, centre_dirs
from .pooled import POOL_FULL
from .model import Capture
from .options import DecomposeOptions
from .pushpull import push_pull, resample
from .threads import single_thread
from .tree import Basis, Leaf, Term

# The weight that makes a factor entry fully trusted by fill_weak, over the median weight of
# the entries with any: a g_d cell, one cell's worth of data at the peak of f_1 (1); a 1D
# curve's theta_d row, a tenth of a typical row (0.1). On a 50-image capture, 1D held-out
# relative RMS 0.229 at 0.1, 0.315 at 0.3, 0.360 at 1 (tests/test_heldout.py's capture,
# before backfit.py).
FILL_FULL_2D, FILL_FULL_1D = 1.0, 0.1
# After backfit.py a theta_d row is fitted to its own cells, and fewer rows need the fill:
# that capture 0.282 at 0.1, 0.193 at 0.05, 0.160 at 0.03, 0.173 at 0.01; the 288-shot round
# trip (tools/roundtrip.py seeds 0-4) 0.052 / 0.099 / 0.048 / 0.095 / 0.090 at 0.1,
# 0.057 / 0.098 / 0.048 / 0.100 / 0.088 at 0.03.
FILL_FULL_BACKFIT = 0.03

ENERGY_FIT = dict(tol=1e-4, max_iter=30)  # dual of the energy H-step; exact feasibility is kept
ANISO_ENERGY_FIT = dict(tol=1e-3, max_iter=8)
BRDF_FIT: dict[str, Any] = dict(tol=1e-5, max_iter=150, n_restarts=2)   # BRDF level (Section 4.3.2)


# ---------------------------------------------------------------- tabular level

def grid_rows(full: ReflectanceMatrix, grid: Grid, capture: Capture) -> tuple[np.ndarray, np.ndarray]:
    """Full rows on the grid: observations are resampled by push-pull (Section 4.4.1)."""
    if full.mode == "grid":
        n = full.V.shape[0]
        return full.V.reshape(n, grid.n_cells, 3), full.C.reshape(n, grid.n_cells, 3)
    wi, wo = centre_dirs(capture)
    cells = full.cells
    n = full.V.shape[0]
    f = full.V.reshape(n, -1, 3)
    c = full.C.reshape(n, -1, 3)
    tex = np.repeat(np.arange(n), len(cells))
    return resample(grid, np.tile(wi[cells], (n, 1)), np.tile(wo[cells], (n, 1)),
                    f.reshape(-1, 3), c.reshape(-1, 3), tex=tex, n_tex=n)


def _h_step(Wr, Vr, Cr, dw, fit_opts, extra=None):
    """One confidence-weighted, energy-constrained H-step: (n_cells, K) -> rho (K, n_cells).
    extra: (columns, G (n, K, K), B (n, K)) normal equations added at those columns."""
    st = HStats(Wr.shape[1], Vr.shape[1], weighted=True)
    st.add(Wr.astype(np.float64), Vr.astype(np.float64), Cr.astype(np.float64) ** 2)
    G, Bh = st.gram(), st.Bh
    if extra is not None:
        G, Bh = G.copy(), Bh.copy()
        G[extra[0]] += extra[1]
        Bh[extra[0]] += extra[2]
    return energy_h_step(G, Bh, dw, **fit_opts)[0].T


def _stack_channels(a):
    """(n, m, 3) -> (n * 3, m): one row per (texel, channel), for gray bases."""
    n, m, _ = a.shape
    return a.transpose(0, 2, 1).reshape(n * 3, m)


def tabular_bases(W_B: np.ndarray, Vg: np.ndarray, Cg: np.ndarray, grid: Grid, conf_floor: float,
                  color_on: str, progress: Optional[Counter] = None,
                  pooled: Optional[tuple] = None) -> tuple[np.ndarray, np.ndarray]:
    """H for the grid with W fixed: one energy-constrained H-step per channel (Sections
    4.3.1, 4.4.2), its dual solved to ENERGY_FIT's tolerance and the result scaled to be
    exactly feasible. Returns rho (K, n_cells, 3) and its confidence.
    pooled: pooled.cell_stats of every texel's samples (colour on the BRDFs), added to
    the full rows' normal equations cell by cell; its confidence raises theirs.
    progress(done, total) after each H-step."""
    n, m, _ = Vg.shape
    K = W_B.shape[1]
    ok = grid.horizon_ok()
    cols = np.nonzero(ok)[0]          # cells below the horizon stay 0 (Section 4.4.1)
    dw = grid.dw()[cols]
    Ce = np.maximum(Cg[:, cols], conf_floor)
    fit_opts = ENERGY_FIT if grid.kind == "isotropic" else ANISO_ENERGY_FIT
    rho = np.zeros((K, m, 3))
    Vc = Vg[:, cols]
    extra = None
    if pooled is not None:
        cells, Gp, Bp, _ = pooled
        at = np.searchsorted(cols, cells)
        inside = (at < len(cols)) & (cols[np.minimum(at, len(cols) - 1)] == cells)
        extra = (at[inside], Gp[inside], Bp[inside])
    if color_on == "brdf":
        for ch in range(3):          # columns of different channels do not interact
            add = None if extra is None else (extra[0], extra[1], extra[2][:, :, ch])
            rho[:, cols, ch] = _h_step(W_B, Vc[:, :, ch], Ce[:, :, ch], dw, fit_opts, add)
            if progress is not None:
                progress(ch + 1, 3)
    else:                            # one gray basis, rows (texel, channel)
        rho[:, cols, :] = _h_step(W_B, _stack_channels(Vc), _stack_channels(Ce), dw, fit_opts)[:, :, None]
    # Confidence of basis t in a cell: the mean data confidence, weighted by W's use of t.
    wsum = np.abs(W_B).reshape(n, -1, K).sum(axis=1) if color_on == "weights" else np.abs(W_B)
    wn = wsum / np.maximum(wsum.sum(0, keepdims=True), 1e-12)
    conf = np.einsum("nt,nmc->tmc", wn, np.where(ok[None, :, None], Cg, 0.0))
    if pooled is not None:
        rho, conf = _pooled_fill(rho, conf, pooled, grid, ok)
    return rho, np.clip(conf, 0.0, 1.0)


def _pooled_fill(rho, conf, pooled, grid, ok):
    """With pooled samples, a basis's cells with fewer than POOL_FULL of its samples
    (W-weighted) are push-pulled from the cells around (fill_weak), not taken from the
    few full rows' own extrapolation; the pooled confidence raises the rows'."""
    cells, _, _, cp = pooled
    m = grid.n_cells
    out = rho.copy()
    for k in range(rho.shape[0]):
        w = np.zeros((m, 3))
        w[cells] = (cp[k] * POOL_FULL * ok[cells])[:, None]
        out[k] = fill_weak(rho[k], w, grid.shape, POOL_FULL) * ok[:, None]
    conf = conf.copy()
    conf[:, cells, :] = np.maximum(conf[:, cells, :], (cp * ok[cells])[:, :, None])
    return out, conf


def grid_axes(grid: Grid) -> tuple[tuple[np.ndarray, ...], tuple[str, ...]]:
    """Sample coordinates of each grid axis, and the axis names of a tabular leaf."""
    s = grid.shape
    c = [a.reshape(s) for a in grid.centres()]
    coords = tuple(a[tuple(slice(None) if i == ax else 0 for i in range(len(s)))]
                   for ax, a in enumerate(c))
    names = ("theta_h", "theta_d", "phi_d") if grid.kind == "isotropic" else \
        ("para_u", "para_v", "theta_d", "phi_d")
    return coords, names


def tabular_leaves(rho: np.ndarray, grid: Grid, gray: bool) -> list[Leaf]:
    """(K, n_cells, 3) tables -> one tabular Leaf per basis (gray: the first channel)."""
    axes_c, axes_n = grid_axes(grid)
    return [Leaf(axes_n, axes_c, r.reshape(*grid.shape, 3)[..., :1 if gray else 3], role="tabular")
            for r in rho]


# ---------------------------------------------------------------- 2D and 1D levels

def radiance_weight(grid: Grid) -> np.ndarray:
    """(n_cells,) confidence factor cos(theta_i)^1.5 at the cell centres, 0 below the horizon.

    With it, the confidence-weighted least squares in f_r (Section 4.4.1) is the paper's
    cosine-weighted RMS in radiance (Section 7): (f - f')^2 (E cos_i)^2 cos_i. Without
    it, grazing cells, where f_r = pixel / (E cos_i) amplifies noise, dominate the fit.
    """
    wi, _ = grid.centre_dirs()
    return np.where(grid.horizon_ok(), np.clip(wi[:, 2], 0.0, None) ** 1.5, 0.0)


def brdf_terms(rho: np.ndarray, conf: np.ndarray, grid: Grid, opts: DecomposeOptions,
               step: Optional[Callable[[float, str], None]] = None) -> tuple:
    """One basis: (2D terms, 1D terms, the 2D factorization) from its table (Section 4.3.2).
    The 1D terms are split from the 2D maps (curves_d), then refitted on the table
    (backfit.py). The anisotropic grid stops at the 2D level: (2D terms, None, None).
    step(fraction of this basis, message) after the 2D fit, the split and the refit."""
    step = step or (lambda fraction, message: None)
    if grid.kind == "anisotropic":
        return aniso_terms(rho, conf, grid), None, None
    n_h, n_d, n_p = grid.shape
    (th, td, pd), _ = grid_axes(grid)
    Rho = rho.reshape(n_h, n_d * n_p * 3)
    Cw = (np.maximum(conf, 0.0) * radiance_weight(grid)[:, None]).reshape(n_h, -1)
    with single_thread():   # many small solves: BLAS threads only add overhead
        bf = factor_brdf(Rho, Cw, n_terms=2, constant_term=0, monotone_terms=(1,), seed=opts.seed,
                         **BRDF_FIT)
    bf.g[:] = fill_g(Rho, Cw, bf.f, bf.g, (n_d, n_p))
    step(0.5, "2D terms fitted")
    terms2, terms1 = [], []
    C2 = Cw.reshape(n_h, n_d, n_p, 3) ** 2
    curves = []
    for l in (0, 1):
        # How well the data determine each g cell: its weight in the 2D least squares.
        f2 = bf.f[l] ** 2
        gc = np.sqrt(np.einsum("h,hdpc->dpc", f2, C2) / max(f2.sum(), 1e-300))
        curves.append(curves_d(bf.g[l].reshape(n_d, n_p, 3), gc, td, opts.seed))
    step(0.75, "1D curves split")
    # All 1D factors refitted together on the table (backfit.py), then weak rows filled.
    f1, curves, _ = backfit(Rho.reshape(C2.shape), C2, bf.f[1], curves, td)
    curves = [fill_curves(c, np.einsum("h,hdpc->dpc", f * f, C2), FILL_FULL_BACKFIT)
              for f, c in zip((np.ones(n_h), f1), curves)]
    for l, kind in ((0, "diffuse"), (1, "specular")):
        g = bf.g[l].reshape(n_d, n_p, 3)
        half = [] if kind == "diffuse" else [Leaf(("theta_h",), (th,), bf.f[l][:, None], role="s_theta_h")]
        terms2.append(Term(half + [Leaf(("theta_d", "phi_d"), (td, pd), g, role="g_d")], kind))
        half = [] if kind == "diffuse" else [Leaf(("theta_h",), (th,), f1[:, None], role="s_theta_h")]
        s0, s, r = curves[l].a, curves[l].b, curves[l].r
        space = "linear"
        if opts.curves == "hsv":
            s0, s, space = rgb_to_hsv(s0), rgb_to_hsv(s), "hsv"
        terms1.append(Term(half + [Leaf(("theta_d",), (td,), s0, space=space, role="s_theta_d")],
                           kind))
        terms1.append(Term(half + [Leaf(("theta_d",), (td,), s, space=space, role="s_theta_d"),
                                   Leaf(("phi_d",), (pd,), r[:, None], role="r_phi_d")], kind))
    step(1.0, "1D curves fitted")
    return terms2, terms1, bf


def fill_weak(v: np.ndarray, weight: np.ndarray, shape: tuple, w_full: float) -> np.ndarray:
    """Factor entries v (n_cells, 3) on a grid of `shape`, each known with `weight`: an
    entry keeps its value in proportion to min(1, weight / w_full) and takes the rest from
    the coarser levels (pushpull.push_pull, Section 4.4.1). Entries with w_full or more
    are unchanged; entries with no weight are interpolated."""
    if not np.any(weight > 0):
        return v
    V, _ = push_pull(weight.reshape(1, -1, 3), v.reshape(1, -1, 3), shape, w_full=w_full)
    return V.reshape(v.shape).astype(np.float64)


def _median_live(a: np.ndarray) -> float:
    return float(np.median(a[a > 0]))


def fill_g(Rho: np.ndarray, Cw: np.ndarray, f: np.ndarray, g: np.ndarray, shape: tuple) -> np.ndarray:
    """The 2D maps g_0, g_1 (2, n_d * n_p * 3) of rho ~ g_0 + f_1 g_1 with their weakly
    determined cells filled (fill_weak). A g_1 cell's weight is sum_h f_1^2 C^2, the data
    it has where the lobe is: cells seen only far from the peak get their neighbours' g_1.
    g_0 is then re-solved given the filled g_1 (one NNLS unknown per cell) and filled with
    its weight sum_h C^2. Full weight: FILL_FULL_2D times the median C^2 of a datum."""
    C2 = Cw.astype(np.float64) ** 2
    if not np.any(C2 > 0):
        return g
    full = FILL_FULL_2D * _median_live(C2)
    out = g.astype(np.float64).copy()
    w1, w0 = (f[1] ** 2) @ C2, C2.sum(0)
    out[1] = fill_weak(out[1].reshape(-1, 3), w1.reshape(-1, 3), shape, full).ravel()
    g0 = _nn_quotient((C2 * (Rho - f[1][:, None] * out[1][None, :])).sum(0), w0, 0.0)
    out[0] = fill_weak(g0.reshape(-1, 3), w0.reshape(-1, 3), shape, full).ravel()
    return out


def _nn_quotient(num, den, otherwise):
    """max(num, 0) / den where den > 0, else `otherwise`: a one-unknown NNLS per entry."""
    return np.where(den > 0, np.maximum(num, 0.0) / np.where(den > 0, den, 1.0), otherwise)


def _rows(a: np.ndarray) -> np.ndarray:
    """(n_d, n_p, 3) g-map array -> (n_d * 3, n_p): one row per (theta_d, channel)."""
    n_d, n_p, _ = a.shape
    return a.transpose(0, 2, 1).reshape(n_d * 3, n_p)


def aniso_terms(rho: np.ndarray, conf: np.ndarray, grid: Grid, n_iter: int = 60) -> list[Term]:
    """Anisotropic basis -> 2D terms (Section 4.3.2, stopping at the 2D maps):
    rho(w_h, w_d) ~ g_0(w_d) + f_1(w_h) g_1(w_d), f_1 a 64x64 parabolic map of w_h.

    The value constraint (f_0 = 1) is built in; alternating exact non-negative least
    squares, so the weighted objective never increases.
    """
    n_u, n_v, n_d, n_p = grid.shape
    (pu, pv, td, pd), _ = grid_axes(grid)
    C2 = ((np.maximum(conf, 0.0) * radiance_weight(grid)[:, None]).reshape(n_u * n_v, -1)) ** 2
    # Rows (w_h cells) and columns (w_d cells, channels) without weight take no part: their
    # f and g are 0. The weighted sums below are matrix-vector products on the rest.
    rows, cols = np.flatnonzero(C2.sum(1) > 0), np.flatnonzero(C2.sum(0) > 0)
    C2 = C2[np.ix_(rows, cols)]
    R = rho.reshape(n_u * n_v, -1)[np.ix_(rows, cols)]
    C2R = C2 * R
    s0, b0 = C2.sum(0), C2R.sum(0)
    f = np.linspace(1.0, 0.0, n_u * n_v)[rows]          # any start
    prev = np.inf
    for _ in range(n_iter):
        # g step: per column, 2 unknowns (g_0, g_1) with design [1, f].
        cf, cff = f @ C2, (f * f) @ C2
        G = np.stack([np.stack([s0, cf], -1), np.stack([cf, cff], -1)], -2)
        g, _, _ = nnqp(G + 1e-12 * np.eye(2), np.stack([b0, f @ C2R], -1))
        # f step: per row, one unknown.
        num = C2R @ g[:, 1] - C2 @ (g[:, 0] * g[:, 1])
        den = C2 @ (g[:, 1] ** 2)
        f = _nn_quotient(num, den, 0.0)
        obj = float(np.sum(C2 * (R - g[:, 0][None, :] - f[:, None] * g[:, 1][None, :]) ** 2))
        if prev - obj <= 1e-7 * max(obj, 1e-300):
            break
        prev = obj
    f_all, g_all = np.zeros(n_u * n_v), np.zeros((n_d * n_p * 3, 2))
    f_all[rows], g_all[cols] = f, g
    f, g = f_all, g_all
    top = f.max()
    if top > 0:
        f, g[:, 1] = f / top, g[:, 1] * top
    g0, g1 = g[:, 0].reshape(n_d, n_p, 3), g[:, 1].reshape(n_d, n_p, 3)
    return [Term([Leaf(("theta_d", "phi_d"), (td, pd), g0, role="g_d")], "diffuse"),
            Term([Leaf(("para_u", "para_v"), (pu, pv), f.reshape(n_u, n_v, 1), role="f_h"),
                  Leaf(("theta_d", "phi_d"), (td, pd), g1, role="g_d")], "specular")]


def rank1(g: np.ndarray, gc: np.ndarray, seed: Seed) -> tuple[np.ndarray, np.ndarray]:
    """g(theta_d, phi_d, lambda) ~ s(theta_d, lambda) r(phi_d), r scaled to max 1 (1D level);
    gc: the confidence of each g cell."""
    n_d, n_p, _ = g.shape
    M, Cm = _rows(g), _rows(gc)
    if not np.any((M > 0) & (Cm > 0)):
        return np.zeros((n_d, 3)), np.ones(n_p)
    fit = acls(M, 1, C=Cm.astype(np.float32), seed=seed, n_restarts=1, tol=1e-8)
    r = fit.H[0]
    s = fit.W[:, 0].astype(np.float64).reshape(n_d, 3)
    top = r.max()
    if top <= 0:
        return np.zeros((n_d, 3)), np.ones(n_p)
    return s * top, r / top


def split_d(g: np.ndarray, gc: np.ndarray, seed: Seed, n_iter: int = 100,
            start: Optional[tuple] = None) -> tuple:
    """g(theta_d, phi_d, lambda) ~ s_0(theta_d, lambda) + s_1(theta_d, lambda) r(phi_d), all
    >= 0, r scaled to max 1 (1D level); gc: the confidence of each g cell.

    At theta_d = 0 every phi_d is the same direction pair, so g cannot depend on phi_d
    there; a product s(theta_d) r(phi_d) alone forces the phi_d variation of grazing
    angles onto small ones. The phi_d-free part s_0 takes what does not vary. Alternating
    exact non-negative least squares from the rank-1 fit (s_0 = 0; `start`: that fit's
    (s, r), if known), so the weighted error is never above rank-1's."""
    n_d, n_p, _ = g.shape
    M, C2 = _rows(g), _rows(gc) ** 2
    s1, r = start if start is not None else rank1(g, gc, seed)
    if not np.any(r > 0):
        return np.zeros((n_d, 3)), s1, r
    S = np.stack([np.zeros(n_d * 3), s1.ravel()], -1)       # (rows, 2): s_0, s_1
    # rank1's s is (n_d, 3) in (theta_d, channel) order, the rows here are too
    prev = float(np.sum(C2 * (M - S[:, :1] - S[:, 1:] * r[None]) ** 2))
    for _ in range(n_iter):
        cr, crr = C2 @ r, C2 @ (r * r)
        G = np.stack([np.stack([C2.sum(1), cr], -1), np.stack([cr, crr], -1)], -2)
        S, _, _ = nnqp(G + 1e-12 * np.eye(2), np.stack([(C2 * M).sum(1), (C2 * M) @ r], -1))
        num = ((C2 * (M - S[:, :1])) * S[:, 1:]).sum(0)
        den = (C2 * S[:, 1:] ** 2).sum(0)
        r = _nn_quotient(num, den, r)
        obj = float(np.sum(C2 * (M - S[:, :1] - S[:, 1:] * r[None]) ** 2))
        if prev - obj <= 1e-9 * max(obj, 1e-300):
            break
        prev = obj
    top = r.max()
    if top <= 0:
        return S[:, 0].reshape(n_d, 3), np.zeros((n_d, 3)), np.ones(n_p)
    return S[:, 0].reshape(n_d, 3), S[:, 1].reshape(n_d, 3) * top, r / top


def fade_d(g: np.ndarray, gc: np.ndarray, td: np.ndarray, seed: Seed,
           start: Optional[tuple] = None) -> tuple:
    """g(theta_d, phi_d, lambda) ~ s(theta_d, lambda) [cos^2 theta_d + sin^2 theta_d r(phi_d)],
    returned as split_d's (s_0, s_1, r): s_0 = s cos^2, s_1 = s sin^2 max(r), r scaled to max 1.

    Near the pole theta_d = 0 a smooth function of the direction pair varies with phi_d as
    sin theta_d cos(phi_d - a) to first order; reciprocity (phi_d ~ phi_d + pi) removes that
    term, so what is left fades as sin^2 theta_d. One curve s and one curve r, as many
    unknowns as the product s r, which cannot fade. Variable projection from the rank-1
    fit (`start`: its (s, r), if known): for a given r >= 0 each s(theta_d, lambda) is a
    one-unknown non-negative least squares, so the bounded solver (scipy's trust-region
    reflective, the exact Jacobian through s(r)) works on r alone; alternating the two
    converges far more slowly."""
    n_d, n_p, _ = g.shape
    M, Cw = _rows(g), _rows(gc)
    C2 = Cw ** 2
    cos2, sin2 = np.repeat(np.cos(td) ** 2, 3)[:, None], np.repeat(np.sin(td) ** 2, 3)[:, None]

    def s_of(r):                 # -> s (rows,), X (rows, p), the normal equation's D (rows,)
        X = cos2 + sin2 * r
        D = (C2 * X * X).sum(1)
        return _nn_quotient((C2 * M * X).sum(1), D, 0.0), X, D

    def residual(r):
        s, X, _ = s_of(r)
        return (Cw * (M - s[:, None] * X)).ravel()

    def jacobian(r):             # d residual[i, q] / d r[p], through s_i(r) as well
        s, X, D = s_of(r)
        live = (s > 0) & (D > 0)
        ds = np.where(live[:, None], C2 * sin2 * (M - 2.0 * s[:, None] * X)
                      / np.where(live, D, 1.0)[:, None], 0.0)          # (rows, p)
        J = -Cw[:, :, None] * X[:, :, None] * ds[:, None, :]           # (rows, q, p)
        q = np.arange(X.shape[1])
        J[:, q, q] -= Cw * (s[:, None] * sin2)
        return J.reshape(-1, X.shape[1])

    r0 = (start if start is not None else rank1(g, gc, seed))[1]
    r = least_squares(residual, r0, jac=jacobian, bounds=(0.0, np.inf),
                      method="trf", ftol=1e-6, xtol=1e-6).x
    s = s_of(r)[0][:, None]
    top = r.max()
    if top <= 0:
        return (s * cos2).reshape(n_d, 3), np.zeros((n_d, 3)), np.ones(n_p)
    return (s * cos2).reshape(n_d, 3), (s * sin2 * top).reshape(n_d, 3), r / top


CURVE_FOLDS = 3   # cross-validation folds of the choice between fade_d and split_d


def curves_d(g: np.ndarray, gc: np.ndarray, td: np.ndarray, seed: Seed) -> Curves:
    """The 1D curves of one g_d map, s_0(theta_d) + s_1(theta_d) r(phi_d) as Curves(s_0,
    s_1, r, faded), weak rows filled (fill_curves): split_d's free
    s_0 and s_1, or fade_d's, tied to one s, whichever predicts g better on the
    (theta_d, phi_d) cells it was not fitted to (CURVE_FOLDS-fold cross-validation, seeded,
    weighted by gc^2 as both fits are). The free split follows g closely where many cells
    determine each theta_d, and overfits where few do; the fade cannot overfit that way."""
    n_d, n_p, _ = g.shape
    live = np.flatnonzero((gc > 0).any(-1).ravel())
    fold = np.full(n_d * n_p, -1)
    fold[live] = np.random.default_rng(seed).permutation(len(live)) % CURVE_FOLDS
    start = rank1(g, gc, seed)      # one start for every fit (it saw all cells; only a start)
    fits = (lambda c: fade_d(g, c, td, seed, start=start),
            lambda c: split_d(g, c, seed, start=start))
    err = np.zeros(len(fits))
    for k in range(CURVE_FOLDS):
        test = (fold == k).reshape(n_d, n_p, 1)
        for m, fit in enumerate(fits):
            s0, s1, r = fit(np.where(test, 0.0, gc))
            pred = s0[:, None] + s1[:, None] * r[None, :, None]
            err[m] += np.sum(np.where(test, gc, 0.0) ** 2 * (pred - g) ** 2)
    best = int(np.argmin(err))
    return fill_curves(Curves(*fits[best](gc), faded=best == 0), gc ** 2)


def fill_curves(c: Curves, w: np.ndarray, full: float = FILL_FULL_1D) -> Curves:
    """The theta_d rows of 1D curves that their cells (weights w (n_d, n_p, 3)) barely
    determine follow their neighbours (fill_weak)."""
    n_d = len(c.a)
    w0, w1 = w.sum(1), np.einsum("dpc,p->dc", w, c.r ** 2)
    if not np.any(w0 > 0):
        return c
    return c._replace(a=fill_weak(c.a, w0, (n_d,), full * _median_live(w0)),
                      b=fill_weak(c.b, w1, (n_d,), full * _median_live(w1))
                      if np.any(w1 > 0) else c.b)


def gray_leaves(terms):
    """Colour on the weights: every leaf of the terms keeps one (gray) channel."""
    for term in terms:
        for leaf in term.leaves:
            leaf.values, leaf.space = leaf.values[..., :1].copy(), "linear"


def tree_levels(rho: np.ndarray, conf: np.ndarray, grid: Grid, opts: DecomposeOptions,
                progress: Callable[..., None]) -> dict[str, list[Basis]]:
    """Steps 4-5: {level: K Basis} from the tabular bases down to opts.levels (the
    anisotropic grid stops at 2d). progress('brdf', fraction, message) around each basis."""
    K = len(rho)
    gray = opts.color_on == "weights"
    levels = {"tabular": [Basis([], tabular=leaf) for leaf in tabular_leaves(rho, grid, gray)]}
    if opts.levels == "tabular":
        return levels
    levels["2d"], levels["1d"] = [], []
    for t in range(K):
        progress("brdf", t / K, f"factoring basis {t + 1}/{K}")
        t2, t1, _ = brdf_terms(rho[t], conf[t], grid, opts,
                               lambda f, m: progress("brdf", (t + f) / K, f"basis {t + 1}/{K}: {m}"))
        if gray:
            gray_leaves(t2 + (t1 or []))
        levels["2d"].append(Basis(t2))
        if t1 is not None:
            levels["1d"].append(Basis(t1))
        progress("brdf", (t + 1) / K, f"basis {t + 1}/{K} factored")
    if opts.levels == "2d" or not levels["1d"]:
        del levels["1d"]
    return levels
