"""Push-pull resampling of scattered reflectance samples onto a regular grid.

Lawrence et al. 2006, Section 4.4.1: "we use the push-pull algorithm [Gortler et al.
1996] with a Gaussian kernel to reconstruct V from scattered data.  We associate a
confidence with each matrix cell that is proportional to its total weight at the
top-level of the reconstruction pyramid.  The confidence of cells that correspond to
incident or reflected directions below the horizon are set to zero."

The three steps, all vectorized over a leading texel axis T and a trailing channel
axis (RGB), on an N-dimensional grid (3-D isotropic, 4-D anisotropic, see grid.py):

1. **Splat** (`splat`): every sample at fractional cell coordinate x (cell centres at
   integers) adds weight g = c * exp(-|k - x|^2 / (2 sigma^2)) and g * f_r to the
   cells k within `radius` cells of round(x) on every axis (c: the sample's own
   confidence, 0 for saturated pixels).  sigma is in *cell units*, so on the warped
   theta_h axis the kernel is automatically narrow (in radians) near the specular peak,
   where cells are narrow, and wide in the smooth tail.  Periodic axes (phi_d) wrap;
   other axes drop taps outside the grid.
2. **Push** (`push_pull`): level r+1 halves every axis; each coarse cell sums the
   clamped weights min(w, 1) of its (up to 2^D) children and their weighted mean value.
3. **Pull**: from the coarsest level down, a cell keeps its own value in proportion to
   its clamped weight and takes the rest from the coarser level interpolated
   (separable linear) at its centre: v_r = w v_r + (1 - w) up(v_{r+1}), w = min(w_r, 1).
   Every cell of the output then has a value as soon as any sample exists.

**Confidence.**  The output (finest) level is the top of the reconstruction pyramid;
a cell's confidence is its accumulated splat weight there divided by `w_full` and
clipped: conf = min(1, W / w_full).  With the default w_full = 1, one exact sample at
the cell centre, or a few nearby ones, make a cell fully trusted; a cell filled only by
the pull from coarser levels has small or zero confidence, which is what the
confidence-weighted ACLS (Eq. 7) needs to treat it as missing data.

**Measured accuracy** (tests/test_pushpull.py; 4,000 scattered samples, 45% near the
mirror direction, paper grid 100 x 30 x 15, defaults sigma = 0.5, radius 1, order 1):
cells with conf > 0.5 match the analytic BRDF at the cell centres to 1.2% relative RMS
(metallic GGX alpha 0.2 + Lambert) and 0.6% (rough dielectric GGX alpha 0.45 +
Lambert) for theta_d <= 60 degrees, but 6-7% over all confident cells: toward grazing
theta_d the Fresnel and 1/cos factors change by more than 5% across one 3-degree cell,
and the confident cells there are estimated from samples up to half a cell away.
"""

import numpy as np


def _tap_offsets(ndim, radius):
    r = np.arange(-radius, radius + 1)
    grids = np.meshgrid(*([r] * ndim), indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=-1)  # (taps, ndim)


def splat(coords, values, weights, shape, periodic, tex=None, n_tex=1, sigma=0.5,
          radius=1, order=1, ridge=0.01):
    """Gaussian splat of scattered samples onto the finest grid level.

    coords (N, D) fractional cell coordinates; values, weights (N, C); tex (N,) texel
    index in [0, n_tex) (None: all samples belong to texel 0).  Returns (W, V), each
    (n_tex, n_cells, C) float32: the accumulated kernel weight and the cell's value.

    order 0: V = sum(g f) / sum(g), the Gaussian-weighted mean (Gortler et al.).
    order 1: V = a of the weighted local linear fit f ~ a + b.(x - k) over the samples
    in the kernel footprint (ridge `ridge` * sum(g) on b, in cells^2), clamped to the
    range of those samples.  A single sample gives its own value (as order 0); samples
    on both sides of the centre interpolate instead of averaging, which removes the
    first-order bias of a cell-sized kernel where f_r changes fast (the 1/cos factors
    toward grazing theta_d, the flanks of a specular peak).
    """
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
    base = np.rint(x).astype(np.int64)
    tg, dxs, gs, src = [], [], [], []
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    for off in _tap_offsets(ndim, radius):
        k = base + off
        dx = x - k
        ok = np.ones(len(k), dtype=bool)
        for a in range(ndim):
            if periodic[a]:
                k[:, a] %= shape[a]
            else:
                ok &= (k[:, a] >= 0) & (k[:, a] < shape[a])
        idx = np.nonzero(ok)[0]
        tg.append(t[idx] * n_cells + k[idx] @ strides)
        dxs.append(dx[idx])
        gs.append(np.exp(-np.sum(dx[idx] ** 2, axis=1) * inv2s2))
        src.append(idx)
    W = np.zeros((n_tex * n_cells, nch), dtype=np.float32)
    V = np.zeros((n_tex * n_cells, nch), dtype=np.float32)
    if not tg or sum(len(a) for a in tg) == 0:
        return W.reshape(n_tex, n_cells, nch), V.reshape(n_tex, n_cells, nch)
    tg = np.concatenate(tg)
    dx = np.concatenate(dxs)
    g = np.concatenate(gs)
    src = np.concatenate(src)
    uniq, inv = np.unique(tg, return_inverse=True)
    U = len(uniq)
    srt = np.argsort(inv, kind="stable")
    starts = np.searchsorted(inv[srt], np.arange(U))
    for c in range(nch):
        wc = g * w[src, c]
        fc = v[src, c]
        s0 = np.bincount(inv, weights=wc, minlength=U)
        f0 = np.bincount(inv, weights=wc * fc, minlength=U)
        est = np.where(s0 > 0, f0 / np.where(s0 > 0, s0, 1), 0.0)
        if order >= 1:
            A = np.zeros((U, ndim + 1, ndim + 1))
            r = np.zeros((U, ndim + 1))
            A[:, 0, 0] = s0
            r[:, 0] = f0
            for a in range(ndim):
                s1 = np.bincount(inv, weights=wc * dx[:, a], minlength=U)
                A[:, 0, a + 1] = A[:, a + 1, 0] = s1
                r[:, a + 1] = np.bincount(inv, weights=wc * fc * dx[:, a], minlength=U)
                for b in range(a, ndim):
                    s2 = np.bincount(inv, weights=wc * dx[:, a] * dx[:, b], minlength=U)
                    A[:, a + 1, b + 1] = A[:, b + 1, a + 1] = s2
                A[:, a + 1, a + 1] += ridge * s0
            pos = s0 > 1e-12
            sol = np.linalg.solve(A[pos], r[pos][..., None])[..., 0, 0]
            # clamp to the range of the contributing samples (no wild extrapolation)
            fs = np.where(wc[srt] > 0, fc[srt], np.nan)
            with np.errstate(all="ignore"):
                lo = np.fmin.reduceat(fs, starts)
                hi = np.fmax.reduceat(fs, starts)
            est[pos] = np.clip(sol, lo[pos], hi[pos])
        W[uniq, c] = s0
        V[uniq, c] = est
    return W.reshape(n_tex, n_cells, nch), V.reshape(n_tex, n_cells, nch)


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


def push_pull(W, V, shape, w_full=1.0):
    """Push-pull reconstruction.  W, V: (T, n_cells, C) finest-level weight and value.

    Returns (V, conf), each (T, n_cells, C) float32; see the module docstring for the
    confidence definition.  Cells of a texel with no sample at all get V = 0.
    """
    T, n_cells, nch = W.shape
    shape = tuple(int(s) for s in shape)
    ndim = len(shape)
    w0 = np.asarray(W, dtype=np.float32).reshape((T,) + shape + (nch,)) / np.float32(w_full)
    v0 = np.where(w0 > 0, np.asarray(V, dtype=np.float32).reshape(w0.shape), 0).astype(np.float32)
    conf = np.minimum(w0, 1.0).astype(np.float32)
    levels = [(np.minimum(w0, 1.0), v0)]
    while any(s > 1 for s in levels[-1][0].shape[1:-1]):
        wc, v = levels[-1]
        sw, swv = wc, wc * v
        for a in range(1, ndim + 1):
            sw = _sum_pairs(sw, a)
            swv = _sum_pairs(swv, a)
        vc = np.where(sw > 0, swv / np.where(sw > 0, sw, 1), 0).astype(np.float32)
        levels.append((np.minimum(sw, 1.0).astype(np.float32), vc))
        del wc, v
    v_up = levels[-1][1]
    for r in range(len(levels) - 2, -1, -1):
        wc, v = levels[r]
        up = v_up
        for a in range(1, ndim + 1):
            up = _upsample(up, a, wc.shape[a])
        v_up = (wc * v + (1 - wc) * up).astype(np.float32)
        levels[r] = None
    return v_up.reshape(T, n_cells, nch), conf.reshape(T, n_cells, nch)


def resample(grid, wi, wo, f_r, conf, tex=None, n_tex=1, sigma=0.5, radius=1, w_full=1.0,
             order=1, ridge=0.01):
    """Scattered (wi, wo, f_r, conf) samples -> grid values and confidence per texel.

    wi, wo (N, 3) in the local frame; f_r, conf (N, 3); tex (N,) texel ids.  Returns
    (V, C) of shape (n_tex, grid.n_cells, 3) float32; cells below the horizon
    (grid.horizon_ok() False) get C = 0 (Section 4.4.1).
    """
    x = grid.coords(wi, wo)
    above = (np.asarray(wi)[:, 2] > 0) & (np.asarray(wo)[:, 2] > 0)
    w = np.where(above[:, None], np.asarray(conf, dtype=np.float64), 0.0)
    W, V0 = splat(x, f_r, w, grid.shape, grid.periodic, tex=tex, n_tex=n_tex,
                  sigma=sigma, radius=radius, order=order, ridge=ridge)
    V, C = push_pull(W, V0, grid.shape, w_full=w_full)
    C *= grid.horizon_ok()[None, :, None]
    return V, C
