"""Capture -> shade tree: the whole pipeline of Sections 3 and 4.4.2.

1. Reflectance matrix on ~50 subsampled columns for every texel, and full rows for
   ~100 random texels (matrix.subsample, Section 4.4.2).
2. SACLS blending weights W for every texel (Section 4.2.2), K chosen by held-out
   error when terms='auto'.
3. Full-resolution tabular basis BRDFs on the isotropic grid from the ~100 full rows,
   W fixed, with energy conservation (Sections 4.3.1, 4.4.2).
4. Each basis BRDF -> a value-constrained (diffuse-like) term and a monotone
   (specular) term (Section 4.3.2): f_l(theta_h) g_l(theta_d, phi_d, lambda)  [2D level]
5. g_l -> s_l(theta_d, lambda) r_l(phi_d)                                    [1D level]

The errors at each level are the paper's cosine-weighted RMS (Section 7) on the full
rows' original observations.
"""

from dataclasses import asdict, dataclass, replace

import numpy as np

from . import __version__
from .errors import ISTError
from .evaluate import eval_basis, eval_svbrdf, half_diff_coords, rgb_to_hsv
from .factor import acls, factor_brdf, nnqp, sacls
from .factor.energy import energy_h_step
from .factor.steps import HStats
from .grid import AnisoGrid, IsoGrid
from .pushpull import resample
from .relight import CosineRMS
from .threads import single_thread
from .tree import Basis, Leaf, ShadeTree, Term

LEVELS = ("tabular", "2d", "1d")
TERMS_ROWS = 4096       # rows used to score each K when terms='auto'
TERMS_GAIN = 0.2        # relative held-out gain one more term must bring
ENERGY_FIT = dict(tol=1e-4, max_iter=30)  # dual of the energy H-step; exact feasibility is kept
ANISO_ROWS = 16         # full rows on the 1.8M-cell anisotropic grid (memory: ~22 MB a row)
ANISO_ENERGY_FIT = dict(tol=1e-3, max_iter=8)
ISO_REFINE_MAX_ANISOTROPY = 3.0   # Ward-fit alpha ratio above which isotropic bases do not refine
BRDF_FIT = dict(tol=1e-5, max_iter=150, n_restarts=2)   # BRDF level (Section 4.3.2)


@dataclass
class Options:
    """The user's choices for the tree (decompose --help lists them)."""

    terms: object = "auto"      # int K, or 'auto' (held-out error)
    levels: str = "1d"          # deepest level: 'tabular' | '2d' | '1d'
    color_on: str = "brdf"      # 'brdf' | 'weights'
    curves: str = "rgb"         # 'rgb' | 'hsv' (1D colour curves)
    lam: float = 100.0          # sparsity, units of var(V) (Section 4.2.2)
    mu: float = 10.0            # sum-to-one, units of var(V)
    seed: int = 0
    max_terms: int = 5          # largest K tried by terms='auto'
    grid: str = "isotropic"     # 'isotropic' | 'anisotropic' (64x64 parabolic w_h map)
    normals: str = "auto"       # per-texel frames (Tree 3): 'auto' (when not planar) | 'on' | 'off'
    normal_iterations: int = 3  # Section 5 refinements after the Ward fit (0: Ward frames only)
    normal_tol: float = 0.01    # stop when one refinement lowers the error by less (relative)
    tangent_axis: str = "wide"  # Ward-fit tangent on the 'wide' or 'narrow' lobe axis
    n_columns: int = 50
    n_rows: int = 100
    conf_floor: float = 0.05    # confidence kept for push-pull-filled cells (Section 4.4.1)

    def checked(self):
        if self.terms != "auto":
            try:
                self.terms = int(self.terms)
            except (TypeError, ValueError):
                raise ISTError(f"terms must be a whole number or 'auto', got {self.terms!r}") from None
            if not 1 <= self.terms <= 12:
                raise ISTError(f"terms must be between 1 and 12, got {self.terms}")
        for name, allowed in (("levels", LEVELS), ("color_on", ("brdf", "weights")),
                              ("curves", ("rgb", "hsv")), ("grid", ("isotropic", "anisotropic")),
                              ("normals", ("auto", "on", "off")), ("tangent_axis", ("wide", "narrow"))):
            if getattr(self, name) not in allowed:
                raise ISTError(f"{name} must be one of {', '.join(allowed)}; got {getattr(self, name)!r}")
        for name in ("lam", "mu"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0:
                raise ISTError(f"{name} must be a finite number >= 0, got {v!r}")
        try:
            self.normal_iterations = int(self.normal_iterations)
        except (TypeError, ValueError):
            raise ISTError(f"normal_iterations must be a whole number, got {self.normal_iterations!r}") from None
        if not 0 <= self.normal_iterations <= 20:
            raise ISTError(f"normal_iterations must be between 0 and 20, got {self.normal_iterations}")
        tol = float(self.normal_tol)
        if not np.isfinite(tol) or not 0 <= tol < 1:
            raise ISTError(f"normal_tol must be in [0, 1), got {self.normal_tol!r}")
        if not 1 <= int(self.max_terms) <= 12:
            raise ISTError(f"max_terms must be between 1 and 12, got {self.max_terms}")
        return self


def _noop(stage, fraction, message="", objective=None):
    pass


# ---------------------------------------------------------------- step 2: weights

def _rows_for_fit(V, C, color_on):
    """The matrix SACLS factors, with every column scaled to unit RMS.

    Colour on the BRDFs: a texel's row holds every (cell, channel); on the weights:
    one row per (texel, channel), so W carries colour and H is gray. Scaling column j
    by 1/d_j leaves W of an exact factorization unchanged (V D^-1 = W (H D^-1)) but
    keeps a few bright specular columns from outweighing all the others in the least
    squares, and makes lam and mu (units of var(V)) mean the same on any capture.
    """
    if color_on == "weights":
        n, m = V.shape
        re = lambda a: a.reshape(n, m // 3, 3).transpose(0, 2, 1).reshape(n * 3, m // 3)
        V, C = re(V), re(C)
    d = np.sqrt(np.sum(C * V.astype(np.float64) ** 2, axis=0) / np.maximum(C.sum(axis=0), 1e-12))
    d = np.where(d > 0, d, 1.0)
    return (V / d).astype(np.float32), C


def choose_terms(V, C, opts, progress):
    """terms='auto' (the paper leaves the choice of K to future work): hold out 10% of the entries
    (seeded), fit K = 1..max_terms, and keep the smallest K beyond which one more term
    lowers the held-out RMS by less than TERMS_GAIN."""
    rng = np.random.default_rng(opts.seed + 1)
    if V.shape[0] > TERMS_ROWS:          # choosing K needs far fewer rows than fitting W
        rows = np.sort(rng.choice(V.shape[0], TERMS_ROWS, replace=False))
        V, C = V[rows], C[rows]
    held = (rng.random(C.shape) < 0.1) & (C > 0)
    Ct = np.where(held, 0.0, C).astype(np.float32)
    scores = {}
    for K in range(1, opts.max_terms + 1):
        fit = sacls(V, K, opts.lam, opts.mu, C=Ct, seed=opts.seed, n_restarts=2, max_iter=60)
        R = (fit.W.astype(np.float64) @ fit.H)
        d = np.where(held, (V - R) * C, 0.0)
        scores[K] = float(np.sqrt(np.sum(d * d) / max(np.count_nonzero(held), 1)))
        progress("terms", K / opts.max_terms, f"K={K}: held-out RMS {scores[K]:.4g}")
    # The smallest K after which one more term buys less than GAIN of held-out error:
    # past that point extra terms fit noise and model error, not new materials.
    K = max(scores)
    for k in range(1, max(scores)):
        if scores[k + 1] > (1.0 - TERMS_GAIN) * scores[k]:
            K = k
            break
    return K, scores


# ---------------------------------------------------------------- step 3: tabular bases

def _grid_rows(full, grid, capture):
    """Full rows on the grid: observations are resampled by push-pull (Section 4.4.1)."""
    if full.mode == "grid":
        n = full.V.shape[0]
        return full.V.reshape(n, grid.n_cells, 3), full.C.reshape(n, grid.n_cells, 3)
    from .matrix import _centre_dirs
    wi, wo = _centre_dirs(capture)
    cells = full.cells
    n = full.V.shape[0]
    f = full.V.reshape(n, -1, 3)
    c = full.C.reshape(n, -1, 3)
    tex = np.repeat(np.arange(n), len(cells))
    return resample(grid, np.tile(wi[cells], (n, 1)), np.tile(wo[cells], (n, 1)),
                    f.reshape(-1, 3), c.reshape(-1, 3), tex=tex, n_tex=n)


def tabular_bases(W_B, Vg, Cg, grid, conf_floor, color_on):
    """H for the grid with W fixed: one energy-constrained H-step per channel (Sections
    4.3.1, 4.4.2), its dual solved to ENERGY_FIT's tolerance and the result scaled to be
    exactly feasible. Returns rho (K, n_cells, 3) and its confidence."""
    n, m, _ = Vg.shape
    K = W_B.shape[1]
    ok = grid.horizon_ok()
    cols = np.nonzero(ok)[0]          # cells below the horizon stay 0 (Section 4.4.1)
    dw = grid.dw()[cols]
    Ce = np.maximum(Cg[:, cols], conf_floor)

    def h_step(Wr, Vr, Cr):
        st = HStats(K, len(cols), weighted=True)
        st.add(Wr.astype(np.float64), Vr.astype(np.float64), Cr.astype(np.float64) ** 2)
        fit_opts = ENERGY_FIT if grid.kind == "isotropic" else ANISO_ENERGY_FIT
        return energy_h_step(st.gram(), st.Bh, dw, **fit_opts)[0].T

    rho = np.zeros((K, m, 3))
    Vc = Vg[:, cols]
    if color_on == "brdf":
        for ch in range(3):          # columns of different channels do not interact
            rho[:, cols, ch] = h_step(W_B, Vc[:, :, ch], Ce[:, :, ch])
    else:                            # one gray basis, rows (texel, channel)
        stack = lambda a: a.transpose(0, 2, 1).reshape(n * 3, len(cols))
        rho[:, cols, :] = h_step(W_B, stack(Vc), stack(Ce))[:, :, None]
    # Confidence of basis t in a cell: the mean data confidence, weighted by W's use of t.
    wsum = np.abs(W_B).reshape(n, -1, K).sum(axis=1) if color_on == "weights" else np.abs(W_B)
    wn = wsum / np.maximum(wsum.sum(0, keepdims=True), 1e-12)
    conf = np.einsum("nt,nmc->tmc", wn, np.where(ok[None, :, None], Cg, 0.0))
    return rho, np.clip(conf, 0.0, 1.0)


# ---------------------------------------------------------------- steps 4-5: BRDF level

def _axes(grid):
    """Sample coordinates of each grid axis, and the axis names of a tabular leaf."""
    s = grid.shape
    c = [a.reshape(s) for a in grid.centres()]
    idx = lambda a, ax: a[tuple(slice(None) if i == ax else 0 for i in range(len(s)))]
    coords = tuple(idx(a, i) for i, a in enumerate(c))
    names = ("theta_h", "theta_d", "phi_d") if grid.kind == "isotropic" else \
        ("para_u", "para_v", "theta_d", "phi_d")
    return coords, names


def radiance_weight(grid):
    """(n_cells,) confidence factor cos(theta_i)^1.5 at the cell centres, 0 below the horizon.

    With it, the confidence-weighted least squares in f_r (Section 4.4.1) is the paper's
    cosine-weighted RMS in radiance (Section 7): (f - f')^2 (E cos_i)^2 cos_i. Without
    it, grazing cells, where f_r = pixel / (E cos_i) amplifies noise, dominate the fit.
    """
    wi, _ = grid.centre_dirs()
    return np.where(grid.horizon_ok(), np.clip(wi[:, 2], 0.0, None) ** 1.5, 0.0)


def brdf_terms(rho, conf, grid, opts):
    """One basis: (2D terms, 1D terms) from its table (Section 4.3.2)."""
    if grid.kind == "anisotropic":
        return aniso_terms(rho, conf, grid, opts), None, None
    n_h, n_d, n_p = grid.shape
    (th, td, pd), _ = _axes(grid)
    Rho = rho.reshape(n_h, n_d * n_p * 3)
    Cw = (np.maximum(conf, 0.0) * radiance_weight(grid)[:, None]).reshape(n_h, -1)
    with single_thread():   # many small solves: BLAS threads only add overhead
        bf = factor_brdf(Rho, Cw, n_terms=2, constant_term=0, monotone_terms=(1,), seed=opts.seed,
                         **BRDF_FIT)
    terms2, terms1 = [], []
    C4 = Cw.reshape(n_h, n_d, n_p, 3)
    for l, kind in ((0, "diffuse"), (1, "specular")):
        g = bf.g[l].reshape(n_d, n_p, 3)
        # How well the data determine each g cell: its weight in the 2D least squares.
        f2 = bf.f[l] ** 2
        gc = np.sqrt(np.einsum("h,hdpc->dpc", f2, C4 ** 2) / max(f2.sum(), 1e-300))
        half = [] if kind == "diffuse" else [Leaf(("theta_h",), (th,), bf.f[l][:, None], role="s_theta_h")]
        terms2.append(Term(half + [Leaf(("theta_d", "phi_d"), (td, pd), g, role="g_d")], kind))
        s, r = _rank1(g, gc, opts.seed)
        space = "linear"
        if opts.curves == "hsv":
            s, space = rgb_to_hsv(s), "hsv"
        terms1.append(Term(half + [Leaf(("theta_d",), (td,), s, space=space, role="s_theta_d"),
                                   Leaf(("phi_d",), (pd,), r[:, None], role="r_phi_d")], kind))
    return terms2, terms1, bf


def aniso_terms(rho, conf, grid, opts, n_iter=60):
    """Anisotropic basis -> 2D terms (Section 4.3.2, stopping at the 2D maps):
    rho(w_h, w_d) ~ g_0(w_d) + f_1(w_h) g_1(w_d), f_1 a 64x64 parabolic map of w_h.

    The value constraint (f_0 = 1) is built in; alternating exact non-negative least
    squares, so the weighted objective never increases.
    """
    n_u, n_v, n_d, n_p = grid.shape
    (pu, pv, td, pd), _ = _axes(grid)
    R = rho.reshape(n_u * n_v, -1)
    C2 = ((np.maximum(conf, 0.0) * radiance_weight(grid)[:, None]).reshape(n_u * n_v, -1)) ** 2
    f = np.where(C2.sum(1) > 0, 1.0, 0.0) * np.linspace(1.0, 0.0, n_u * n_v)   # any start
    prev = np.inf
    for _ in range(n_iter):
        # g step: per column, 2 unknowns (g_0, g_1) with design [1, f].
        G = np.stack([np.stack([C2.sum(0), C2.T @ f], -1),
                      np.stack([C2.T @ f, C2.T @ (f * f)], -1)], -2)
        B = np.stack([(C2 * R).sum(0), (C2 * R).T @ f], -1)
        g, _, _ = nnqp(G + 1e-12 * np.eye(2), B)
        # f step: per row, one unknown.
        num = ((C2 * (R - g[:, 0][None, :])) * g[:, 1][None, :]).sum(1)
        den = (C2 * g[:, 1][None, :] ** 2).sum(1)
        f = np.where(den > 0, np.maximum(num, 0.0) / np.where(den > 0, den, 1.0), 0.0)
        obj = float((C2 * (R - g[:, 0][None, :] - f[:, None] * g[:, 1][None, :]) ** 2).sum())
        if prev - obj <= 1e-7 * max(obj, 1e-300):
            break
        prev = obj
    top = f.max()
    if top > 0:
        f, g[:, 1] = f / top, g[:, 1] * top
    gd = lambda col: col.reshape(n_d, n_p, 3)
    return [Term([Leaf(("theta_d", "phi_d"), (td, pd), gd(g[:, 0]), role="g_d")], "diffuse"),
            Term([Leaf(("para_u", "para_v"), (pu, pv), f.reshape(n_u, n_v, 1), role="f_h"),
                  Leaf(("theta_d", "phi_d"), (td, pd), gd(g[:, 1]), role="g_d")], "specular")]


def _rank1(g, gc, seed):
    """g(theta_d, phi_d, lambda) ~ s(theta_d, lambda) r(phi_d), r scaled to max 1 (1D level)."""
    n_d, n_p, _ = g.shape
    M = g.transpose(0, 2, 1).reshape(n_d * 3, n_p)
    Cm = gc.transpose(0, 2, 1).reshape(n_d * 3, n_p)
    if not np.any((M > 0) & (Cm > 0)):
        return np.zeros((n_d, 3)), np.ones(n_p)
    fit = acls(M, 1, C=Cm.astype(np.float32), seed=seed, n_restarts=1, tol=1e-8)
    r = fit.H[0]
    s = fit.W[:, 0].astype(np.float64).reshape(n_d, 3)
    top = r.max()
    if top <= 0:
        return np.zeros((n_d, 3)), np.ones(n_p)
    return s * top, r / top


# ---------------------------------------------------------------- energy and errors

def basis_energy(basis, grid, use_tabular=False):
    """(3,) sum_c rho_c dw_c per channel at the grid's cell centres (Section 4.3.1)."""
    wi, wo = grid.centre_dirs()
    rho = eval_basis(basis, half_diff_coords(wi, wo), use_tabular=use_tabular)
    w = grid.dw() * grid.horizon_ok()
    return np.einsum("c,cl->l", w, np.broadcast_to(rho, (len(w), 3)))


def _scale_leaf(leaf, s):
    """Divide the function a leaf stands for by s (HSV: only V scales)."""
    if leaf.space == "hsv":
        leaf.values[..., 2] /= np.float32(s)
    else:
        leaf.values /= np.float32(s)


def conserve_energy(levels, weights, grid):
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


def grid_level_errors(levels, weights, capture, full, grid, Vg, Cg):
    """Grid mode: cosine-weighted RMS of each level on the full rows' resampled cells with
    confidence > 0.5 (E = 1), since the rows' raw samples are not kept."""
    wi, wo = grid.centre_dirs()
    cos_i = np.clip(wi[:, 2], 0.0, None)
    tex = full.texels[:, 0].astype(np.int64) * capture.width + full.texels[:, 1]
    out = {}
    for lv, bases in levels.items():
        tree = ShadeTree(weights=weights, bases=bases, level=lv)
        acc = CosineRMS()
        for b in range(len(tex)):
            ok = Cg[b] > 0.5
            cells = np.nonzero(ok.any(axis=1))[0]
            pred = eval_svbrdf(tree, wi[cells], wo[cells], np.full(len(cells), tex[b]),
                               use_tabular=(lv == "tabular"))
            c = cos_i[cells, None]
            acc.add(Vg[b, cells] * c, pred * c, cos_i[cells], ok[cells])
        out[lv] = {"rms": acc.rms, "relative": acc.relative, "on": "grid cells, confidence > 0.5"}
    return out


def level_errors(levels, weights, capture, full):
    """Cosine-weighted RMS (Section 7) of each level on the full rows' observations."""
    from .matrix import _centre_dirs
    wi, wo = _centre_dirs(capture)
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
    for lv, bases in levels.items():
        tree = ShadeTree(weights=weights, bases=bases, level=lv)
        pred = eval_svbrdf(tree, wi_r, wo_r, np.repeat(tex, nc), use_tabular=(lv == "tabular"))
        acc = CosineRMS()
        acc.add(orig, pred * scale, np.tile(cos_i, n), valid)
        out[lv] = {"rms": acc.rms, "relative": acc.relative}
    return out


# ---------------------------------------------------------------- the pipeline

def texel_frames(capture, progress, tangent_axis="wide"):
    """Per-texel normal and tangent maps (H, W, 3) from a Ward + Lambert fit with the
    frame free (Section 5, step 1); +z and +x outside the mask.  Also returns the
    gray observations the refinement (step 3) uses."""
    from .normals.fit import fit_ward
    from .normals.refine import Observations
    from .normals.samples import gather_samples
    progress("normals", 0.0, "reading the samples of every texel")
    samples = gather_samples(capture)
    fit = fit_ward(samples, tangent_axis=tangent_axis,
                   progress=lambda d, t: progress("normals", d / max(t, 1), f"Ward fit {d}/{t}"))
    obs = Observations.from_samples(samples, anisotropy=fit.anisotropy)
    del samples
    n, t = fit.maps()
    bad = np.linalg.norm(n, axis=-1) < 0.5
    n[bad], t[bad] = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)
    progress("normals", 1.0, f"frames for {int((~bad).sum())} texels")
    return n.astype(np.float32), t.astype(np.float32), obs


def _weight_maps(sub, fit, K, capture, color_on):
    H, W = capture.height, capture.width
    weights = np.zeros((K, H * W, 3 if color_on == "weights" else 1), np.float32)
    flat = sub.texels[:, 0].astype(np.int64) * W + sub.texels[:, 1]
    if color_on == "brdf":
        weights[:, flat, 0] = fit.W.T
    else:
        weights[:, flat, :] = fit.W.reshape(-1, 3, K).transpose(2, 0, 1)
    return weights.reshape(K, H, W, -1)


@dataclass
class _Factored:
    """One pass of steps 1-3 in given frames: the matrices, SACLS and the tabular bases."""

    sub: object
    full: object
    fit: object
    K: int
    scores: object
    Vg: np.ndarray
    Cg: np.ndarray
    levels: dict            # level -> K Basis (tabular, 2d, 1d down to opts.levels)
    weights: np.ndarray     # (K, H, W, C) weight maps, energy moved in (Section 4.3.1)


def _levels(rho, conf, grid, opts, progress):
    """Steps 4-5: the tabular bases and, below them, their 2D and 1D factors."""
    K = len(rho)
    gray = opts.color_on == "weights"
    levels = {"tabular": [Basis([], tabular=leaf) for leaf in _tabular_leaves(rho, grid, gray)]}
    if opts.levels != "tabular":
        levels["2d"], levels["1d"] = [], []
        for t in range(K):
            t2, t1, _ = brdf_terms(rho[t], conf[t], grid, opts)
            for term in t2 + (t1 or []):
                for leaf in term.leaves:
                    if gray:
                        leaf.values, leaf.space = leaf.values[..., :1].copy(), "linear"
            levels["2d"].append(Basis(t2))
            if t1 is not None:
                levels["1d"].append(Basis(t1))
            progress("brdf", (t + 1) / K, f"basis {t + 1}/{K} factored")
        if opts.levels == "2d" or not levels["1d"]:
            del levels["1d"]
    return levels


def _factor(capture, opts, grid, n_rows, normals, tangents, progress, K=None):
    """Steps 1-3: matrix in the frames (grid mode when given), W by SACLS, tabular rho."""
    from .matrix import subsample
    use_frames = normals is not None
    progress("matrix", 0.0, f"reading {capture.n_images} images")
    sub, full = subsample(capture, n_columns=opts.n_columns, n_rows=n_rows, seed=opts.seed,
                          mode="grid" if use_frames else "auto", grid=grid if use_frames else None,
                          normals=normals, tangents=tangents, progress=lambda d, t: progress("matrix", d / t, f"image {d}/{t}"))
    Vf, Cf = _rows_for_fit(sub.V, sub.C, opts.color_on)
    scores = None
    if K is None and opts.terms == "auto":
        K, scores = choose_terms(Vf, Cf, opts, progress)
    elif K is None:
        K = opts.terms
    progress("weights", 0.0, f"SACLS with K={K}")
    # Full confidence everywhere: the unweighted solver (one shared Gram) is exact and faster.
    fit = sacls(Vf, K, opts.lam, opts.mu, C=None if Cf.min() >= 1 else Cf, seed=opts.seed)
    progress("weights", 1.0, f"SACLS: {fit.n_iter} iterations", fit.objective[-1])

    # W at the full rows' texels; tabular BRDFs from those rows (Section 4.4.2).
    index = {rc: i for i, rc in enumerate(map(tuple, sub.texels.tolist()))}
    rows_B = np.array([index[rc] for rc in map(tuple, full.texels.tolist())])
    if opts.color_on == "brdf":
        W_B = fit.W[rows_B]
    else:
        W_B = fit.W.reshape(-1, 3, K)[rows_B].reshape(-1, K)
    progress("basis", 0.0, "resampling the full rows onto the grid")
    Vg, Cg = _grid_rows(full, grid, capture)
    rho, conf = tabular_bases(W_B, Vg, Cg, grid, opts.conf_floor, opts.color_on)
    progress("basis", 1.0, f"{K} tabular basis BRDFs on a {'x'.join(map(str, grid.shape))} grid")
    levels = _levels(rho, conf, grid, opts, progress)
    weights = _weight_maps(sub, fit, K, capture, opts.color_on)
    conserve_energy(levels, weights, grid)
    return _Factored(sub, full, fit, K, scores, Vg, Cg, levels, weights)


def _tabular_leaves(rho, grid, gray):
    axes_c, axes_n = _axes(grid)
    return [Leaf(axes_n, axes_c, r.reshape(*grid.shape, 3)[..., :1 if gray else 3], role="tabular")
            for r in rho]


def alternate(capture, opts, grid, n_rows, normals, tangents, obs, progress):
    """Section 5, steps 2-3 repeated: factor in the current frames, refine every texel's
    normal (and, on the anisotropic grid, tangent) against the factored bases
    (normals/refine.py), factor again, until the error falls by less than
    opts.normal_tol (relative) or after opts.normal_iterations refinements.

    The error is refine.rms: the gray residual of every texel's observations predicted
    by the tabular tree in its frames.  The state with the lowest error is kept.
    Returns (factored, normals, tangents, record for tree.errors['normals']).
    """
    from .normals import refine
    from .normals import ward as WD
    H, W = capture.height, capture.width
    idx = obs.index
    B = WD.frames_from(normals.reshape(-1, 3)[idx], tangents.reshape(-1, 3)[idx])
    n_angles = 3 if grid.kind == "anisotropic" else 2
    # isotropic bases cannot explain an anisotropic lobe: those texels keep the Ward frame
    free = np.ones(len(idx), bool) if n_angles == 3 else obs.anisotropy < ISO_REFINE_MAX_ANISOTROPY

    def score(f, B):
        lv = opts.levels
        model = refine.GrayModel(f.levels[lv], f.weights, idx, use_tabular=lv == "tabular",
                                 grid_leaf=f.levels["tabular"][0].tabular)
        return model, refine.rms(refine.costs(model, obs, B), obs)

    def to_maps(B):
        n, t = normals.copy().reshape(-1, 3), tangents.copy().reshape(-1, 3)
        n[idx], t[idx] = B[..., 2], B[..., 0]
        return n.reshape(H, W, 3).astype(np.float32), t.reshape(H, W, 3).astype(np.float32)

    f = _factor(capture, opts, grid, n_rows, normals, tangents, progress)
    model, err = score(f, B)
    trace, refined = [err], []
    best = (err, 0, f, normals, tangents)
    msg = lambda: "error trace " + " -> ".join(f"{e:.5g}" for e in trace)
    progress("normals", 0.0, f"alternation: {msg()}")
    n = 0
    for n in range(1, int(opts.normal_iterations) + 1):
        quiet = lambda stage, frac, message="", objective=None: progress(
            "normals", (n - 1 + 0.5 * (stage != "normals") + 0.5 * frac * (stage == "normals"))
            / opts.normal_iterations, f"iteration {n}: {stage} {message}"[:80], objective)
        B, c1 = refine.refine_subset(model, obs, B, free, n_angles=n_angles,
                                     progress=lambda d, t: quiet("normals", d / t, f"refine {d}/{t}"))
        refined.append(refine.rms(c1, obs))
        normals_n, tangents_n = to_maps(B)
        f = _factor(capture, opts, grid, n_rows, normals_n, tangents_n, quiet, K=f.K)
        model, err = score(f, B)
        trace.append(err)
        progress("normals", n / opts.normal_iterations, f"iteration {n}: {msg()}")
        if err < best[0]:
            best = (err, n, f, normals_n, tangents_n)
        if err > (1.0 - opts.normal_tol) * trace[-2]:
            break
    _, kept, f, normals, tangents = best
    record = {"iterations": n, "trace": trace, "refined": refined, "kept": kept, "init": "ward",
              "tol": opts.normal_tol, "angles": n_angles, "refined_texels": int(free.sum()),
              "error": f"gray RMS of I = pixel / E over confident samples, {opts.levels} level of "
                       "the tree in the texel frames"}
    return f, normals, tangents, record


def decompose(capture, opts=None, progress=None, capture_hash=None):
    """Decompose a loaded Capture into a ShadeTree (levels down to opts.levels)."""
    opts = replace(opts or Options()).checked()      # a copy: the caller's options stay as given
    use_frames = opts.normals == "on" or (opts.normals == "auto" and not capture.planar)
    if not capture.planar and not use_frames:
        raise ISTError(f"{capture.path}: the sample is not planar ({capture.layout} layout), so every "
                       "texel needs its own normal: use --normals auto or on")
    progress = progress or _noop
    aniso = opts.grid == "anisotropic"
    grid = AnisoGrid() if aniso else IsoGrid()
    if aniso and opts.levels == "1d":
        opts.levels = "2d"               # anisotropic trees stop at the 2D maps (Section 3)
    n_rows = min(opts.n_rows, ANISO_ROWS) if aniso else opts.n_rows
    normals = tangents = normal_record = None
    if use_frames:
        normals, tangents, obs = texel_frames(capture, progress, opts.tangent_axis)
        f, normals, tangents, normal_record = alternate(capture, opts, grid, n_rows, normals,
                                                        tangents, obs, progress)
        del obs
    else:
        f = _factor(capture, opts, grid, n_rows, None, None, progress)
    sub, full, fit, K, scores = f.sub, f.full, f.fit, f.K, f.scores
    Vg, Cg = f.Vg, f.Cg

    levels, weights = f.levels, f.weights
    progress("errors", 0.0, "errors at each level")
    if full.mode == "observations":
        errors = level_errors(levels, weights, capture, full)
    else:
        errors = grid_level_errors(levels, weights, capture, full, grid, Vg, Cg)

    bases = levels[opts.levels]
    for b, tb in zip(bases, levels["tabular"]):
        b.tabular = tb.tabular          # kept for reports and re-factoring
    tree = ShadeTree(weights=weights, bases=bases, level=opts.levels, mask=capture.mask.copy(),
                     size_m=capture.size_m, normals=normals, tangents=tangents)
    tree.errors = {"levels": errors, "sacls_rms": fit.rms, "terms_scores": scores,
                   "error_rows": int(full.V.shape[0])}
    if normal_record is not None:
        tree.errors["normals"] = normal_record
    tree.options = {**asdict(opts), "terms": K, "terms_requested": opts.terms,
                    "grid": grid.to_dict(), "matrix_mode": sub.mode}
    tree.provenance = {"software": f"inverse-shade-trees {__version__}", "capture": str(capture.path),
                       "capture_hash": capture_hash, "n_images": capture.n_images,
                       "texels": [capture.height, capture.width]}
    progress("errors", 1.0, "done")
    return tree
