"""Push-pull resampling of scattered reflectance samples onto a regular grid.

Lawrence et al. 2006, Section 4.4.1: "we use the push-pull algorithm [Gortler et al.
1996] with a Gaussian kernel to reconstruct V from scattered data.  We associate a
confidence with each matrix cell that is proportional to its total weight at the
top-level of the reconstruction pyramid.  The confidence of cells that correspond to
incident or reflected directions below the horizon are set to zero."

All steps are vectorized over a leading texel axis T and a trailing channel axis (RGB),
on an N-dimensional grid (3-D isotropic, 4-D anisotropic, see grid.py):

0. **Pre-weighting** (`resample`): each cell is estimated twice, from g = f_r cos^2(theta_d)
   (then divided by cos^2(theta_d) of the cell centre, exact: theta_d is a grid axis)
   and from f_r itself; the cell keeps the one whose slope fit (step 1) has the smaller
   weighted residual, i.e. the locally more linear one (ties: g).  cos^2(theta_d) =
   cos_i cos_o at the specular configuration, the 1 / (4 cos_i cos_o) of microfacet
   models: toward grazing theta_d a specular f_r grows by ~10% per degree, its g by ~1%,
   while a Lambertian f_r is flat and its g is not.
1. **Splat** (`splat`): every sample at fractional cell coordinate x (cell centres at
   integers) adds weight w = c * exp(-|k - x|^2 / (2 sigma^2)) to the cells k within
   `radius` cells of round(x) on every axis (c: the sample's own confidence, 0 for
   saturated pixels).  sigma is in *cell units*, so on the warped theta_h axis the kernel
   is narrow (in radians) near the specular peak and wide in the smooth tail.  Periodic
   axes (phi_d) wrap; other axes drop taps outside the grid.  The cell value (order 1) is
   the w-weighted mean of v_s - b . (x_s - k): the samples moved to the centre along a
   slope b, fitted by Gaussian-weighted (sigma_slope = 1 cell) least squares over a wider
   ball of offsets (|o| <= radius_slope = 2.5 cells).  With about one sample per cell the
   kernel alone cannot fit a slope; the ball can, and the slope removes the first-order
   error of moving a sample up to half a cell (order 0: the plain weighted mean of g).
2. **Push** (`push_pull`): level r+1 halves every axis; each coarse cell sums the clamped
   weights min(w, 1) of its (up to 2^D) children and their weighted mean value.
3. **Pull**: from the coarsest level down, a cell keeps its own value in proportion to
   its clamped weight and takes the rest from the coarser level interpolated (separable
   linear) at its centre: v_r = w v_r + (1 - w) up(v_{r+1}), w = min(w_r, 1).  At the
   finest level w = min(1, W / w_own), w_own = 0.5 w_full: a first-order estimate from
   that much weight beats a blend with the zeroth-order coarser value.

**Confidence.**  The output level is the top of the reconstruction pyramid; a cell's
confidence is its accumulated splat weight there divided by `w_full` and clipped:
conf = min(1, W / w_full), 0 below the horizon.  One exact sample at the cell centre, or
a few nearby ones, make a cell fully trusted; a cell filled only by the pull has small or
zero confidence: missing data for the confidence-weighted ACLS (Eq. 7).

**Measured accuracy** (tests/test_pushpull.py; 4,000 scattered samples, 45% near the
mirror direction, paper grid 100 x 30 x 15, 5,527 cells with conf > 0.5): relative RMS
against the analytic BRDF at the cell centres over *all* confident cells 0.74% (metallic
GGX alpha 0.2 + Lambert), 1.1% (dielectric GGX alpha 0.45 + Lambert), 0.80% (dielectric
GGX alpha 0.2 + Lambert), 0.23% (Lambert); the plain Gaussian local-linear splat with
Gortler's pull gave 6.2%, 6.8%, 11.9%, 0%.  The error left is in a few grazing cells
(theta_d ~ 80 deg, the sampling limit) whose value rests on one or two samples.
"""

from functools import lru_cache

import numpy as np


def tap_offsets(ndim, radius, r2max=None):
    """Integer offsets in [-radius, radius]^ndim, optionally only those with |o|^2 <= r2max."""
    r = np.arange(-radius, radius + 1)
    grids = np.meshgrid(*([r] * ndim), indexing="ij")
    offs = np.stack([g.ravel() for g in grids], axis=-1)  # (taps, ndim)
    if r2max is not None:
        offs = offs[np.sum(offs * offs, axis=1) <= r2max]
    return offs


def preweight(wi, wo):
    """cos^2(theta_d) of direction pairs (..., 3): (1 + wi.wo) / 2 (cos theta_d = |wi + wo| / 2)."""
    wi = np.asarray(wi, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    return np.clip(0.5 * (1.0 + np.sum(wi * wo, axis=-1)), 0.0, 1.0)


@lru_cache(maxsize=8)
def _centre_cache(grid):
    pw = np.cos(np.asarray(grid.centres()[-2], dtype=np.float64)) ** 2   # the theta_d axis
    hz = np.asarray(grid.horizon_ok(), dtype=bool)
    pw.setflags(write=False)
    hz.setflags(write=False)
    return pw, hz


def centre_preweight(grid):
    """(n_cells,) cos^2(theta_d) at the cell centres of an IsoGrid / AnisoGrid (cached)."""
    return _centre_cache(grid)[0]


def horizon_ok(grid):
    """grid.horizon_ok(), cached per grid (read-only)."""
    return _centre_cache(grid)[1]


def _spd_solve(A, B):
    """Solve A X = B for a batch of small SPD matrices A (U, d, d), B (U, d, k):
    Cholesky unrolled over d and vectorized over U (far faster than batched LAPACK)."""
    d = A.shape[1]
    L = np.zeros_like(A)
    for j in range(d):
        s = A[:, j, j] - np.sum(L[:, j, :j] ** 2, axis=1)
        L[:, j, j] = np.sqrt(np.maximum(s, 1e-300))
        for i in range(j + 1, d):
            L[:, i, j] = (A[:, i, j] - np.sum(L[:, i, :j] * L[:, j, :j], axis=1)) / L[:, j, j]
    Y = np.empty_like(B)
    for i in range(d):                            # L Y = B
        Y[:, i] = (B[:, i] - np.einsum("uj,ujk->uk", L[:, i, :i], Y[:, :i])) / L[:, i, i, None]
    X = np.empty_like(B)
    for i in range(d - 1, -1, -1):                # L^T X = Y
        r = Y[:, i] - np.einsum("uj,ujk->uk", L[:, i + 1:, i], X[:, i + 1:])
        X[:, i] = r / L[:, i, i, None]
    return X


def _taps_in_grid(base, off, shape, periodic):
    """Tap cells base + off (N, D), periodic axes wrapped, and the indices of the samples
    whose tap lies inside the grid on the other axes."""
    k = base + off
    ok = np.ones(len(k), dtype=bool)
    for a in range(len(shape)):
        if periodic[a]:
            k[:, a] %= shape[a]
        else:
            ok &= (k[:, a] >= 0) & (k[:, a] < shape[a])
    return k, np.nonzero(ok)[0]


def _pairs(x, t, shape, periodic, offs, n_cells, strides):
    """(target flat index, x - k, source sample, offset index) of every in-grid tap."""
    base = np.rint(x).astype(np.int64)
    tg, dxs, src, oid = [], [], [], []
    for j, off in enumerate(offs):
        k, idx = _taps_in_grid(base, off, shape, periodic)
        tg.append(t[idx] * n_cells + k[idx] @ strides)
        dxs.append(x[idx] - (base[idx] + off))
        src.append(idx)
        oid.append(np.full(len(idx), j, dtype=np.int32))
    return (np.concatenate(tg), np.concatenate(dxs), np.concatenate(src), np.concatenate(oid))


def splat(coords, values, weights, shape, periodic, tex=None, n_tex=1, sigma=0.5,
          radius=1, order=1, ridge=1e-3, sigma_slope=1.0, radius_slope=2.5, resid=False):
    """Gaussian splat of scattered samples onto the finest grid level.

    coords (N, D) fractional cell coordinates; values, weights (N, C); tex (N,) texel
    index in [0, n_tex) (None: all samples belong to texel 0).  Returns (W, V), each
    (n_tex, n_cells, C) float32: the accumulated kernel weight and the cell's value.

    order 0: V = sum(w f) / sum(w), the Gaussian-weighted mean (Gortler et al.).
    order 1: V = sum(w (f - b.(x - k))) / sum(w), b the slope of a Gaussian-weighted
    (sigma_slope) linear least-squares fit over the offsets |o| <= radius_slope (a ball;
    ridge `ridge` in cells^2 on the weighted covariance).  A linear function is then
    reproduced exactly from samples on one side of the centre; a lone sample (b = 0)
    gives its own value.  W is the kernel weight in both cases.  resid (order 1): also
    return the slope fit's weighted residual variance per cell (the model choice of
    `resample`).
    """
    shape = tuple(int(s) for s in shape)
    n_cells = int(np.prod(shape))
    nch = np.shape(values)[1]
    cells, Wc, Vc, Rc = _splat_cells(coords, values, weights, shape, periodic, tex, sigma, radius,
                                     order, ridge, sigma_slope, radius_slope, resid)
    out = []
    for a in (Wc, Vc) + ((Rc,) if resid else ()):
        full = np.zeros((n_tex * n_cells, nch), dtype=np.float32)
        full[cells] = a
        out.append(full.reshape(n_tex, n_cells, nch))
    return tuple(out)


def _splat_cells(coords, values, weights, shape, periodic, tex, sigma, radius, order, ridge,
                 sigma_slope, radius_slope, resid):
    """splat on the cells it touches: (flat cell index (U,), W, V, residual or None)."""
    coords = np.asarray(coords, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    n, ndim = coords.shape
    nch = values.shape[1]
    shape = tuple(int(s) for s in shape)
    n_cells = int(np.prod(shape))
    strides = np.array([int(np.prod(shape[a + 1:])) for a in range(ndim)], dtype=np.int64)
    tex = np.zeros(n, dtype=np.int64) if tex is None else np.asarray(tex, dtype=np.int64)
    keep = np.all(np.isfinite(coords), axis=1) & np.any(weights > 0, axis=1)
    x, v, w, t = coords[keep], values[keep], weights[keep], tex[keep]
    empty = (np.zeros(0, np.int64), np.zeros((0, nch), np.float32), np.zeros((0, nch), np.float32),
             np.zeros((0, nch), np.float32) if resid else None)
    if len(x) == 0:
        return empty
    offs, narrow_off = _splat_offsets(ndim, radius, radius_slope, order)
    tg, dx, src, oid = _pairs(x, t, shape, periodic, offs, n_cells, strides)
    if len(tg) == 0:
        return empty
    d2 = np.sum(dx * dx, axis=1)
    nm = narrow_off[oid]
    uniq, inv_n = np.unique(tg[nm], return_inverse=True)
    U = len(uniq)
    W = np.zeros((U, nch), dtype=np.float32)
    V = np.zeros((U, nch), dtype=np.float32)
    Rv = np.zeros((U, nch), dtype=np.float32) if resid else None
    gn = np.exp(-d2[nm] / (2.0 * sigma * sigma))
    dxn, srcn = dx[nm], src[nm]
    if order >= 1:
        # wide pairs whose target is a cell with kernel weight (only those need a slope)
        pos = np.minimum(np.searchsorted(uniq, tg), U - 1)
        hit = uniq[pos] == tg
        inv_w, dxw, srcw = pos[hit], dx[hit], src[hit]
        gw = np.exp(-d2[hit] / (2.0 * sigma_slope * sigma_slope))
        del pos, hit
    del tg, dx, src, oid, d2, nm
    shared = bool(np.all(w == w[:, :1]))          # same weights in every channel
    groups = [list(range(nch))] if shared else [[c] for c in range(nch)]
    for chans in groups:
        wc = w[:, chans[0]]
        fv = v[:, chans]                          # (n, k)
        wn = gn * wc[srcn]
        s0 = np.bincount(inv_n, weights=wn, minlength=U)
        nf = np.stack([np.bincount(inv_n, weights=wn * fv[srcn, j], minlength=U)
                       for j in range(len(chans))], axis=1)
        if order >= 1:
            slope, rv = _local_slope(inv_w, dxw, gw * wc[srcw], fv[srcw], U, ridge, resid)
            if resid:
                for j, c in enumerate(chans):
                    Rv[:, c] = rv[:, j]
            n1 = np.stack([np.bincount(inv_n, weights=wn * dxn[:, a], minlength=U)
                           for a in range(ndim)], axis=1)
            nf = nf - np.einsum("ua,uak->uk", n1, slope)
        est = np.where(s0[:, None] > 0, nf / np.where(s0 > 0, s0, 1)[:, None], 0.0)
        for j, c in enumerate(chans):
            W[:, c] = s0
            V[:, c] = est[:, j]
    return uniq, W, V, Rv


def _splat_offsets(ndim, radius, radius_slope, order):
    """The tap offsets of a splat and which of them are narrow (within `radius` on every
    axis, the Gaussian's own taps); order >= 1 adds the wider taps, within radius_slope
    (Euclidean), that only the local slope fit sees."""
    if order >= 1:
        offs = tap_offsets(ndim, max(radius, int(radius_slope)))
        narrow_off = np.all(np.abs(offs) <= radius, axis=1)
        offs = offs[narrow_off | (np.sum(offs * offs, axis=1) <= radius_slope ** 2)]
        narrow_off = np.all(np.abs(offs) <= radius, axis=1)
    else:
        offs = tap_offsets(ndim, radius)
        narrow_off = np.ones(len(offs), dtype=bool)
    return offs, narrow_off


def _local_slope(inv_w, dxw, ww, fw, U, ridge, resid):
    """The order-1 step on the wide pairs: per target cell u (inv_w), the weighted (ww)
    least-squares slope of the values fw (pairs, k) against the offsets dxw (pairs, D),
    from the weighted covariances plus `ridge` on the diagonal. Returns the slope
    (U, D, k) and, when resid, the weighted residual variance of that fit (U, k)."""
    ndim, k = dxw.shape[1], fw.shape[1]
    S0 = np.bincount(inv_w, weights=ww, minlength=U)
    S0 = np.where(S0 > 0, S0, 1.0)
    mx = np.stack([np.bincount(inv_w, weights=ww * dxw[:, a], minlength=U)
                   for a in range(ndim)], axis=1) / S0[:, None]
    mf = np.stack([np.bincount(inv_w, weights=ww * fw[:, j], minlength=U)
                   for j in range(k)], axis=1) / S0[:, None]
    Cxx = np.empty((U, ndim, ndim))
    Cxf = np.empty((U, ndim, k))
    for a in range(ndim):
        for b in range(a, ndim):
            Cxx[:, a, b] = Cxx[:, b, a] = (
                np.bincount(inv_w, weights=ww * dxw[:, a] * dxw[:, b], minlength=U)
                / S0 - mx[:, a] * mx[:, b])
        Cxx[:, a, a] += ridge
        for j in range(k):
            Cxf[:, a, j] = (np.bincount(inv_w, weights=ww * dxw[:, a] * fw[:, j],
                                        minlength=U) / S0 - mx[:, a] * mf[:, j])
    slope = _spd_solve(Cxx, Cxf)         # (U, ndim, k)
    if not resid:
        return slope, None
    rv = np.empty((U, k))
    for j in range(k):
        cff = (np.bincount(inv_w, weights=ww * fw[:, j] ** 2, minlength=U) / S0
               - mf[:, j] ** 2)
        rv[:, j] = np.maximum(cff - np.sum(slope[:, :, j] * Cxf[:, :, j], axis=1), 0)
    return slope, rv


class KeptTaps:
    """The taps of splat_into that land on kept cells, listed by base cell; made once for
    a stream of splat_into calls onto the same cells (matrix.py: every image of a block).

    A sample at x has the base cell round(x) and the taps round(x) + o, |o| <= radius on
    every axis (tap_offsets order).  Base cells are indexed on `shape` padded by `radius`
    on the non-periodic axes (a base further out has no tap in the grid) and wrapped on
    the periodic ones; base cell b holds entries start[b]:start[b + 1], in tap order: the
    tap index, the accumulator column and the (wrapped) tap cell of each kept tap.
    """

    def __init__(self, cells, shape, periodic, radius=1):
        self.shape = tuple(int(s) for s in shape)
        self.periodic = tuple(bool(p) for p in periodic)
        self.radius = int(radius)
        D = len(self.shape)
        self.pad = np.array([0 if self.periodic[a] else self.radius for a in range(D)])
        self.padded = tuple(int(s) for s in np.array(self.shape) + 2 * self.pad)
        self.cells = cells = np.asarray(cells)
        flat = np.nonzero(cells >= 0)[0]
        kept = np.stack(np.unravel_index(flat, self.shape), axis=1).astype(np.int64)
        base, tap = [], []
        for t, off in enumerate(tap_offsets(D, self.radius)):
            b = kept - off + self.pad              # the base cells whose tap `off` is kept
            for a in range(D):
                if self.periodic[a]:
                    b[:, a] %= self.shape[a]
            base.append(np.ravel_multi_index(tuple(b.T), self.padded))
            tap.append(np.full(len(b), t, dtype=np.int16))
        base, tap = np.concatenate(base), np.concatenate(tap)
        order = np.argsort(base, kind="stable")    # by base cell, in tap order within
        n_taps = len(tap_offsets(D, self.radius))
        self.tap = tap[order]
        self.col = np.tile(cells[flat], n_taps)[order].astype(np.int64)
        self.cell = np.tile(kept, (n_taps, 1))[order]
        counts = np.bincount(base, minlength=int(np.prod(self.padded)))
        self.start = np.concatenate([[0], np.cumsum(counts)])

    def pairs(self, coords):
        """(sample, tap, column, tap cell) of every tap of coords (N, D) on a kept cell,
        tap by tap and in sample order within a tap (splat_into's order of addition)."""
        n = len(coords)
        ok = np.ones(n, dtype=bool)
        odd = np.zeros(n, dtype=bool)
        flat = np.zeros(n, dtype=np.int64)
        for a, size in enumerate(self.padded):
            x = coords[:, a]
            k = np.rint(x).astype(np.int64)
            if self.periodic[a]:
                odd |= ~(np.abs(x) < 2.0 ** 52)    # non-finite or huge: checked tap by tap
                k %= size
            else:                                  # out of range (or not finite): no tap
                k += self.pad[a]
                ok &= (k >= 0) & (k < size)
                np.clip(k, 0, size - 1, out=k)
            flat *= size
            flat += k
        ok &= ~odd
        j = np.nonzero(ok)[0]
        first, stop = self.start[flat[j]], self.start[flat[j] + 1]
        cnt = stop - first
        e = np.arange(int(cnt.sum())) + np.repeat(first - (np.cumsum(cnt) - cnt), cnt)
        parts = [(np.repeat(j, cnt), self.tap[e], self.col[e], self.cell[e])]
        if odd.any():
            parts.append(self._each_tap(coords, np.nonzero(odd)[0]))
        j, tap, col, cell = (np.concatenate(p) for p in zip(*parts))
        order = np.lexsort((j, tap))
        return j[order], tap[order], col[order], cell[order]

    def _each_tap(self, coords, idx):
        """pairs() of the samples idx, trying every tap (splat_into's loop before the
        lookup; for the samples the lookup cannot place)."""
        base = np.rint(coords[idx]).astype(np.int64)
        strides = np.array([int(np.prod(self.shape[a + 1:])) for a in range(len(self.shape))])
        out = []
        for t, off in enumerate(tap_offsets(len(self.shape), self.radius)):
            k, inside = _taps_in_grid(base, off, self.shape, self.periodic)
            col = self.cells[k[inside] @ strides]
            hit = inside[col >= 0]
            out.append((idx[hit], np.full(len(hit), t, dtype=np.int16), col[col >= 0], k[hit]))
        return tuple(np.concatenate(p) for p in zip(*out))


def splat_into(W, WV, coords, values, weights, shape, periodic, cells, rows, sigma=0.5,
               radius=1, pre=None, taps=None):
    """Order-0 Gaussian splat (step 1) added in place onto a chosen subset of the cells.

    For accumulating over a stream of images (matrix.py, Section 4.4.2 columns): W, WV
    (n_rows, n_sel, C) float32 accumulators; coords (N, D) fractional cell coordinates;
    values, weights (N, C); cells (n_cells,) int64, the accumulator column of each flat
    cell index or -1 for a cell not kept; rows (N,) the accumulator row of each sample;
    pre (N,) an optional factor on the values (the pre-weight cos^2(theta_d) of step 0).
    Each tap k of a sample adds w = float32(exp(-|k - x|^2 / (2 sigma^2)) weights) to W
    and w values pre to WV, in float32, tap by tap and in sample order within a tap.
    |k - x| is taken to the wrapped tap, so a tap across a periodic seam gets (almost) no
    weight, where `splat` weights it by its distance across the seam.  Only the taps on
    kept cells are visited (KeptTaps: taps, made here when not given, the same cells,
    shape, periodic and radius).
    """
    if not (W.flags.c_contiguous and WV.flags.c_contiguous):
        raise ValueError("splat_into: W and WV must be C-contiguous accumulators")
    coords = np.asarray(coords, dtype=np.float64)
    taps = KeptTaps(cells, shape, periodic, radius) if taps is None else taps
    if (taps.shape, taps.periodic, taps.radius) != (tuple(int(s) for s in shape),
                                                    tuple(bool(p) for p in periodic), radius):
        raise ValueError("splat_into: taps were made for another grid or radius")
    j, _, col, cell = taps.pairs(coords)
    if len(j) == 0:
        return
    g = np.exp(-np.sum((cell - coords[j]) ** 2, axis=1) * (1.0 / (2 * sigma * sigma)))
    n_sel, nch = W.shape[1], W.shape[2]
    tgt = rows[j] * n_sel + col
    w = (g[:, None] * weights[j]).astype(np.float32)
    np.add.at(W.reshape(-1, nch), tgt, w)                  # views: W, WV stay contiguous
    wv = w * values[j]
    np.add.at(WV.reshape(-1, nch), tgt, wv if pre is None else wv * pre[j, None])


def _sum_pairs(a, axis):
    n = a.shape[axis]
    if n == 1:
        return a
    if n % 2:
        pad = [(0, 0)] * a.ndim
        pad[axis] = (0, 1)
        a = np.pad(a, pad)
    sh = list(a.shape)
    sh[axis:axis + 1] = [sh[axis] // 2, 2]
    return a.reshape(sh).sum(axis=axis + 1)


def _upsample(a, axis, n_fine):
    """Separable linear interpolation of coarse cells onto n_fine cell centres (clamped)."""
    m = a.shape[axis]
    if m == n_fine:
        return a
    c = np.arange(n_fine) / 2.0 - 0.25
    c = np.clip(c, 0, m - 1)
    lo = np.floor(c).astype(np.int64)
    hi = np.minimum(lo + 1, m - 1)
    t = (c - lo).astype(a.dtype)
    sh = [1] * a.ndim
    sh[axis] = n_fine
    t = t.reshape(sh)
    return np.take(a, lo, axis=axis) * (1 - t) + np.take(a, hi, axis=axis) * t


def push_pull(W, V, shape, w_full=1.0, w_own=None):
    """Push-pull reconstruction.  W, V: (T, n_cells, C) finest-level weight and value.

    Returns (V, conf), each (T, n_cells, C) float32; conf = min(1, W / w_full).  The
    finest level keeps its own value with weight min(1, W / w_own) (w_own None: w_full,
    as in Gortler et al.); coarser levels use their clamped weights.  Cells of a texel
    with no sample at all get V = 0.
    """
    T, n_cells, nch = W.shape
    shape = tuple(int(s) for s in shape)
    ndim = len(shape)
    w0 = np.asarray(W, dtype=np.float32).reshape((T,) + shape + (nch,)) / np.float32(w_full)
    v0 = np.where(w0 > 0, np.asarray(V, dtype=np.float32).reshape(w0.shape), 0).astype(np.float32, copy=False)
    conf = np.minimum(w0, 1.0).astype(np.float32, copy=False)
    if w_own is not None and w_own != w_full:
        w_fine = np.minimum(w0 * np.float32(w_full / w_own), 1.0).astype(np.float32, copy=False)
    else:
        w_fine = conf.copy()
    levels = [(w_fine, v0)]
    first = True
    while any(s > 1 for s in levels[-1][0].shape[1:-1]):
        wc, v = levels[-1]
        if first:                              # push the clamped weights min(w, 1)
            wc, first = conf, False
        sw, swv = wc, wc * v
        for a in range(1, ndim + 1):
            sw = _sum_pairs(sw, a)
            swv = _sum_pairs(swv, a)
        vc = np.where(sw > 0, swv / np.where(sw > 0, sw, 1), 0).astype(np.float32, copy=False)
        levels.append((np.minimum(sw, 1.0).astype(np.float32, copy=False), vc))
        del wc, v
    v_up = levels[-1][1]
    for r in range(len(levels) - 2, -1, -1):
        wc, v = levels[r]
        up = v_up
        for a in range(1, ndim + 1):
            up = _upsample(up, a, wc.shape[a])
        v_up = (wc * v + (1 - wc) * up).astype(np.float32, copy=False)
        levels[r] = None
    return v_up.reshape(T, n_cells, nch), conf.reshape(T, n_cells, nch)


def resample(grid, wi, wo, f_r, conf, tex=None, n_tex=1, sigma=0.5, radius=1, w_full=1.0,
             order=1, ridge=1e-3, sigma_slope=1.0, radius_slope=2.5, w_own=0.5):
    """Scattered (wi, wo, f_r, conf) samples -> grid values and confidence per texel.

    wi, wo (N, 3) in the local frame; f_r, conf (N, 3); tex (N,) texel ids.  Returns
    (V, C) of shape (n_tex, grid.n_cells, 3) float32: steps 0-3 of the module docstring
    (w_own in units of w_full); cells below the horizon (grid.horizon_ok() False) get
    C = 0 (Section 4.4.1).
    """
    wi = np.asarray(wi, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    x = grid.coords(wi, wo)
    above = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    w = np.where(above[:, None], np.asarray(conf, dtype=np.float64), 0.0)
    w = np.concatenate([w, w], axis=1)
    f_r = np.asarray(f_r, dtype=np.float64)
    nch = f_r.shape[1]
    # both models in one splat: g = f_r cos^2(theta_d) (channels :nch) and f_r itself
    vals = np.concatenate([f_r * preweight(wi, wo)[:, None], f_r], axis=1)
    cells, Wc, E, R = _splat_cells(x, vals, w, grid.shape, grid.periodic, tex, sigma, radius,
                                   order, ridge, sigma_slope, radius_slope, order >= 1)
    np.maximum(E, 0, out=E)                       # f_r >= 0 (the slope may overshoot)
    pc = centre_preweight(grid).astype(np.float32)[cells % grid.n_cells][:, None]
    Fc = E[:, :nch] / pc                          # f_r at the centres from the g model
    if order >= 1:                                # keep f_r's own fit where it is more linear
        Fc = np.where(R[:, nch:] < R[:, :nch] / (pc * pc), E[:, nch:], Fc)
    W = np.zeros((n_tex * grid.n_cells, nch), dtype=np.float32)
    F = np.zeros_like(W)
    W[cells] = Wc[:, :nch]
    F[cells] = Fc
    del Wc, E, R, Fc
    W, F = W.reshape(n_tex, grid.n_cells, nch), F.reshape(n_tex, grid.n_cells, nch)
    V, C = push_pull(W, F, grid.shape, w_full=w_full, w_own=w_own * w_full)
    C *= horizon_ok(grid)[None, :, None]
    return V, C
